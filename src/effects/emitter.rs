//! Weather emitters: batches of particles released into the simulation box.
//!
//! Every `interval_frames` frames (frames 0, k, 2k, …, before the frame is stepped, as in
//! the reference) a batch of particles appears at uniformly random points of the run's
//! emission region — the preset's region clipped to the scene ([`super::volume`]), the band
//! above the scene for snow and rain (`Top`), the whole region for fog and sand
//! (`Volumetric`). Each particle's velocity is `initial_velocity + u`, with `u` drawn **per
//! particle** from U(−variation, variation) on each axis.
//!
//! **Batch size.** The preset's [`EmissionRate`] gives a mean batch size λ (a fixed count,
//! or density × ground area × seconds per batch); times the live `intensity` factor. Batch
//! sizes are `⌊c + λ⌋` with the fraction `c` carried to the next batch, so any rate —
//! 0.3 particles per batch included — is met exactly over a run, and the sizes are a
//! deterministic function of the preset, the scene and the intensities.
//!
//! The reference (`simulate.py`) draws the per-particle variation and then passes only the
//! *mean* of the batch to `add_particles`, so every particle of a batch moves identically
//! and the variation averages away (≈ 0 for 1,000 particles); that is a bug, and here each
//! particle keeps its own draw. All draws come from one seeded [`SplitMix64`], so a seed
//! fixes the whole run. Particle `i` of a batch takes the generator's draws `6i … 6i + 5`
//! (position x, y, z, then the variation's x, y, z); SplitMix64 is counter-based, so a
//! [`BatchPlan`] lets a GPU thread per particle draw the same batch
//! (`effects::gpu_emit`, feature `gpu`) as [`BatchPlan::draw`] does here.

use glam::Vec3;

use super::preset::{EffectPreset, EmissionMode, EmissionRegion, EmitterSettings, MAX_PARTICLES_PER_BATCH};
use super::volume::WeatherVolume;
use crate::rng::{SplitMix64, draw_at, unit_f32};
use crate::scene::frame::SimFrame;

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

/// Generator draws per emitted particle (3 for the position, 3 for the velocity variation).
pub const DRAWS_PER_PARTICLE: u64 = 6;

/// A spawn point inside the collision mesh is re-drawn at most this many times (a point still
/// inside after that is kept; the solver then pushes it out or it collides at once).
pub const MAX_SPAWN_REDRAWS: u32 = 8;

/// The re-draws of a batch come from the generator state `rng_state ^ REDRAW_STREAM`, a stream
/// of their own ("REDRAW!!" in ASCII): re-drawing does not move the emitter's own stream, and
/// re-draw `k` of particle `i` is its draws `3(8i + k) … 3(8i + k) + 2`, counter-based like
/// the batch, so the GPU re-draws the same points.
pub const REDRAW_STREAM: u64 = 0x5245_4452_4157_2121;

/// Everything that fixes one batch's particles, without drawing them: particle `i` is
/// drawn from the generator state `rng_state` with the draws `6i … 6i + 5`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchPlan {
    /// Particles in the batch.
    pub count: usize,
    /// The generator's state before the batch.
    pub rng_state: u64,
    /// The emission region's corners (box units).
    pub lo: Vec3,
    /// See `lo`.
    pub hi: Vec3,
    /// The velocity variation: each axis uniform in `[−variation, variation)`.
    pub variation: Vec3,
    /// Initial velocity plus wind.
    pub base_velocity: Vec3,
}

impl BatchPlan {
    /// Uniform in `[lo, hi)` from draw `j`, as [`SplitMix64::range_f32`].
    #[inline]
    fn range(&self, j: u64, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * unit_f32(draw_at(self.rng_state, j))
    }

    /// Particle `i`'s position and velocity (the CPU twin of `shaders/emit.wgsl`).
    pub fn particle(&self, i: usize) -> (Vec3, Vec3) {
        let j = i as u64 * DRAWS_PER_PARTICLE;
        let (lo, hi, var) = (self.lo, self.hi, self.variation);
        let p = Vec3::new(self.range(j, lo.x, hi.x), self.range(j + 1, lo.y, hi.y), self.range(j + 2, lo.z, hi.z));
        let u = Vec3::new(
            self.range(j + 3, -var.x, var.x),
            self.range(j + 4, -var.y, var.y),
            self.range(j + 5, -var.z, var.z),
        );
        (p, self.base_velocity + u)
    }

    /// Re-draw `k` (< [`MAX_SPAWN_REDRAWS`]) of particle `i`'s spawn point, uniform in the
    /// region (the CPU twin of the re-draws in `shaders/emit.wgsl`).
    pub fn redraw(&self, i: usize, k: u32) -> Vec3 {
        let state = self.rng_state ^ REDRAW_STREAM;
        let j = (i as u64 * u64::from(MAX_SPAWN_REDRAWS) + u64::from(k)) * 3;
        let axis = |a: u64, lo: f32, hi: f32| lo + (hi - lo) * unit_f32(draw_at(state, j + a));
        Vec3::new(axis(0, self.lo.x, self.hi.x), axis(1, self.lo.y, self.hi.y), axis(2, self.lo.z, self.hi.z))
    }

    /// The batch with every spawn point for which `inside` holds re-drawn (up to
    /// [`MAX_SPAWN_REDRAWS`] times, [`redraw`](Self::redraw)).
    pub fn draw_outside(&self, inside: impl Fn(Vec3) -> bool) -> EmissionBatch {
        let mut batch = self.draw();
        for (i, p) in batch.positions.iter_mut().enumerate() {
            for k in 0..MAX_SPAWN_REDRAWS {
                if !inside(*p) {
                    break;
                }
                *p = self.redraw(i, k);
            }
        }
        batch
    }

    /// The whole batch.
    pub fn draw(&self) -> EmissionBatch {
        let (positions, velocities) = (0..self.count).map(|i| self.particle(i)).unzip();
        EmissionBatch { positions, velocities }
    }
}

/// A seeded emitter driven by the preset's emitter settings.
#[derive(Debug, Clone)]
pub struct Emitter {
    settings: EmitterSettings,
    /// Where positions are drawn (box units).
    region: EmissionRegion,
    /// Mean batch size at intensity 1.
    mean_batch: f64,
    /// Fraction of a particle carried to the next batch, in [0, 1).
    carry: f64,
    rng: SplitMix64,
    /// Multiplies the mean batch size (the live plugin's intensity slider); 1 offline.
    pub intensity: f32,
    /// Added to every initial velocity (wind), simulation units per second.
    pub wind: Vec3,
    /// Upper bound on a batch's size after the intensity factor (the live plugin's particle
    /// budget in endless mode); `None`: unbounded.
    pub max_batch: Option<usize>,
}

impl Emitter {
    /// The emitter of `preset` in `volume` (scene ↔ box by `frame`), its draws fixed by `seed`.
    pub fn new(preset: &EffectPreset, volume: &WeatherVolume, frame: &SimFrame, seed: u64) -> Self {
        Self {
            settings: preset.emitter.clone(),
            region: volume.region,
            mean_batch: preset.mean_batch_size(volume.ground_area(frame)),
            carry: 0.0,
            rng: SplitMix64::new(seed),
            intensity: 1.0,
            wind: Vec3::ZERO,
            max_batch: None,
        }
    }

    /// The emitter's changing state, for checkpoints: (carry, generator state). Intensity,
    /// wind and the batch bound are public fields.
    pub fn state(&self) -> (f64, u64) {
        (self.carry, self.rng.state())
    }

    /// Continues from a [`state`](Self::state). `carry` must be in [0, 1).
    pub fn restore_state(&mut self, carry: f64, rng: u64) -> Result<(), String> {
        if !(0.0..1.0).contains(&carry) {
            return Err(format!("emitter carry {carry} is outside [0, 1)"));
        }
        self.carry = carry;
        self.rng = SplitMix64::new(rng);
        Ok(())
    }

    /// True when a batch is released before stepping `frame`.
    pub fn emits_at(&self, frame: u32) -> bool {
        frame.is_multiple_of(self.settings.interval_frames.max(1))
    }

    /// Mean particles per batch at intensity 1.
    pub fn mean_batch(&self) -> f64 {
        self.mean_batch
    }

    /// The size of the next batch: ⌊carry + λ·intensity⌋, at most `max_batch` and
    /// [`MAX_PARTICLES_PER_BATCH`].
    pub fn batch_size(&self) -> usize {
        self.next().0
    }

    /// (size, carry after it).
    fn next(&self) -> (usize, f64) {
        let intensity = if self.intensity.is_finite() { f64::from(self.intensity.max(0.0)) } else { 0.0 };
        let due = self.carry + self.mean_batch * intensity;
        let whole = due.floor().min(f64::from(MAX_PARTICLES_PER_BATCH));
        let n = whole as usize;
        let carry = (due - whole).clamp(0.0, 1.0 - f64::EPSILON);
        match self.max_batch {
            // A capped batch does not owe the particles it dropped.
            Some(cap) if n > cap => (cap, carry),
            _ => (n, carry),
        }
    }

    /// The batch released before stepping `frame` (empty on frames without emission).
    pub fn batch(&mut self, frame: u32) -> EmissionBatch {
        self.plan_batch(frame).map(|plan| plan.draw()).unwrap_or_default()
    }

    /// The plan of the batch [`batch`](Self::batch) would release before `frame` (`None`
    /// on frames without emission), advancing the emitter past it exactly as `batch` does:
    /// whoever draws the plan's particles (the GPU) gets the same batch.
    pub fn plan_batch(&mut self, frame: u32) -> Option<BatchPlan> {
        if !self.emits_at(frame) {
            return None;
        }
        let (n, carry) = self.next();
        self.carry = carry;
        let plan = BatchPlan {
            count: n,
            rng_state: self.rng.state(),
            lo: self.region.min,
            hi: self.region.max,
            variation: self.settings.velocity_variation,
            base_velocity: self.settings.initial_velocity + self.wind,
        };
        self.rng.skip(n as u64 * DRAWS_PER_PARTICLE);
        Some(plan)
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
    use crate::effects::preset::EmissionRate;

    /// The reference's fixed-count emitter of a preset, in the preset's own region.
    fn per_batch(mut p: EffectPreset, n: u32, seed: u64) -> Emitter {
        p.emitter.rate = EmissionRate::PerBatch(n);
        Emitter::new(&p, &WeatherVolume::of_preset(&p), &SimFrame::identity(), seed)
    }

    #[test]
    fn batches_come_every_interval_inside_the_region() {
        let p = builtin_preset("snowfall").expect("snowfall");
        let mut e = per_batch(p.clone(), 1000, 1);
        let sizes: Vec<usize> = (0..6).map(|f| e.batch(f).len()).collect();
        assert_eq!(sizes, [1000, 0, 1000, 0, 1000, 0]);
        let b = e.batch(6);
        assert!(b.positions.iter().all(|x| p.emitter.region.contains(*x)));
    }

    /// A density gives density × area × seconds per batch on average, fractions carried:
    /// over 1000 batches the total is exact to one particle.
    #[test]
    fn a_density_is_met_exactly_over_a_run() {
        let mut p = builtin_preset("snowfall").expect("snowfall");
        p.emitter.rate = EmissionRate::Density(37.0);
        let frame = SimFrame::from_parts(glam::Quat::IDENTITY, Vec3::ZERO, 0.1, Vec3::ZERO).expect("frame");
        let volume = WeatherVolume::of_preset(&p);
        let area = volume.ground_area(&frame); // 0.81 box units² at 10 scene units each: 81
        assert!((area - 81.0).abs() < 1e-3, "{area}");
        let mut e = Emitter::new(&p, &volume, &frame, 4);
        let want = 37.0 * 81.0 * 2.0 * 0.004; // 23.976 per batch
        assert!((e.mean_batch() - want).abs() < 1e-3);
        let total: usize = (0..2000).map(|f| e.batch(f).len()).sum();
        assert!((total as f64 - 1000.0 * want).abs() <= 1.0, "{total} vs {}", 1000.0 * want);
        e.intensity = 0.01; // 0.24 per batch: most batches are empty, the rate still holds
        let sizes: Vec<usize> = (0..2000).step_by(2).map(|f| e.batch(f).len()).collect();
        let sum: usize = sizes.iter().sum();
        assert!((sum as f64 - 1000.0 * want * 0.01).abs() <= 2.0 && sizes.contains(&0), "{sum}");
    }

    /// The per-particle variation survives: the spread of a batch's velocities matches
    /// U(−v, v) (standard deviation v/√3), where the reference's batch mean would give 0.
    #[test]
    fn velocity_variation_is_per_particle() {
        let p = builtin_preset("sandstorm").expect("sandstorm");
        let mut e = per_batch(p.clone(), 1000, 2);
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
        let mut a = per_batch(p.clone(), 5000, 5);
        let mut b = per_batch(p.clone(), 5000, 5);
        assert_eq!(a.batch(0), b.batch(0));
        assert_ne!(a.batch(2), per_batch(p.clone(), 5000, 6).batch(2));
        a.intensity = 0.5;
        assert_eq!(a.batch(4).len(), 2500);
        a.max_batch = Some(300);
        assert_eq!(a.batch(6).len(), 300, "the cap bounds the scaled batch");
        a.max_batch = Some(10_000);
        assert_eq!(a.batch(8).len(), 2500, "a cap above the batch changes nothing");
    }
}
