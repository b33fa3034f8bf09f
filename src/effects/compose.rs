//! Frame composition: a simulated trajectory, frame by frame, turned into the Gaussians that
//! are drawn — the scene (darkened where rain wet it) plus the weather's Gaussians. One
//! stateful [`FrameComposer`] serves the CPU renderer, the Bevy plugin and the bake.
//!
//! Per pushed [`FrameRecord`] (frame `t`, in order) the composer keeps the frame's active
//! particles and every collided Gaussian so far; how they are drawn is [`super::look`]'s:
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
//! **Wet darkening** of a scene Gaussian at `p`, factor `f = 1 − k·w(p)`
//! ([`WetnessGrid::darkening_factor`]), scales its whole colour `c = 0.5 + Σ_k sh_k Y_k`:
//! `sh_dc' = (f·(0.5 + C0·sh_dc) − 0.5) / C0` and `sh_rest' = f·sh_rest`, so `c' = f·c` in
//! every view direction (and the renderer's clamp at 0 commutes with `f ≥ 0`).
//!
//! **Units**: all appearance lengths (scales, offsets) are scene units, as the preset
//! documents and as the simulation applies `surface_offset` to scene-space points.

use glam::Vec3;
use rayon::prelude::*;

use super::collision::collided_gaussian;
use super::look::{ActiveParticle, FrameParticles, WeatherSplat, clone_key};
use super::preset::EffectPreset;
use super::simulation::scene_box;
use super::trajectory::{FrameRecord, TrajectoryHeader};
use super::wetness::WetnessGrid;
use crate::scene::frame::SimFrame;
use crate::splat::{Aabb, GaussianCloud, SH_C0};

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
    /// Active particles of the current frame, finite only.
    active: Vec<ActiveParticle>,
    /// Collided Gaussians so far (visible ones), in the order their freezes arrived.
    collided: Vec<WeatherSplat>,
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
            clone_key: clone_key(seed),
            frame: 0,
            active: Vec::new(),
            collided: Vec::new(),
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
        self.active.extend(
            particles
                .filter(|((_, p), q)| p.is_finite() && q.is_finite())
                .map(|((&id, &position), &rotation)| ActiveParticle { id, position, rotation }),
        );

        let collided = &self.preset.appearance.collided;
        let offset = collided.surface_offset;
        let visible = self.preset.collision.accumulate && collided.opacity > 0.0;
        for e in record.freezes.iter().filter(|e| e.position.is_finite() && e.normal.is_finite()) {
            if visible {
                let g = collided_gaussian(&self.preset, e.position, e.normal);
                self.collided.push(WeatherSplat {
                    position: e.position,
                    log_scale: g.scale.ln(),
                    rotation: g.rotation,
                    opacity: g.opacity,
                    color: g.color,
                });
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
        self.collided.drain(..n);
        n
    }

    /// The effect.
    pub fn preset(&self) -> &EffectPreset {
        &self.preset
    }

    /// Active particles of the current frame.
    pub fn active(&self) -> &[ActiveParticle] {
        &self.active
    }

    /// Collided Gaussians so far, oldest first, as the physics draws them.
    pub fn collided(&self) -> &[WeatherSplat] {
        &self.collided
    }

    /// The current frame's particles, for drawing ([`FrameParticles`]).
    pub fn particles(&self) -> FrameParticles<'_> {
        FrameParticles {
            preset: &self.preset,
            frame: self.frame,
            clone_key: self.clone_key,
            active: &self.active,
            collided: &self.collided,
        }
    }

    /// The key of the clone offsets (a function of the run's seed).
    pub fn clone_key(&self) -> u64 {
        self.clone_key
    }

    /// The wetness grid as of the current frame, for effects that have one.
    pub fn wetness(&self) -> Option<&WetnessGrid> {
        self.wetness.as_ref()
    }

    /// Opacity factor of the active particles at the current frame: `min(1, t / warmup)`.
    pub fn warmup_factor(&self) -> f32 {
        self.particles().ramp()
    }

    /// The weather's Gaussians of the current frame (SH degree 0), in drawing order
    /// ([`FrameParticles::sources`]): active particles, their clones, then all collided
    /// Gaussians so far.
    pub fn weather_gaussians(&self) -> GaussianCloud {
        self.particles().gaussians()
    }

    /// The scene with the current wetness darkening applied (a copy of it when dry or when
    /// the effect has no wetness).
    pub fn darkened_scene(&self, scene: &GaussianCloud) -> GaussianCloud {
        match self.wetness.as_ref() {
            Some(grid) => darken_scene(scene, grid),
            None => scene.clone(),
        }
    }

    /// Everything to draw this frame: the darkened scene followed by the weather Gaussians,
    /// at the scene's SH degree (weather Gaussians get zero higher-order coefficients).
    pub fn compose(&self, scene: &GaussianCloud) -> GaussianCloud {
        self.compose_with(scene, &self.weather_gaussians())
    }

    /// The darkened scene followed by `weather` (e.g. a baked effect's Gaussians).
    pub fn compose_with(&self, scene: &GaussianCloud, weather: &GaussianCloud) -> GaussianCloud {
        let mut out = self.darkened_scene(scene);
        out.append(weather);
        out
    }
}

/// `scene` darkened by the wetness of `grid` (a copy when the grid is dry; see the module
/// notes for the colour scaling).
pub fn darken_scene(scene: &GaussianCloud, grid: &WetnessGrid) -> GaussianCloud {
    let mut out = scene.clone();
    if grid.values.iter().all(|&v| v == 0.0) {
        return out;
    }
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
