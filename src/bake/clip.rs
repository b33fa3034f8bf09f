//! One training clip, forward and backward: the authors' `optimize.py` step.
//!
//! **Forward.** The clip starts at t₀ − 1 from the simulation (positions and rotations as
//! simulated, velocities v^sim = p_{t₀−1} − p_{t₀−2}, the preset appearance) and is stepped
//! frame by frame through t₀ … t₀ + F − 1: particles seen in the previous frame are stepped
//! by their network, particles that appear (emitted, or just collided) start fresh. Each
//! frame's weather is drawn and rendered over the scene from the clip's one camera.
//!
//! **Backward.** With the guidance's ∂L/∂image per frame and the regulariser weights, each
//! frame: rasteriser backward → ∂L/∂(drawn Gaussians) → ∂L/∂states → network backward.
//! Detached (the authors' default) each frame's gradient ends at its own step; through time
//! it is carried to the previous frame's states and on to t₀.

use glam::Vec3;
use std::time::Instant;

use super::run::TrainingRun;
use crate::dynamics::draw::{FrameStates, StateGrads, draw_weather, draw_weather_backward, drawn_grad, match_ids};
use crate::dynamics::model::{DynamicsGrad, NeuralDynamics};
use crate::dynamics::recurrence::{
    ActiveState, ActiveStateGrad, ActiveTape, AppearanceDelta, CollidedState, CollidedTape, Recurrence, StepLosses,
    StepWeights,
};
use crate::effects::look::{ActiveParticle, FrameParticles, WeatherSource, encode_splats};
use crate::render::diff::{DiffError, DiffFrame, DiffRasterizer};
use crate::splat::GaussianCloud;

/// One frame of a clip's forward pass.
pub(crate) struct FrameForward {
    t: u32,
    tape: ActiveTape,
    ctape: CollidedTape,
    /// The frame's active states, in the frame's order.
    active: Vec<ActiveState>,
    /// The frame's active particles as simulated.
    particles: Vec<ActiveParticle>,
    /// Frame-order index of each tape row.
    stepped: Vec<usize>,
    /// Previous-frame index each tape row came from.
    came_from: Vec<usize>,
    collided: Vec<CollidedState>,
    sources: Vec<WeatherSource>,
    weather: GaussianCloud,
    render: Option<DiffFrame>,
}

impl FrameForward {
    /// The physics' view of the frame's particles.
    fn physics<'a>(&'a self, ctx: &'a ClipContext<'_>) -> FrameParticles<'a> {
        FrameParticles {
            look: &ctx.run.look,
            t: self.t,
            active: &self.particles,
            collided: &ctx.run.collided[..self.collided.len()],
        }
    }

    /// The rendered image, when one was rendered.
    pub fn image(&self) -> Option<&[Vec3]> {
        self.render.as_ref().map(|r| r.image.color.as_slice())
    }

    /// Mean ‖x − p^sim‖ of the frame's active particles, scene units, and their count.
    pub fn drift(&self, recurrence: &Recurrence) -> (f64, usize) {
        let n = self.active.len();
        let sum: f64 = self.active.iter().map(|s| f64::from(recurrence.frame.vector_to_scene(s.offset).length())).sum();
        (if n > 0 { sum / n as f64 } else { 0.0 }, n)
    }
}

/// Timings of a forward pass, seconds.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ForwardTimes {
    pub networks: f64,
    pub render: f64,
}

/// Timings of a backward pass, seconds.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct BackwardTimes {
    pub render: f64,
    pub networks: f64,
}

/// What a clip's forward pass needs besides the networks.
pub(crate) struct ClipContext<'a> {
    pub run: &'a TrainingRun,
    pub recurrence: &'a Recurrence,
    /// The rasteriser of the clip's camera; `None` renders nothing.
    pub rasterizer: Option<&'a DiffRasterizer>,
    pub keep_hidden: bool,
}

/// The particles' states after frame `t`: what a clip starts from, and what playing the
/// networks carries from frame to frame.
#[derive(Debug, Clone, Default)]
pub(crate) struct States {
    /// The frame the states are of.
    pub t: u32,
    /// Ids of the active particles.
    pub ids: Vec<u32>,
    /// Active particles' states, aligned with `ids`.
    pub active: Vec<ActiveState>,
    /// Collided particles' states (a prefix of the run's collided list).
    pub collided: Vec<CollidedState>,
}

/// The states after frame `t` as the simulation has them (the authors' clip start): the
/// simulated positions, rotations and velocities (v = p_t − p_{t−1}), no deltas.
pub(crate) fn simulated_states(run: &TrainingRun, recurrence: &Recurrence, t: u32) -> States {
    let f = &run.frames[t as usize];
    let before = t.checked_sub(1).map(|b| &run.frames[b as usize]);
    let matched = before.map(|fb| match_ids(&fb.ids, &f.ids)).unwrap_or_else(|| vec![None; f.ids.len()]);
    let active = f
        .positions
        .iter()
        .zip(&matched)
        .enumerate()
        .map(|(k, (&p, m))| {
            let v = match (before, m) {
                (Some(fb), Some(j)) => recurrence.frame.vector_to_sim(p - fb.positions[*j]),
                _ => Vec3::ZERO,
            };
            ActiveState::fresh(p, f.rotation(k), v)
        })
        .collect();
    let collided = run.collided[..f.collided]
        .iter()
        .map(|s| CollidedState { position: s.position, rotation: s.rotation, delta: AppearanceDelta::default() })
        .collect();
    States { t, ids: f.ids.clone(), active, collided }
}

/// The states at frame 0 when the networks are played from the start: every particle fresh.
fn first_states(run: &TrainingRun) -> States {
    let f = &run.frames[0];
    let active =
        f.positions.iter().enumerate().map(|(k, &p)| ActiveState::fresh(p, f.rotation(k), Vec3::ZERO)).collect();
    let collided = run.collided[..f.collided]
        .iter()
        .map(|s| CollidedState { position: s.position, rotation: s.rotation, delta: AppearanceDelta::default() })
        .collect();
    States { t: 0, ids: f.ids.clone(), active, collided }
}

/// One recurrent step from `prev` (after frame t − 1) to frame t.
struct Step {
    tape: ActiveTape,
    ctape: CollidedTape,
    now: States,
    stepped: Vec<usize>,
    came_from: Vec<usize>,
}

fn step(ctx: &ClipContext<'_>, dynamics: &NeuralDynamics, prev: &States, keep_hidden: bool) -> Step {
    let t = prev.t + 1;
    let f = &ctx.run.frames[t as usize];
    let previous = match_ids(&prev.ids, &f.ids);
    let (mut stepped, mut came_from, mut rows, mut sim) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, (m, &p)) in previous.iter().zip(&f.positions).enumerate() {
        if let Some(j) = *m {
            stepped.push(k);
            came_from.push(j);
            rows.push(prev.active[j]);
            sim.push((p, f.rotation(k)));
        }
    }
    let tape = ctx.recurrence.step_active(dynamics, t, rows, &sim, keep_hidden);
    let mut active: Vec<ActiveState> =
        f.positions.iter().enumerate().map(|(k, &p)| ActiveState::fresh(p, f.rotation(k), Vec3::ZERO)).collect();
    for (&k, s) in stepped.iter().zip(&tape.next) {
        active[k] = *s;
    }
    let ctape = ctx.recurrence.step_collided(dynamics, t, prev.collided.clone(), keep_hidden);
    let mut collided = ctape.next.clone();
    let born = &ctx.run.collided[collided.len().min(f.collided)..f.collided];
    collided.extend(born.iter().map(|s| CollidedState {
        position: s.position,
        rotation: s.rotation,
        delta: AppearanceDelta::default(),
    }));
    Step { tape, ctape, now: States { t, ids: f.ids.clone(), active, collided }, stepped, came_from }
}

/// The networks played from frame 0 (no gradient), keeping the states after every
/// `interval`-th frame: where clips start in the played mode ([`super::trainer::ClipStart`]).
#[derive(Debug, Clone, Default)]
pub(crate) struct PlayedStates {
    keyframes: Vec<States>,
}

impl PlayedStates {
    /// Plays `dynamics` over the whole run.
    pub fn play(ctx: &ClipContext<'_>, dynamics: &NeuralDynamics, interval: u32) -> Self {
        let mut states = first_states(ctx.run);
        let mut keyframes = vec![states.clone()];
        while states.t + 1 < ctx.run.len() {
            states = step(ctx, dynamics, &states, false).now;
            if states.t.is_multiple_of(interval.max(1)) {
                keyframes.push(states.clone());
            }
        }
        Self { keyframes }
    }

    /// The played states after frame `t`: the last kept states at or before `t`, played on
    /// to `t` with `dynamics`.
    pub fn at(&self, ctx: &ClipContext<'_>, dynamics: &NeuralDynamics, t: u32) -> States {
        let mut states =
            self.keyframes.iter().rev().find(|k| k.t <= t).cloned().unwrap_or_else(|| first_states(ctx.run));
        while states.t < t {
            states = step(ctx, dynamics, &states, false).now;
        }
        states
    }
}

/// Runs the clip `start.t + 1 ..= start.t + frames` forward from `start`.
pub(crate) fn forward(
    ctx: &ClipContext<'_>,
    dynamics: &NeuralDynamics,
    start: States,
    frames: u32,
) -> Result<(Vec<FrameForward>, ForwardTimes), DiffError> {
    let mut times = ForwardTimes::default();
    let mut out: Vec<FrameForward> = Vec::with_capacity(frames as usize);
    let mut prev = start;
    for _ in 0..frames {
        let started = Instant::now();
        let Step { tape, ctape, now, stepped, came_from } = step(ctx, dynamics, &prev, ctx.keep_hidden);
        let t = now.t;
        let f = &ctx.run.frames[t as usize];
        let particles: Vec<ActiveParticle> = f.particles();
        let physics = FrameParticles {
            look: &ctx.run.look,
            t,
            active: &particles,
            collided: &ctx.run.collided[..now.collided.len()],
        };
        let sources = physics.sources();
        let states = FrameStates { physics, active: &now.active, collided: &now.collided };
        let splats = draw_weather(ctx.recurrence, dynamics, &states, &sources);
        let weather = encode_splats(splats, sources.len());
        times.networks += started.elapsed().as_secs_f64();
        let started = Instant::now();
        let render = ctx.rasterizer.map(|r| r.forward(&weather)).transpose()?;
        times.render += started.elapsed().as_secs_f64();
        out.push(FrameForward {
            t,
            tape,
            ctape,
            active: now.active.clone(),
            particles,
            stepped,
            came_from,
            collided: now.collided.clone(),
            sources,
            weather,
            render,
        });
        prev = now;
    }
    Ok((out, times))
}

/// The regulariser values of a clip, averaged over its frames.
pub(crate) fn clip_losses(frames: &[FrameForward], dynamics: &NeuralDynamics) -> (StepLosses, StepLosses) {
    let (mut a, mut c) = (StepLosses::default(), StepLosses::default());
    let n = frames.len().max(1) as f64;
    for f in frames {
        let (la, lc) = (f.tape.losses(dynamics), f.ctape.losses());
        a.position += la.position / n;
        a.velocity += la.velocity / n;
        a.rotation += la.rotation / n;
        a.opacity += la.opacity / n;
        a.scale += la.scale / n;
        a.color += la.color / n;
        c.opacity += lc.opacity / n;
        c.scale += lc.scale / n;
        c.color += lc.color / n;
    }
    if let Some(shared) = dynamics.shared.as_ref() {
        // The shared ablation's deltas are its per-step changes: ‖δ‖² every frame.
        let sq = |d: &[f32]| d.iter().map(|v| f64::from(*v) * f64::from(*v)).sum::<f64>();
        a.opacity = sq(&shared[0].delta[..1]);
        a.scale = sq(&shared[0].delta[1..4]);
        a.color = sq(&shared[0].delta[4..7]);
        c.opacity = sq(&shared[1].delta[..1]);
        c.scale = sq(&shared[1].delta[1..4]);
        c.color = sq(&shared[1].delta[4..7]);
    }
    (a, c)
}

/// Backward through the clip: `image_grads[k]` is ∂L/∂image of frame k (empty: none),
/// `weights` the regulariser weights per class (already × factor ÷ F).
pub(crate) fn backward(
    ctx: &ClipContext<'_>,
    dynamics: &NeuralDynamics,
    frames: &[FrameForward],
    image_grads: &[Vec<Vec3>],
    weights: (&StepWeights, &StepWeights),
    through_time: bool,
) -> Result<(DynamicsGrad, BackwardTimes), DiffError> {
    let mut times = BackwardTimes::default();
    let mut grad = dynamics.zero_grad();
    let mut carry_active: Vec<ActiveStateGrad> = Vec::new();
    let mut carry_collided: Vec<AppearanceDelta> = Vec::new();
    for (k, f) in frames.iter().enumerate().rev() {
        let started = Instant::now();
        let drawn = match (&f.render, ctx.rasterizer, image_grads.get(k).filter(|g| !g.is_empty())) {
            (Some(render), Some(r), Some(g)) => {
                let w = r.backward(render, &f.weather, g)?;
                (0..f.sources.len()).map(|i| drawn_grad(&w, i)).collect()
            }
            _ => vec![Default::default(); f.sources.len()],
        };
        times.render += started.elapsed().as_secs_f64();
        let started = Instant::now();
        let states = FrameStates { physics: f.physics(ctx), active: &f.active, collided: &f.collided };
        let mut sg: StateGrads = draw_weather_backward(ctx.recurrence, dynamics, &states, &f.sources, &drawn);
        for (a, c) in sg.active.iter_mut().zip(&carry_active) {
            a.offset += c.offset;
            a.velocity += c.velocity;
            a.spin += c.spin;
            a.delta = add(a.delta, c.delta);
        }
        for (a, c) in sg.collided.iter_mut().zip(&carry_collided) {
            *a = add(*a, *c);
        }
        let d_rows: Vec<ActiveStateGrad> = f.stepped.iter().map(|&i| sg.active[i]).collect();
        let (ga, prev_a) = f.tape.backward(ctx.recurrence, dynamics, &d_rows, weights.0, through_time);
        let stepped_collided = f.ctape.next.len();
        let (gc, prev_c) = f.ctape.backward(dynamics, &sg.collided[..stepped_collided], weights.1, through_time);
        grad.active.add(&ga);
        grad.collided.add(&gc);
        if let (Some(g), Some(shared)) = (grad.shared.as_mut(), dynamics.shared.as_ref()) {
            for class in 0..2 {
                let w = if class == 0 { weights.0 } else { weights.1 };
                let reg = [w.opacity, w.scale, w.scale, w.scale, w.color, w.color, w.color];
                let d = sg.shared[class];
                let direct =
                    [d.opacity_logit, d.log_scale.x, d.log_scale.y, d.log_scale.z, d.color.x, d.color.y, d.color.z];
                for i in 0..7 {
                    g[class].delta[i] += direct[i] + 2.0 * reg[i] * shared[class].delta[i];
                }
            }
        }
        if through_time {
            let previous_len = if k > 0 { frames[k - 1].active.len() } else { 0 };
            carry_active = vec![ActiveStateGrad::default(); previous_len];
            if let Some(prev) = prev_a {
                for (r, g) in prev.into_iter().enumerate() {
                    if let Some(slot) = carry_active.get_mut(f.came_from[r]) {
                        *slot = g;
                    }
                }
            }
            carry_collided = prev_c.unwrap_or_default();
        }
        times.networks += started.elapsed().as_secs_f64();
    }
    Ok((grad, times))
}

fn add(a: AppearanceDelta, b: AppearanceDelta) -> AppearanceDelta {
    AppearanceDelta {
        opacity_logit: a.opacity_logit + b.opacity_logit,
        log_scale: a.log_scale + b.log_scale,
        color: a.color + b.color,
    }
}
