//! Frame composition: a simulated trajectory, frame by frame, turned into the Gaussians that
//! are drawn — the scene (wetted by rain, covered by snow) plus the weather's Gaussians. One
//! stateful [`FrameComposer`] serves the CPU renderer, the Bevy plugin and the bake.
//!
//! Per pushed [`FrameRecord`] (frame `t`, in order) the composer keeps the frame's active
//! particles (with their physical rotations, [`Look::physical_rotation`]) and every collided
//! Gaussian so far; how they are drawn is [`super::look`]'s:
//! - every **freeze event** of an accumulating effect adds a collided Gaussian, shaped by
//!   [`collided_gaussian`] (flattened along the surface normal for sand) and faded by the
//!   weather volume's side walls. The event already holds the snapped position (the
//!   surface point plus normal × `surface_offset`), which is used as is. A particle that
//!   froze in frame `t` is drawn from frame `t` on (the reference draws it from `t + 1`, so
//!   it vanishes for a frame: it has already left the active set);
//! - the **surface grids** ([`Surfaces`]) follow the landings: each freeze deposits at its
//!   surface point (event position − normal × offset) into rain's wetness and snow's cover,
//!   and the grids decay by [`SurfaceGrid::end_frame`]. A record's sparse wetness snapshot,
//!   when present (every [`super::simulation::WETNESS_SNAPSHOT_INTERVAL`] frames), replaces
//!   the replayed wetness, so the darkening never drifts from the simulated one by more than a
//!   few frames' rounding. The cover exists only here (the physics does not read it).
//!
//! **The scene under the weather** ([`weather_scene`]). A scene Gaussian at `p` with colour
//! `c = 0.5 + Σ_k sh_k Y_k` (every view direction) becomes `c' = (1 − k)·f·c + k·s`:
//! - wet darkening `f = 1 − darkening · w(p)` (1 without rain), `w` the wetness;
//! - snow cover `k = strength · min(1, cover(p)) · facing(n)` towards the snow colour `s`,
//!   `n` the Gaussian's shortest axis (the normal of a flat splat, the convention of
//!   normal-from-splat methods) and `facing(n) = clamp((|n·up| − facing) / (1 − facing), 0, 1)`;
//!   walls take none, and surfaces under a roof take none because the snow landed on the roof,
//!   cells above them.
//!
//! In SH terms `sh_dc' = ((1 − k)·f·(0.5 + C0·sh_dc) + k·s − 0.5) / C0` and
//! `sh_rest' = (1 − k)·f·sh_rest`, so `c' = (1 − k)·f·c + k·s` in every direction (and the
//! renderer's clamp at 0 commutes, all terms being ≥ 0). As the cover grows `c'` moves
//! monotonically from `f·c` towards `s`; when it melts away, `c` returns exactly.
//!
//! **Units**: all appearance lengths (scales, offsets) are scene units, as the preset
//! documents and as the simulation applies `surface_offset` to scene-space points.

use glam::{Quat, Vec3};

use super::collision::collided_gaussian;
use super::look::{ActiveParticle, FrameParticles, Look, WeatherSplat};
use super::preset::EffectPreset;
use super::shading::{SurfaceShading, facing};
use super::simulation::scene_box;
use super::surface::{GridParams, SurfaceGrid};
use super::trajectory::{FrameRecord, TrajectoryHeader};
use crate::splat::packed::shortest_axis;
use crate::splat::{Aabb, GaussianCloud};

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

/// The grids through which landed weather changes the scene (see the module notes).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Surfaces {
    /// Rain's wetness.
    pub wetness: Option<SurfaceGrid>,
    /// Snow's cover.
    pub cover: Option<SurfaceGrid>,
}

impl Surfaces {
    /// The effect's grids over `bounds` (scene space; the collision mesh's, else the box's),
    /// for landings at the emission rate of `look`.
    pub fn new(look: &Look, bounds: Aabb) -> Self {
        let c = &look.preset.collision;
        let flux = look.preset.density(look.volume.ground_area(&look.frame));
        Self {
            wetness: c.wetness.as_ref().map(|w| SurfaceGrid::new(bounds, &GridParams::from(w))),
            cover: c.cover.as_ref().map(|cs| SurfaceGrid::new(bounds, &GridParams::cover(cs, bounds, flux))),
        }
    }

    /// Whether the effect has a grid that changes the scene.
    pub fn any(&self) -> bool {
        self.wetness.is_some() || self.cover.is_some()
    }

    /// Whether every grid is empty (the scene looks as captured).
    pub fn is_clear(&self) -> bool {
        let clear = |g: &Option<SurfaceGrid>| g.as_ref().is_none_or(|g| g.values.iter().all(|&v| v == 0.0));
        clear(&self.wetness) && clear(&self.cover)
    }
}

/// Turns trajectory frames into the Gaussians to draw (see the module notes).
#[derive(Debug, Clone)]
pub struct FrameComposer {
    look: Look,
    /// Frame of the last pushed record.
    frame: u32,
    /// Active particles of the current frame, finite only.
    active: Vec<ActiveParticle>,
    /// Collided Gaussians so far (visible ones), in the order their freezes arrived.
    collided: Vec<WeatherSplat>,
    /// Whether pushes add collided Gaussians ([`Self::set_keeps_collided`]).
    keeps_collided: bool,
    surfaces: Surfaces,
}

impl FrameComposer {
    /// A composer before the first frame.
    ///
    /// `surface_bounds` is the box the simulation built its wetness grid over (the collision
    /// mesh's bounds, [`crate::mesh::CollisionMesh::bounds`]); `None` means the run had no
    /// mesh, and the grids span the simulation box in scene space ([`scene_box`]), as
    /// [`super::simulation::WeatherSimulation`] does.
    pub fn new(look: Look, surface_bounds: Option<Aabb>) -> Self {
        let bounds = surface_bounds.unwrap_or_else(|| scene_box(&look.frame));
        let surfaces = Surfaces::new(&look, bounds);
        Self { look, frame: 0, active: Vec::new(), collided: Vec::new(), keeps_collided: true, surfaces }
    }

    /// A composer for a trajectory file: its preset, frame, volume and seed. `mesh_bounds` are
    /// the bounds of the collision mesh the run used; they are required only when the header
    /// says both that frames carry wetness and that a collision mesh was used.
    pub fn from_header(header: &TrajectoryHeader, mesh_bounds: Option<Aabb>) -> Result<Self, ComposeError> {
        let wet = header.flags.has_wetness && header.preset.collision.wetness.is_some();
        if wet && header.flags.collision_mesh && mesh_bounds.is_none() {
            return Err(ComposeError::MissingMeshBounds);
        }
        let bounds = if header.flags.collision_mesh { mesh_bounds } else { None };
        Ok(Self::new(Look::from_header(header), bounds))
    }

    /// Advances to `record` (records must come in frame order): replaces the active set,
    /// accumulates its freezes and updates the surface grids.
    pub fn push(&mut self, record: &FrameRecord) {
        self.frame = record.frame;
        self.active.clear();
        let look = &self.look;
        let t = record.frame;
        let particles = record.ids.iter().zip(&record.positions).zip(&record.rotations).enumerate();
        self.active.extend(particles.filter(|(_, ((_, p), q))| p.is_finite() && q.is_finite()).map(
            |(k, ((&id, &position), &rotation))| ActiveParticle {
                id,
                position,
                rotation: look.physical_rotation(id, t, rotation),
                velocity: record.velocities.get(k).copied().filter(|v| v.is_finite()).unwrap_or(Vec3::ZERO),
            },
        ));

        let preset = &self.look.preset;
        let collided = &preset.appearance.collided;
        let offset = collided.surface_offset;
        let visible = self.keeps_collided && preset.collision.accumulate && collided.opacity > 0.0;
        for e in record.freezes.iter().filter(|e| e.position.is_finite() && e.normal.is_finite()) {
            if visible {
                let g = collided_gaussian(preset, e.position, e.normal);
                self.collided.push(WeatherSplat {
                    position: e.position,
                    log_scale: g.scale.ln(),
                    rotation: g.rotation,
                    opacity: g.opacity * self.look.side_fade(e.position),
                    color: g.color,
                });
            }
            let surface = e.position - e.normal.normalize_or_zero() * offset;
            let fade = self.look.side_fade(e.position);
            for grid in [&mut self.surfaces.wetness, &mut self.surfaces.cover].into_iter().flatten() {
                grid.deposit(surface, fade);
            }
        }
        if let Some(grid) = &mut self.surfaces.cover {
            grid.end_frame(record.frame);
        }
        if let Some(grid) = &mut self.surfaces.wetness {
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

    /// Whether pushed freezes add collided Gaussians (the default). An app that draws them
    /// elsewhere — the GPU weather writes them on the GPU — turns it off; the surface grids
    /// still follow every landing.
    pub fn set_keeps_collided(&mut self, keeps: bool) {
        self.keeps_collided = keeps;
    }

    /// Frame of the last pushed record (0 before the first).
    pub fn frame(&self) -> u32 {
        self.frame
    }

    /// Collided Gaussians accumulated so far (visible ones only: none for rain).
    pub fn collided_count(&self) -> usize {
        self.collided.len()
    }

    /// Drops the `n` oldest collided Gaussians (endless mode recycles collided particles; they
    /// are stored in the order their freeze events arrived). Returns how many were dropped.
    pub fn drop_oldest_collided(&mut self, n: usize) -> usize {
        let n = n.min(self.collided.len());
        self.collided.drain(..n);
        n
    }

    /// The effect.
    pub fn preset(&self) -> &EffectPreset {
        &self.look.preset
    }

    /// The run's look.
    pub fn look(&self) -> &Look {
        &self.look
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
        FrameParticles { look: &self.look, t: self.frame, active: &self.active, collided: &self.collided }
    }

    /// The surface grids as of the current frame.
    pub fn surfaces(&self) -> &Surfaces {
        &self.surfaces
    }

    /// The wetness grid as of the current frame, for effects that have one.
    pub fn wetness(&self) -> Option<&SurfaceGrid> {
        self.surfaces.wetness.as_ref()
    }

    /// The snow cover grid as of the current frame, for effects that have one.
    pub fn cover(&self) -> Option<&SurfaceGrid> {
        self.surfaces.cover.as_ref()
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

    /// The grids and constants through which the weather so far changes the scene's colours,
    /// for a renderer that applies them as it draws (the GPU projection).
    pub fn shading(&self) -> SurfaceShading {
        SurfaceShading::of(&self.surfaces, &self.look)
    }

    /// The scene as the weather has changed it so far ([`weather_scene`]; a copy when it has
    /// not).
    pub fn weathered_scene(&self, scene: &GaussianCloud) -> GaussianCloud {
        weather_scene(scene, &self.surfaces, &self.look)
    }

    /// Everything to draw this frame: the weathered scene followed by the weather Gaussians,
    /// at the scene's SH degree (weather Gaussians get zero higher-order coefficients).
    pub fn compose(&self, scene: &GaussianCloud) -> GaussianCloud {
        self.compose_with(scene, &self.weather_gaussians())
    }

    /// The weathered scene followed by `weather` (e.g. a baked effect's Gaussians).
    pub fn compose_with(&self, scene: &GaussianCloud, weather: &GaussianCloud) -> GaussianCloud {
        let mut out = self.weathered_scene(scene);
        out.append(weather);
        out
    }
}

/// How much the snow cover of `look`'s preset may whiten a Gaussian with `rotation` and log
/// scales `log_scale`: `facing(n)` of its shortest axis (see the module notes).
pub fn cover_facing(look: &Look, rotation: Quat, log_scale: Vec3) -> f32 {
    let Some(c) = look.preset.collision.cover.as_ref() else { return 0.0 };
    shortest_axis(rotation, log_scale).map_or(0.0, |n| facing(n, look.frame.up_in_scene(), c.facing))
}

/// `scene` as the weather of `surfaces` has changed it (see the module notes): darkened where
/// wet, whitened where snow covers upward-facing surfaces. A copy when every grid is empty.
pub fn weather_scene(scene: &GaussianCloud, surfaces: &Surfaces, look: &Look) -> GaussianCloud {
    SurfaceShading::of(surfaces, look).apply(scene)
}
