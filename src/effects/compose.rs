//! Frame composition: a simulated trajectory, frame by frame, turned into the Gaussians that
//! are drawn — the scene (darkened where rain wet it) plus the weather's Gaussians. One
//! stateful [`FrameComposer`] serves the CPU renderer, the Bevy plugin and the bake.
//!
//! Per pushed [`FrameRecord`] (frame `t`, in order):
//! - **active** particles become Gaussians at their scene-space positions with the record's
//!   rotations, `appearance.active.scale` and colour, and opacity
//!   `opacity · min(1, t / warmup_frames)` (reference snow renderer, `WARMUP_FRAMES` = 250;
//!   no ramp when `warmup_frames` = 0);
//! - each active particle has `clones.count_per_particle` **clones** at `p + U(offset_min,
//!   offset_max)` per scene axis (reference sandstorm renderer). The offsets are a function
//!   of (seed, particle id, clone index), so a clone travels rigidly with its particle
//!   (the reference redraws them every frame, which makes the dust flicker). Clones share the
//!   particle's rotation and opacity ramp;
//! - every **freeze event** of an accumulating effect adds a collided Gaussian, shaped by
//!   [`collided_gaussian`] (flattened along the surface normal for sand). The event already
//!   holds the snapped position (surface point + normal × `surface_offset`), which is used as
//!   is. A particle that froze in frame `t` is drawn from frame `t` on (the reference draws
//!   it from `t + 1`, so it vanishes for a frame: it has already left the active set);
//! - rain's **wetness grid** follows the simulation: each freeze deposits at its surface
//!   point (event position − normal × offset), the grid dries by [`WetnessGrid::end_frame`],
//!   and the record's sparse snapshot, when present (every
//!   [`super::simulation::WETNESS_SNAPSHOT_INTERVAL`] frames), replaces the replayed grid,
//!   so the darkening never drifts from the simulated one by more than a few frames' rounding.
//!
//! Gaussians with zero opacity (fallen rain, snow at frame 0 of the warm-up) are not emitted.
//!
//! **Encoding** (INRIA 3DGS conventions, `splatting.md` §4): weather Gaussians have SH degree
//! 0 with `sh_dc = RGB2SH(c) = (c − 0.5) / C0`, log scales, and opacity logits of the
//! opacity clamped into (1e-6, 1 − 1e-6) ([`logit`]).
//!
//! **Wet darkening** of a scene Gaussian at `p`, factor `f = 1 − k·w(p)`
//! ([`WetnessGrid::darkening_factor`]), scales its whole colour `c = 0.5 + Σ_k sh_k Y_k`:
//! `sh_dc' = (f·(0.5 + C0·sh_dc) − 0.5) / C0` and `sh_rest' = f·sh_rest`, so `c' = f·c` in
//! every view direction (and the renderer's clamp at 0 commutes with `f ≥ 0`).
//!
//! **Units**: all appearance lengths (scales, offsets) are scene units, as the preset
//! documents and as the simulation applies `surface_offset` to scene-space points.

use glam::{Quat, Vec3};
use rayon::prelude::*;

use super::collision::{CollidedGaussian, collided_gaussian};
use super::preset::EffectPreset;
use super::simulation::scene_box;
use super::trajectory::{FrameRecord, TrajectoryHeader};
use super::wetness::WetnessGrid;
use crate::rng::SplitMix64;
use crate::scene::frame::SimFrame;
use crate::splat::sh::sh_rest_coeffs;
use crate::splat::{Aabb, GaussianCloud, SH_C0, logit, rgb_to_sh_dc};

/// Errors of [`FrameComposer::from_header`].
#[derive(Debug, thiserror::Error)]
pub enum ComposeError {
    /// The run wetted a collision mesh's bounding box, which the trajectory does not store.
    #[error(
        "the trajectory's wetness grid spans the collision mesh's bounds, which the .wtraj file does not \
         store: pass the mesh bounds (the mesh the run used) to compose it"
    )]
    MissingMeshBounds,
}

/// Turns trajectory frames into the Gaussians to draw (see the module notes).
#[derive(Debug, Clone)]
pub struct FrameComposer {
    preset: EffectPreset,
    /// Key of the clone-offset streams (derived from the seed).
    clone_key: u64,
    /// Frame of the last pushed record.
    frame: u32,
    /// Active particles of the current frame: (id, position, rotation), finite only.
    active: Vec<(u32, Vec3, Quat)>,
    /// Collided Gaussians so far, encoded (SH degree 0).
    collided: GaussianCloud,
    wetness: Option<WetnessGrid>,
}

impl FrameComposer {
    /// A composer before the first frame.
    ///
    /// `wetness_bounds` is the box the simulation built its wetness grid over (the collision
    /// mesh's bounds, [`crate::mesh::CollisionMesh::bounds`]); `None` means the run had no
    /// mesh, and the grid spans the simulation box in scene space ([`scene_box`] of `frame`),
    /// as [`super::simulation::WeatherSimulation`] does. `seed` drives the clone offsets.
    pub fn new(preset: &EffectPreset, frame: &SimFrame, wetness_bounds: Option<Aabb>, seed: u64) -> Self {
        let wetness = preset.collision.wetness.as_ref().map(|w| {
            let bounds = wetness_bounds.unwrap_or_else(|| scene_box(frame));
            WetnessGrid::new(bounds, w)
        });
        Self {
            preset: preset.clone(),
            clone_key: SplitMix64::new(seed).next_u64(),
            frame: 0,
            active: Vec::new(),
            collided: GaussianCloud::with_degree(0),
            wetness,
        }
    }

    /// A composer for a trajectory file: its preset, frame and seed. `mesh_bounds` are the
    /// bounds of the collision mesh the run used; they are required only when the header says
    /// both that frames carry wetness and that a collision mesh was used.
    pub fn from_header(header: &TrajectoryHeader, mesh_bounds: Option<Aabb>) -> Result<Self, ComposeError> {
        let wet = header.flags.has_wetness && header.preset.collision.wetness.is_some();
        if wet && header.flags.collision_mesh && mesh_bounds.is_none() {
            return Err(ComposeError::MissingMeshBounds);
        }
        let bounds = if header.flags.collision_mesh { mesh_bounds } else { None };
        Ok(Self::new(&header.preset, &header.frame, bounds, header.seed))
    }

    /// Advances to `record` (records must come in frame order): replaces the active set,
    /// accumulates its freezes and updates the wetness grid.
    pub fn push(&mut self, record: &FrameRecord) {
        self.frame = record.frame;
        self.active.clear();
        let particles = record.ids.iter().zip(&record.positions).zip(&record.rotations);
        self.active
            .extend(particles.filter(|((_, p), q)| p.is_finite() && q.is_finite()).map(|((&id, &p), &q)| (id, p, q)));

        let collided = &self.preset.appearance.collided;
        let offset = collided.surface_offset;
        let visible = self.preset.collision.accumulate && collided.opacity > 0.0;
        for e in record.freezes.iter().filter(|e| e.position.is_finite() && e.normal.is_finite()) {
            if visible {
                let g =
                    CollidedGaussian { position: e.position, ..collided_gaussian(&self.preset, e.position, e.normal) };
                push_gaussian(&mut self.collided, g.position, g.scale, g.rotation, g.opacity, g.color);
            }
            if let Some(grid) = &mut self.wetness {
                grid.deposit(e.position - e.normal.normalize_or_zero() * offset);
            }
        }
        if let Some(grid) = &mut self.wetness {
            grid.end_frame(record.frame);
            if let Some(snapshot) = record.wetness.as_ref().filter(|s| s.resolution == grid.resolution) {
                grid.values.iter_mut().for_each(|v| *v = 0.0);
                for &(cell, v) in &snapshot.cells {
                    if let Some(slot) = grid.values.get_mut(cell as usize) {
                        *slot = v;
                    }
                }
            }
        }
    }

    /// Frame of the last pushed record (0 before the first).
    pub fn frame(&self) -> u32 {
        self.frame
    }

    /// Collided Gaussians accumulated so far (visible ones only: none for rain).
    pub fn collided_count(&self) -> usize {
        self.collided.len()
    }

    /// Drops the `n` oldest collided Gaussians (endless mode recycles settled particles; they
    /// are stored in the order their freeze events arrived). Returns how many were dropped.
    pub fn drop_oldest_collided(&mut self, n: usize) -> usize {
        let n = n.min(self.collided.len());
        if n > 0 {
            self.collided.retain_indices(|i| i >= n);
        }
        n
    }

    /// The wetness grid as of the current frame, for effects that have one.
    pub fn wetness(&self) -> Option<&WetnessGrid> {
        self.wetness.as_ref()
    }

    /// Opacity factor of the active particles at the current frame: `min(1, t / warmup)`.
    pub fn warmup_factor(&self) -> f32 {
        match self.preset.appearance.active.warmup_frames {
            0 => 1.0,
            w => (self.frame as f32 / w as f32).min(1.0),
        }
    }

    /// The weather's Gaussians of the current frame (SH degree 0): active particles, their
    /// clones, then all collided Gaussians so far.
    pub fn weather_gaussians(&self) -> GaussianCloud {
        let a = &self.preset.appearance;
        let ramp = self.warmup_factor();
        let opacity = a.active.opacity * ramp;
        let clones = a.clones.as_ref().filter(|c| c.opacity * ramp > 0.0);
        let per = 1 + clones.map_or(0, |c| c.count_per_particle as usize);
        let mut out = GaussianCloud::with_capacity(0, self.active.len() * per + self.collided.len());
        if opacity > 0.0 {
            for &(_, p, q) in &self.active {
                push_gaussian(&mut out, p, a.active.scale, q, opacity, a.active.color);
            }
        }
        if let Some(c) = clones {
            for &(id, p, q) in &self.active {
                for k in 0..c.count_per_particle {
                    let mut rng = SplitMix64::new(self.clone_key ^ (u64::from(id) << 32 | u64::from(k)));
                    let d = Vec3::new(
                        rng.range_f32(c.offset_min, c.offset_max),
                        rng.range_f32(c.offset_min, c.offset_max),
                        rng.range_f32(c.offset_min, c.offset_max),
                    );
                    push_gaussian(&mut out, p + d, c.scale, q, c.opacity * ramp, a.active.color);
                }
            }
        }
        append(&mut out, &self.collided);
        out
    }

    /// The scene with the current wetness darkening applied (a copy of it when dry or when
    /// the effect has no wetness).
    pub fn darkened_scene(&self, scene: &GaussianCloud) -> GaussianCloud {
        let mut out = scene.clone();
        let Some(grid) = self.wetness.as_ref().filter(|g| g.values.iter().any(|&v| v != 0.0)) else {
            return out;
        };
        let factors: Vec<f32> = scene.positions.par_iter().map(|&p| grid.darkening_factor(p)).collect();
        let rest = scene.rest_coeffs();
        let half = Vec3::splat(0.5);
        for (i, &f) in factors.iter().enumerate().filter(|(_, f)| **f != 1.0) {
            out.sh_dc[i] = (f * (half + SH_C0 * scene.sh_dc[i]) - half) / SH_C0;
            if let Some(coeffs) = out.sh_rest.get_mut(i * rest..(i + 1) * rest) {
                coeffs.iter_mut().for_each(|c| *c *= f);
            }
        }
        out
    }

    /// Everything to draw this frame: the darkened scene followed by the weather Gaussians,
    /// at the scene's SH degree (weather Gaussians get zero higher-order coefficients).
    pub fn compose(&self, scene: &GaussianCloud) -> GaussianCloud {
        let mut out = self.darkened_scene(scene);
        append(&mut out, &self.weather_gaussians());
        out
    }
}

/// Appends one Gaussian given its activated parameters (scale, opacity, linear RGB).
fn push_gaussian(cloud: &mut GaussianCloud, p: Vec3, scale: Vec3, q: Quat, opacity: f32, rgb: Vec3) {
    cloud.positions.push(p);
    cloud.log_scales.push(scale.ln());
    cloud.rotations.push(q);
    cloud.opacity_logits.push(logit(opacity));
    cloud.sh_dc.push(rgb_to_sh_dc(rgb));
    let rest = sh_rest_coeffs(cloud.sh_degree);
    cloud.sh_rest.resize(cloud.sh_rest.len() + rest, Vec3::ZERO);
}

/// Appends `src` (SH degree ≤ `dst`'s) to `dst`, padding higher SH coefficients with zeros.
fn append(dst: &mut GaussianCloud, src: &GaussianCloud) {
    let (dk, sk) = (dst.rest_coeffs(), src.rest_coeffs());
    dst.positions.extend_from_slice(&src.positions);
    dst.log_scales.extend_from_slice(&src.log_scales);
    dst.rotations.extend_from_slice(&src.rotations);
    dst.opacity_logits.extend_from_slice(&src.opacity_logits);
    dst.sh_dc.extend_from_slice(&src.sh_dc);
    if sk == dk {
        dst.sh_rest.extend_from_slice(&src.sh_rest);
        return;
    }
    dst.sh_rest.reserve(src.len() * dk);
    for i in 0..src.len() {
        let own = &src.sh_rest[i * sk..(i + 1) * sk];
        dst.sh_rest.extend(own.iter().take(dk).copied());
        dst.sh_rest.extend(std::iter::repeat_n(Vec3::ZERO, dk.saturating_sub(sk)));
    }
}
