//! The data model of a weather effect: every parameter of the paper's four effects.
//!
//! One [`EffectPreset`] describes one effect end to end — the MPM material of the emitted
//! particles, the emitter, the solver frame, the rule that turns a moving particle into a
//! collided one, how active and collided particles look, how collisions are handled, and
//! the prompt of the appearance bake. Presets are plain data, read from and written to
//! `.weather.ron` files (see [`super::builtin`] for the four shipped ones).
//!
//! Units, stated on every field:
//! - **simulation units**: the normalised simulation box. The scene is ground-aligned,
//!   scaled so its longest side is 1 and its bottom sits at y = 0 (reference code §1.2).
//!   The solver treats this box as one metre with SI material constants, so velocities are
//!   simulation units per second and gravity simulation units per second².
//! - **scene units**: the world frame of the captured splat scene (Gaussian scales, surface
//!   offsets, clone offsets — the reference renderers apply these after the inverse
//!   normalisation).
//! - **per frame**: one simulation frame is `frame_dt` seconds of simulated time (4 ms in
//!   the reference), several MPM substeps.
//!
//! "Reference" below means the Let it Snow! code (`let_it_snow_code.md`), "supplement"
//! the paper's supplementary material, §8.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::sim::MaterialSpec;

/// A complete, self-contained description of one weather effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EffectPreset {
    /// Short identifier, e.g. `snowfall`; the built-in presets use their file stem.
    pub name: String,
    /// One sentence for users, shown by `splat-weather effects`.
    pub description: String,
    /// MPM material of the emitted particles (supplement §8.3, reference §1.3–1.4).
    pub material: MaterialSpec,
    /// Where, how many and how fast particles are emitted (supplement §8.3, reference §1.5).
    pub emitter: EmitterSettings,
    /// Gravity in simulation units per second² (supplement §8.3; reference configs `gravity`).
    pub gravity: Vec3,
    /// MPM grid cells per side of the unit simulation box (reference `grid_resolution` = 64,
    /// supplement §8.1: 64³).
    pub grid_resolution: u32,
    /// Number of simulation frames (reference `num_simulation_steps` = 500, supplement §8.1).
    pub frames: u32,
    /// Simulated seconds per frame (reference `--mpm_step_size` = 4e-3 s; the solver splits
    /// it into substeps of at most 2e-2·dx).
    pub frame_dt: f32,
    /// When a moving particle stops and becomes a collided one (reference §1.6).
    pub freeze: FreezeSettings,
    /// Look of active (moving) and collided (landed) particles (reference §2, §6).
    pub appearance: AppearanceSettings,
    /// What happens to collided particles (supplement §8.2, reference §2).
    pub collision: CollisionSettings,
    /// Text prompt and regulariser weights of the Video-SDS appearance bake (supplement §8.1, §8.4).
    pub bake: BakeSettings,
}

impl EffectPreset {
    /// Number of emission batches over the run: frames 0, interval, 2·interval, … below
    /// `frames` (reference: 250).
    pub fn batch_count(&self) -> u64 {
        u64::from(self.frames).div_ceil(u64::from(self.emitter.interval_frames.max(1)))
    }

    /// Particles the emitter releases per batch on average, for a weather volume with
    /// `ground_area` scene units² of ground (the reference: 1000 per batch; fog 5000).
    pub fn mean_batch_size(&self, ground_area: f32) -> f64 {
        match self.emitter.rate {
            EmissionRate::PerBatch(n) => f64::from(n),
            EmissionRate::Density(d) => f64::from(d) * f64::from(ground_area) * self.batch_seconds(),
        }
    }

    /// Simulated seconds between two batches.
    pub fn batch_seconds(&self) -> f64 {
        f64::from(self.emitter.interval_frames.max(1)) * f64::from(self.frame_dt)
    }

    /// The emission rate as particles per second per scene unit² of ground, for a volume with
    /// `ground_area` scene units² (a fixed per-batch count converted).
    pub fn density(&self, ground_area: f32) -> f64 {
        match self.emitter.rate {
            EmissionRate::Density(d) => f64::from(d),
            EmissionRate::PerBatch(n) => f64::from(n) / (self.batch_seconds() * f64::from(ground_area).max(1e-30)),
        }
    }

    /// Particles emitted over the whole run on average (the reference: 250k; fog 1.25M).
    pub fn emitted_particle_count(&self, ground_area: f32) -> f64 {
        self.batch_count() as f64 * self.mean_batch_size(ground_area)
    }

    /// Simulated time of the whole run, seconds (reference: 500 × 4 ms = 2 s).
    pub fn simulated_seconds(&self) -> f32 {
        self.frames as f32 * self.frame_dt
    }
}

/// Where emitted particles are placed in the emitter region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum EmissionMode {
    /// Particles are born in a thin slab above the scene and fall into it (snow, rain). The
    /// reference uses y ∈ [0.80, 0.95]; note that this band can lie inside tall geometry.
    Top,
    /// Particles are born throughout the scene volume (fog, and sand in the reference code,
    /// which picks this branch whenever |initial_velocity.y| < 0.01), y ∈ [0.05, 0.95].
    Volumetric,
}

impl EmissionMode {
    /// Lower-case name for messages and listings.
    pub fn label(self) -> &'static str {
        match self {
            EmissionMode::Top => "top",
            EmissionMode::Volumetric => "volumetric",
        }
    }
}

/// An axis-aligned box in the normalised simulation box [0, 1]³.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmissionRegion {
    /// Lower corner, simulation units.
    pub min: Vec3,
    /// Upper corner, simulation units; strictly greater than `min` on every axis.
    pub max: Vec3,
}

impl EmissionRegion {
    /// Edge lengths, simulation units.
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    /// Whether `point` lies inside the box (boundary included).
    pub fn contains(&self, point: Vec3) -> bool {
        point.cmpge(self.min).all() && point.cmple(self.max).all()
    }
}

/// Largest batch: far above the reference's 5000, low enough that a typo (an extra zero or
/// three) cannot allocate gigabytes per frame. Presets are checked against it, and the emitter
/// caps a `Density` batch, whose size depends on the scene, at it.
pub const MAX_PARTICLES_PER_BATCH: u32 = 10_000_000;

/// How many particles the emitter releases.
///
/// The reference emits a fixed 1000 particles per batch (fog 5000) into its unit box, so a
/// small object capture and a large garden get the same number of flakes: a blizzard on the
/// one, a few flakes on the other. `Density` states the rate in the scene's own units, so
/// the same preset gives the same flakes per square metre everywhere. The conversion for a
/// scene whose simulation box has side `L` scene units (`L = 1 / SimFrame::scale`), weather
/// region `a × b` box units and batches every `k` frames of `Δt` seconds:
///
/// ```text
/// density = per_batch / (k · Δt · a · b · L²)      particles / s / scene unit²
/// ```
///
/// For the paper's setup (1000 per batch, k = 2, Δt = 4 ms, a = b = 0.9) that is
/// 1.54e5 / L²: on a garden whose box is 8 m across, 2,400 flakes per second per m².
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum EmissionRate {
    /// Particles per simulated second per scene unit² of ground (the weather volume's x–z
    /// area, [`crate::effects::volume::WeatherVolume::ground_area`]). Fractions carry over
    /// from batch to batch, so the long-run rate is exact.
    Density(f32),
    /// A fixed count per batch whatever the scene's size (the reference's setting).
    PerBatch(u32),
}

/// The particle emitter. A batch is emitted before stepping on every frame `f` with
/// `f % interval_frames == 0` (reference §1.5: frames 0, 2, …, 498, i.e. 250 batches).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmitterSettings {
    /// Top or volumetric emission; informs how the region is meant (see [`EmissionMode`]).
    pub mode: EmissionMode,
    /// Box in which positions are drawn uniformly, simulation units. Reference: x, z ∈
    /// [0.05, 0.95]; y ∈ [0.80, 0.95] for top emission, [0.05, 0.95] for volumetric.
    pub region: EmissionRegion,
    /// How many particles per batch ([`EmissionRate`]; the reference's
    /// `num_particles_per_emission` is `PerBatch(1000)`, fog `PerBatch(5000)`).
    pub rate: EmissionRate,
    /// Frames between batches (reference `emission_interval` = 2).
    pub interval_frames: u32,
    /// Mean initial velocity, simulation units per second (reference `initial_velocity`).
    pub initial_velocity: Vec3,
    /// Per-axis half-range v of the velocity perturbation, simulation units per second: each
    /// particle independently gets `initial_velocity + U(−v, v)` per axis.
    ///
    /// This is per particle. The reference code draws the same distribution but passes only
    /// the *mean over the batch* to the solver, so every particle of a batch shares one
    /// velocity and the variation is averaged away — a bug we do not reproduce.
    pub velocity_variation: Vec3,
}

/// The test that turns an active particle into a collided ("static") one, run once per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum FreezeRule {
    /// Landed when |Δy| over one frame is below the threshold, or when the particle leaves
    /// the box (y < 0, x or z outside [0, 1]). Reference `update_active_snow_particles`,
    /// which the reference driver uses for every effect; ours for snow and rain.
    VerticalDisplacement,
    /// Landed when the full displacement ‖Δx‖ over one frame is below the threshold, or when
    /// the particle leaves the box. Reference `update_active_sand_particles` (not called by
    /// the reference driver, under whose snow rule wind-driven sand freezes at once).
    Displacement,
    /// Never landed by motion; a particle that leaves the unit box is removed, never snapped
    /// or accumulated. Our reading of the reference's fog rule, whose own test
    /// (`x > thr or y < 0 or z > thr`) compares coordinates with a displacement threshold.
    LeaveBoxOnly,
}

impl FreezeRule {
    /// Human-readable form of the test, used in listings.
    pub fn label(self) -> &'static str {
        match self {
            FreezeRule::VerticalDisplacement => "|Δy| per frame < threshold, or out of box",
            FreezeRule::Displacement => "‖Δx‖ per frame < threshold, or out of box",
            FreezeRule::LeaveBoxOnly => "never by motion; removed when out of box",
        }
    }
}

/// When a moving particle stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreezeSettings {
    /// The test (see [`FreezeRule`]).
    pub rule: FreezeRule,
    /// Displacement threshold, simulation units **per frame** (not per second): reference
    /// `active_threshold` = 0.001, i.e. ≈ 0.25 units/s at 4 ms frames. Unused by
    /// [`FreezeRule::LeaveBoxOnly`].
    pub threshold: f32,
}

/// Look of the effect's Gaussians. All effect Gaussians have identity rotation (reference §2),
/// so a 3-vector scale is along the world axes of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppearanceSettings {
    /// Moving particles.
    pub active: ActiveAppearance,
    /// Particles that have collided (landed) and were snapped onto the surface.
    pub collided: CollidedAppearance,
    /// Extra Gaussians drawn near each moving particle (sand only in the reference).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clones: Option<CloneSettings>,
    /// Width, box units, over which moving particles fade out towards the weather volume's
    /// side walls and top, and towards bare ground ([`crate::effects::volume`]); collided
    /// ones, and what landings deposit into the wetness and cover grids, fade by the side
    /// walls only. 0: no fade (the reference).
    #[serde(default)]
    pub edge_fade: f32,
}

/// Look of moving particles (the paper's A_init^active, supplement §8.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActiveAppearance {
    /// Per-axis standard deviation of the Gaussian, scene units (activated, not log). Rain
    /// uses it as the streak shape, elongated along y.
    pub scale: Vec3,
    /// Opacity in [0, 1] once warmed up.
    pub opacity: f32,
    /// Linear RGB colour, each channel in [0, 1].
    pub color: Vec3,
    /// Opacity ramps as `opacity · min(1, frame / warmup_frames)`; 0 disables the ramp
    /// (reference snow `WARMUP_FRAMES` = 250; the other renderers have none).
    pub warmup_frames: u32,
    /// Per-particle size spread σ, dimensionless: each particle's scale is multiplied by
    /// `exp(σ·z)`, z ~ N(0, 1) (log-normal with median 1). 0: all the same size (the reference).
    #[serde(default)]
    pub size_variation: f32,
    /// Per-particle opacity spread v in [0, 1]: each particle's opacity is multiplied by
    /// U(1 − v, 1). 0: all the same (the reference).
    #[serde(default)]
    pub opacity_variation: f32,
    /// Mean tumbling speed, radians per simulated second: each particle turns about its own
    /// uniformly random axis at `spin · U(0.5, 1.5)` from a random start angle (snowflakes;
    /// visible only for an anisotropic `scale`). 0: no tumbling (the reference).
    #[serde(default)]
    pub spin: f32,
    /// Motion blur, as an exposure in simulation frames: a particle moving at |v| is drawn
    /// along v with its variance there raised by L²/12, L = streak · frame_dt · |v| (a box of
    /// length L convolved with the Gaussian), so rain draws as streaks that lengthen with
    /// speed. 0: no streaks (the Gaussian keeps its rotation).
    #[serde(default)]
    pub streak: f32,
}

/// Look of collided particles (the paper's A_init^collided, supplement §8.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollidedAppearance {
    /// Per-axis standard deviation, scene units (reference `surface_scale`, 0.005; snow
    /// 0.015 at commit 602a). For sand, the axis along the surface normal is further
    /// multiplied by `anisotropy`.
    pub scale: Vec3,
    /// Opacity in [0, 1] (reference: snow 1.0, sand 0.7, rain 0 — fallen rain is invisible
    /// and shows only as wetness).
    pub opacity: f32,
    /// Linear RGB colour, each channel in [0, 1]. For rain this is the fallen-rain colour
    /// (`fallen_colors` in the reference renderer, absent from its config).
    pub color: Vec3,
    /// Distance from the closest mesh point along its normal, scene units (reference
    /// `surface_offset`: 0.001; snow 0.003 at commit 602a).
    pub surface_offset: f32,
    /// Factor on the scale along the surface normal; 1 keeps the Gaussian as is, < 1
    /// flattens it into a thin layer on the surface (supplement §8.2, sand). Applied when
    /// `collision.flatten` is set.
    pub anisotropy: f32,
}

/// Clones of each moving particle (reference sandstorm renderer: one clone per particle at
/// `pos + U(offset_min, offset_max)` per axis, always positive, scene units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CloneSettings {
    /// Clones per moving particle (reference: 1).
    pub count_per_particle: u32,
    /// Lower bound of the per-axis offset, scene units (reference 0.001).
    pub offset_min: f32,
    /// Upper bound of the per-axis offset, scene units (reference 0.005).
    pub offset_max: f32,
    /// Per-axis standard deviation of a clone, scene units (reference `clone_scale`, not in
    /// its config).
    pub scale: Vec3,
    /// Opacity of a clone in [0, 1] (reference `clone_opacity`, not in its config).
    pub opacity: f32,
}

/// What happens when a particle collides (supplement §8.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionSettings {
    /// Collided particles are snapped to the closest mesh point (plus the surface offset) and
    /// stay drawn from the next frame on with the collided appearance (snow, sand; rain too,
    /// at zero opacity). False: they are dropped (fog).
    pub accumulate: bool,
    /// Scale collided Gaussians by `appearance.collided.anisotropy` along the surface normal
    /// (sand's thin, flat accumulations). The reference flattens world z instead, a bug.
    pub flatten: bool,
    /// Surface wetness grid that darkens the scene where rain lands (rain only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wetness: Option<WetnessSettings>,
    /// Snow cover grid that whitens the scene's upward-facing surfaces where snow lands.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cover: Option<CoverSettings>,
}

/// The rain wetness grid (supplement §8.2; reference `WetnessGrid`, present only in the
/// reference's commented-out code). The grid spans the collision mesh's bounding box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WetnessSettings {
    /// Cells per side of the grid over the mesh bounds (reference `wetness_grid_res` = 64).
    pub resolution: u32,
    /// Wetness added per collided particle, spread by the kernel (reference intensity 0.5).
    pub deposit: f32,
    /// Radius r of the (2r+1)³ Gaussian kernel (σ = r/2), cells (reference call uses 2).
    pub kernel_radius: u32,
    /// Factor applied to the whole grid at each decay, in (0, 1] (reference 0.95).
    pub decay_rate: f32,
    /// Frames between decays (reference `decay_steps`, not in its config).
    pub decay_interval_frames: u32,
    /// Maximum relative darkening: colour · (1 − darkening · wetness), wetness clamped to
    /// [0, 1] (reference 0.2).
    pub darkening: f32,
}

/// The snow cover of the scene (the paper's "snow cover of the background over time"): a
/// grid like the wetness grid ([`crate::effects::surface::SurfaceGrid`], the same deposit,
/// kernel and decay), over the same box. Each collided particle raises the cover around where
/// it landed; a scene Gaussian at `p` whose normal `n` (its shortest axis) faces up whitens to
/// `lerp(c, color, strength · min(1, cover(p)) · facing(n))`, with
/// `facing(n) = clamp((|n·up| − facing) / (1 − facing), 0, 1)`. When no particle has landed
/// for `melt_interval_frames` frames (the snowfall stopped), the cover melts by `melt_rate`
/// each such interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoverSettings {
    /// Cells per side of the grid over the mesh bounds.
    pub resolution: u32,
    /// Radius r of the (2r+1)³ Gaussian kernel (σ = r/2), cells.
    pub kernel_radius: u32,
    /// Simulated seconds of snowfall, at the preset's emission rate, after which a horizontal
    /// surface is fully covered (cover 1). Sets the deposit per landed particle from the grid's
    /// cell area, so the cover builds at the same speed on every scene size.
    pub full_seconds: f32,
    /// Factor on the whole grid per melt interval once snowfall has stopped, in (0, 1].
    pub melt_rate: f32,
    /// Frames without a landing that make one melt interval.
    pub melt_interval_frames: u32,
    /// Linear RGB of fresh snow cover.
    pub color: Vec3,
    /// How far a fully covered, upward-facing Gaussian goes towards `color`, in [0, 1].
    pub strength: f32,
    /// |cos| of the normal's angle to up below which a surface takes no cover, in [0, 1):
    /// walls stay bare, steep slopes take a little.
    pub facing: f32,
}

/// Settings of the Video-SDS appearance bake (supplement §8.1, §8.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BakeSettings {
    /// Text prompt with a `{scene_description}` placeholder (supplement §8.4).
    pub prompt_template: String,
    /// Regulariser weights, each multiplied by the detached |L_SDS| (supplement §8.1).
    pub regularisation: RegularisationWeights,
}

/// The text placeholder that [`BakeSettings::prompt`] replaces.
pub const SCENE_DESCRIPTION_PLACEHOLDER: &str = "{scene_description}";

impl BakeSettings {
    /// The prompt for one scene, e.g. `prompt("A table with a vase on it in a garden")`.
    pub fn prompt(&self, scene_description: &str) -> String {
        self.prompt_template.replace(SCENE_DESCRIPTION_PLACEHOLDER, scene_description)
    }
}

/// Regulariser weights of the bake, dimensionless, relative to |L_SDS| (supplement §8.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegularisationWeights {
    /// λ_xyz, position deviation from the simulated trajectory (0.1).
    pub position: f32,
    /// λ_vel, velocity deviation (0.1).
    pub velocity: f32,
    /// λ_rot, angular velocity (0.1).
    pub rotation: f32,
    /// λ_σ^active, opacity drift of active particles (1.0).
    pub active_opacity: f32,
    /// λ_S^active, scale drift of active particles (1.0).
    pub active_scale: f32,
    /// λ_C^active, colour drift of active particles (35.0).
    pub active_color: f32,
    /// λ_σ^collided (35.0).
    pub collided_opacity: f32,
    /// λ_S^collided (35.0).
    pub collided_scale: f32,
    /// λ_C^collided (35.0).
    pub collided_color: f32,
}

/// Maps the Rust name of a preset struct (what RON's errors report) to its dotted path in a
/// `.weather.ron` file, so that an unknown key is reported as e.g. `appearance.active.foo`.
pub(crate) fn section_path(struct_name: &str) -> Option<&'static str> {
    Some(match struct_name {
        "EffectPreset" => "",
        "MaterialSpec" => "material",
        "EmitterSettings" => "emitter",
        "EmissionRegion" => "emitter.region",
        "FreezeSettings" => "freeze",
        "AppearanceSettings" => "appearance",
        "ActiveAppearance" => "appearance.active",
        "CollidedAppearance" => "appearance.collided",
        "CloneSettings" => "appearance.clones",
        "CollisionSettings" => "collision",
        "WetnessSettings" => "collision.wetness",
        "CoverSettings" => "collision.cover",
        "BakeSettings" => "bake",
        "RegularisationWeights" => "bake.regularisation",
        _ => return None,
    })
}
