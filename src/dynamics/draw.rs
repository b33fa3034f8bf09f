//! The weather Gaussians of one frame from the particles' states, and the way back: the
//! rasteriser's gradients of those Gaussians → gradients of the states.
//!
//! The drawing order is [`weather_sources`](crate::effects::compose::weather_sources)'s
//! (active particles, their clones, the collided ones), the same as the physics-only
//! composer's, so a baked frame and a physics frame draw the same Gaussians in the same
//! slots. A clone moves with its particle and shares its deltas, so its gradient is added
//! to its particle's.

use glam::{Vec3, Vec4};
use rayon::prelude::*;

use super::model::NeuralDynamics;
use super::recurrence::{ActiveState, ActiveStateGrad, AppearanceDelta, CollidedState, DrawnGrad, Recurrence};
use crate::effects::look::{FrameParticles, WeatherSource, WeatherSplat};
use crate::render::diff::WeatherGradients;

/// One frame's particles as the networks hold them, next to the physics' view of them.
#[derive(Debug, Clone, Copy)]
pub struct FrameStates<'a> {
    /// The frame's particles and how the physics draws them.
    pub physics: FrameParticles<'a>,
    /// Active particles' states, aligned with `physics.active`.
    pub active: &'a [ActiveState],
    /// Collided particles' states, aligned with `physics.collided`.
    pub collided: &'a [CollidedState],
}

/// The shared appearances of the *fixed appearance* ablation, as deltas (active, collided).
fn shared(dynamics: &NeuralDynamics) -> Option<[AppearanceDelta; 2]> {
    dynamics.shared.as_ref().map(|s| {
        s.clone().map(|a| AppearanceDelta {
            opacity_logit: a.delta[0],
            log_scale: Vec3::from_slice(&a.delta[1..4]),
            color: Vec3::from_slice(&a.delta[4..7]),
        })
    })
}

/// The deltas, offset and spin that refine `source`'s physics Gaussian.
fn refinement(
    states: &FrameStates<'_>,
    shared: Option<[AppearanceDelta; 2]>,
    source: WeatherSource,
) -> (Vec3, Vec4, AppearanceDelta) {
    match source {
        WeatherSource::Active(i) | WeatherSource::Clone(i, _) => {
            let s = &states.active[i];
            (s.offset, s.spin, shared.map_or(s.delta, |sh| sh[0]))
        }
        WeatherSource::Collided(j) => (Vec3::ZERO, Vec4::W, shared.map_or(states.collided[j].delta, |sh| sh[1])),
    }
}

/// The Gaussians of `sources`: each the physics' Gaussian refined by its particle's state.
pub fn draw_weather(
    recurrence: &Recurrence,
    dynamics: &NeuralDynamics,
    states: &FrameStates<'_>,
    sources: &[WeatherSource],
) -> Vec<WeatherSplat> {
    let shared = shared(dynamics);
    sources
        .par_iter()
        .map(|&src| {
            let (offset, spin, delta) = refinement(states, shared, src);
            recurrence.draw(&states.physics.splat(src), offset, spin, &delta)
        })
        .collect()
}

/// The drawn gradient of Gaussian `i` from the rasteriser's gradients (activated opacity and
/// RGB colour, the stored quaternion).
pub fn drawn_grad(g: &WeatherGradients, i: usize) -> DrawnGrad {
    DrawnGrad {
        position: g.position[i],
        log_scale: g.log_scale[i],
        rotation: g.rotation[i],
        opacity: g.opacity[i],
        color: g.color[i],
    }
}

/// Gradients of a frame's states from the gradients of its drawn Gaussians.
#[derive(Debug, Clone, Default)]
pub struct StateGrads {
    /// Per active particle.
    pub active: Vec<ActiveStateGrad>,
    /// Per collided particle.
    pub collided: Vec<AppearanceDelta>,
    /// The shared appearances (active, collided) of the ablation.
    pub shared: [AppearanceDelta; 2],
}

/// For each id of `now`, its index in `before` (a particle seen in the previous frame), or
/// `None` (a new one). Runs as a merge when both lists ascend (the simulation keeps
/// particles in emission order), else through a hash map.
pub fn match_ids(before: &[u32], now: &[u32]) -> Vec<Option<usize>> {
    let ascending = |v: &[u32]| v.windows(2).all(|w| w[0] < w[1]);
    if ascending(before) && ascending(now) {
        let mut j = 0;
        return now
            .iter()
            .map(|id| {
                while j < before.len() && before[j] < *id {
                    j += 1;
                }
                (j < before.len() && before[j] == *id).then_some(j)
            })
            .collect();
    }
    let index: std::collections::HashMap<u32, usize> = before.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    now.iter().map(|id| index.get(id).copied()).collect()
}

/// ∂L/∂states from ∂L/∂(each drawn Gaussian) (`grads[s]` for `sources[s]`). A clone moves
/// and changes with its particle, so its gradient adds to its particle's.
pub fn draw_weather_backward(
    recurrence: &Recurrence,
    dynamics: &NeuralDynamics,
    states: &FrameStates<'_>,
    sources: &[WeatherSource],
    grads: &[DrawnGrad],
) -> StateGrads {
    let shared = shared(dynamics);
    let mut out = StateGrads {
        active: vec![ActiveStateGrad::default(); states.active.len()],
        collided: vec![AppearanceDelta::default(); states.collided.len()],
        shared: Default::default(),
    };
    for (&src, g) in sources.iter().zip(grads) {
        if *g == DrawnGrad::default() {
            continue;
        }
        let (_, spin, delta) = refinement(states, shared, src);
        let (d_offset, d_spin, d_delta) = recurrence.draw_backward(&states.physics.splat(src), spin, &delta, g);
        match src {
            WeatherSource::Active(i) | WeatherSource::Clone(i, _) => {
                let a = &mut out.active[i];
                a.offset += d_offset;
                a.spin += d_spin;
                match shared {
                    Some(_) => out.shared[0] = add(out.shared[0], d_delta),
                    None => a.delta = add(a.delta, d_delta),
                }
            }
            WeatherSource::Collided(j) => match shared {
                Some(_) => out.shared[1] = add(out.shared[1], d_delta),
                None => out.collided[j] = add(out.collided[j], d_delta),
            },
        }
    }
    out
}

fn add(a: AppearanceDelta, b: AppearanceDelta) -> AppearanceDelta {
    AppearanceDelta {
        opacity_logit: a.opacity_logit + b.opacity_logit,
        log_scale: a.log_scale + b.log_scale,
        color: a.color + b.color,
    }
}

#[cfg(test)]
mod tests {
    use super::match_ids;

    #[test]
    fn ids_match_by_merge_and_by_hash_alike() {
        let before = [2, 3, 5, 8, 13, 21];
        let now = [1, 3, 8, 9, 21, 22];
        let want = vec![None, Some(1), Some(3), None, Some(5), None];
        assert_eq!(match_ids(&before, &now), want);
        let shuffled = [21, 3, 13, 2, 8, 5];
        let by_hash = match_ids(&shuffled, &now);
        assert_eq!(by_hash, vec![None, Some(1), Some(4), None, Some(0), None]);
    }
}
