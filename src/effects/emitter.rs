//! Weather emitters: batches of particles released into the simulation box.
//!
//! Every `interval_frames` frames (frames 0, k, 2k, …, before the frame is stepped, as in
//! the reference) a batch of `particles_per_batch` particles appears at uniformly random
//! points of the preset's emission region — the band above the scene for snow and rain
//! (`Top`), the whole region for fog and sand (`Volumetric`). Each particle's velocity is
//! `initial_velocity + u`, with `u` drawn **per particle** from U(−variation, variation)
//! on each axis.
//!
//! The reference (`simulate.py`) draws the per-particle variation and then passes only the
//! *mean* of the batch to `add_particles`, so every particle of a batch moves identically
//! and the variation averages away (≈ 0 for 1,000 particles); that is a bug, and here each
//! particle keeps its own draw. All draws come from one seeded [`SplitMix64`], so a seed
//! fixes the whole run.

use glam::Vec3;

use super::preset::{EmissionMode, EmitterSettings};
use crate::rng::SplitMix64;

/// One batch of new particles (simulation units: the unit box, units per second).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EmissionBatch {
    /// Spawn positions.
    pub positions: Vec<Vec3>,
    /// Initial velocities.
    pub velocities: Vec<Vec3>,
}

impl EmissionBatch {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// A seeded emitter driven by the preset's emitter settings.
#[derive(Debug, Clone)]
pub struct Emitter {
    settings: EmitterSettings,
    rng: SplitMix64,
    /// Multiplies `particles_per_batch` (the live plugin's intensity slider); 1 offline.
    pub intensity: f32,
    /// Added to every initial velocity (wind), simulation units per second.
    pub wind: Vec3,
    /// Upper bound on a batch's size after the intensity factor (the live plugin's particle
    /// budget in endless mode); `None`: unbounded.
    pub max_batch: Option<usize>,
}

impl Emitter {
    /// An emitter whose draws are fixed by `seed`.
    pub fn new(settings: &EmitterSettings, seed: u64) -> Self {
        Self {
            settings: settings.clone(),
            rng: SplitMix64::new(seed),
            intensity: 1.0,
            wind: Vec3::ZERO,
            max_batch: None,
        }
    }

    /// True when a batch is released before stepping `frame`.
    pub fn emits_at(&self, frame: u32) -> bool {
        frame.is_multiple_of(self.settings.interval_frames.max(1))
    }

    /// Particles per batch after the intensity factor, at most `max_batch`.
    pub fn batch_size(&self) -> usize {
        let n = (self.settings.particles_per_batch as f32 * self.intensity.max(0.0)).round() as usize;
        self.max_batch.map_or(n, |cap| n.min(cap))
    }

    /// The batch released before stepping `frame` (empty on frames without emission).
    pub fn batch(&mut self, frame: u32) -> EmissionBatch {
        if !self.emits_at(frame) {
            return EmissionBatch::default();
        }
        let n = self.batch_size();
        let region = &self.settings.region;
        let (lo, hi) = (region.min, region.max);
        let mut batch = EmissionBatch { positions: Vec::with_capacity(n), velocities: Vec::with_capacity(n) };
        let var = self.settings.velocity_variation;
        let base = self.settings.initial_velocity + self.wind;
        for _ in 0..n {
            let p = Vec3::new(
                self.rng.range_f32(lo.x, hi.x),
                self.rng.range_f32(lo.y, hi.y),
                self.rng.range_f32(lo.z, hi.z),
            );
            let u = Vec3::new(
                self.rng.range_f32(-var.x, var.x),
                self.rng.range_f32(-var.y, var.y),
                self.rng.range_f32(-var.z, var.z),
            );
            batch.positions.push(p);
            batch.velocities.push(base + u);
        }
        batch
    }

    /// A fresh uniformly random point of the emission region (to re-draw a spawn point that
    /// fell inside scene geometry).
    pub fn redraw_position(&mut self) -> Vec3 {
        let (lo, hi) = (self.settings.region.min, self.settings.region.max);
        Vec3::new(self.rng.range_f32(lo.x, hi.x), self.rng.range_f32(lo.y, hi.y), self.rng.range_f32(lo.z, hi.z))
    }

    /// The emission mode (for summaries).
    pub fn mode(&self) -> EmissionMode {
        self.settings.mode
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::effects::builtin_preset;

    #[test]
    fn batches_come_every_interval_inside_the_region() {
        let p = builtin_preset("snowfall").expect("snowfall");
        let mut e = Emitter::new(&p.emitter, 1);
        let sizes: Vec<usize> = (0..6).map(|f| e.batch(f).len()).collect();
        assert_eq!(sizes, [1000, 0, 1000, 0, 1000, 0]);
        let b = e.batch(6);
        assert!(b.positions.iter().all(|x| p.emitter.region.contains(*x)));
    }

    /// The per-particle variation survives: the spread of a batch's velocities matches
    /// U(−v, v) (standard deviation v/√3), where the reference's batch mean would give 0.
    #[test]
    fn velocity_variation_is_per_particle() {
        let p = builtin_preset("sandstorm").expect("sandstorm");
        let mut e = Emitter::new(&p.emitter, 2);
        let b = e.batch(0);
        let n = b.len() as f32;
        let mean = b.velocities.iter().copied().sum::<Vec3>() / n;
        let var = b.velocities.iter().map(|v| (*v - mean) * (*v - mean)).sum::<Vec3>() / n;
        let want = p.emitter.velocity_variation / 3f32.sqrt();
        for axis in 0..3 {
            let sd = var[axis].sqrt();
            assert!((sd - want[axis]).abs() < 0.1 * want[axis] + 1e-6, "axis {axis}: sd {sd} vs {}", want[axis]);
        }
        assert!((mean - p.emitter.initial_velocity).abs().max_element() < 0.02);
    }

    #[test]
    fn same_seed_same_batches_and_intensity_scales_the_count() {
        let p = builtin_preset("fog").expect("fog");
        let mut a = Emitter::new(&p.emitter, 5);
        let mut b = Emitter::new(&p.emitter, 5);
        assert_eq!(a.batch(0), b.batch(0));
        assert_ne!(a.batch(2), Emitter::new(&p.emitter, 6).batch(2));
        a.intensity = 0.5;
        assert_eq!(a.batch(4).len(), 2500);
        a.max_batch = Some(300);
        assert_eq!(a.batch(6).len(), 300, "the cap bounds the scaled batch");
        a.max_batch = Some(10_000);
        assert_eq!(a.batch(8).len(), 2500, "a cap above the batch changes nothing");
    }
}
