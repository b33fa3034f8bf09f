//! `MpmSolver`: the MLS-MPM substep (Hu et al. 2018) with APIC transfers (Jiang et al. 2015).
//!
//! One substep of length `dt`, with `V_p = dx³`, `m_p = ρ dx³`, `D_p = dx²/4 I`:
//!
//! ```text
//! P2G   m_i    = Σ_p w_ip m_p
//!       (mv)_i = Σ_p w_ip [m_p v_p + (m_p C_p − dt V_p (4/dx²) τ_p)(x_i − x_p)]
//! grid  v_i    = (mv)_i / (m_i + m_static,i) + dt g,  then the sticky ground and open-box walls
//! G2P   v_p    = Σ_i w_ip v_i,   C_p = (4/dx²) Σ_i w_ip v_i (x_i − x_p)ᵀ
//!       x_p   += dt v_p,         F_p ← (I + dt C_p) F_p,  return mapping, τ_p for the next P2G
//! ```
//!
//! The deformation update and the return mapping run at the end of G2P, with the same `dt` as
//! the advection (the reference does them at the start of the next P2G with the next `dt`; the
//! two agree while `dt` is constant, which it is within a frame). Particles whose stencil would
//! leave the grid after advection are deactivated and reported, never indexed.
//!
//! **Time step.** `step_frame(frame_dt)` uses `k = max(⌈frame_dt / dt_CFL⌉, k_ref)` equal
//! substeps, `dt_CFL = CFL · dx / max(c_max, |v|_max)` over the active particles, `c` the P-wave
//! speed including snow hardening. `CFL = 0.25`: the paper's snow (c = 12.47 m/s) at 64³ then
//! needs ⌈4e-3 / 3.13e-4⌉ = 13 substeps per 4 ms frame, the reference's 13 (any CFL in
//! [0.2456, 0.2661) gives 13), and 0.25 sits inside the 0.2–0.5 range for which explicit MPM
//! with quadratic B-splines is stable in practice. `k_ref = ⌊frame_dt / (0.02 dx)⌋ + 1` is the
//! reference's fixed substep count, so we never take fewer substeps than the paper did.
//!
//! **Performance.** The particles are in insertion order, which is random in space, so each
//! pass is arranged around its memory traffic: G2P reads the grid rows a few particles ahead
//! (prefetch) and writes each particle's whole P2G input into one 64-byte record; P2G,
//! which visits particles block by block and adds them straight into the grid
//! ([`BlockBins::scatter_and_update`]), prefetches those records; the last P2G phase and the
//! grid update are one pass over the grid nodes that the occupied blocks cover (the only nodes
//! G2P reads; the rest of the grid is left zero and its static mass unread). The SVDs of the
//! return mapping are warm-started from each particle's previous `V` and computed four at a
//! time ([`crate::svd::svd3_warm_batch`]). None of this changes the physics: the
//! summation orders are fixed (bit-identical results for any thread count) and the SVD agrees
//! with the robust one to `f32` rounding.

use std::ops::Range;

use glam::{Mat3, Vec3, Vec4};
use rayon::prelude::*;

use super::SimError;
use super::blocks::{BlockBins, KEY_INACTIVE, KEY_LEFT};
use super::grid::{DEFAULT_RESOLUTION, Grid, GridBoundary, StaticMass, update_node};
use super::kernel::{STENCIL, Stencil, stencil_base, stencil_inside};
use super::material::{MaterialKind, MaterialParams};
use super::particles::{MaterialId, Particles};

/// Courant number of the time step (module notes).
pub const CFL: f32 = 0.25;
/// The reference solver's fixed step, `default_dt = 2e-2 · dx` (seconds per unit of `dx`).
pub const REFERENCE_DT_PER_DX: f64 = 2e-2;
/// Substeps per frame above which `step_frame` gives up instead of crawling (a velocity of
/// ~10⁴ m/s at 64³ and 4 ms frames: the run has blown up).
pub const MAX_SUBSTEPS_PER_FRAME: u32 = 10_000;
/// Smallest useful grid (the two 3-cell walls plus a stencil).
const MIN_RESOLUTION: usize = 8;
/// Largest grid accepted (1024³ nodes is already 16 GiB of grid).
const MAX_RESOLUTION: usize = 1024;
/// Particles per rayon task in the per-particle passes (amortises task overhead).
pub(super) const PARTICLES_PER_TASK: usize = 512;
/// How many particles ahead P2G and G2P prefetch what they will read.
pub(super) const PREFETCH_AHEAD: usize = 6;

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverConfig {
    /// Grid nodes per axis, `dx = 1/resolution` (default 64).
    pub resolution: usize,
    /// Gravity, m/s² (default `(0, −9.8, 0)`).
    pub gravity: Vec3,
    /// Height of the sticky ground plane in the unit box (`None`: no plane).
    pub ground_height: Option<f32>,
    /// Whether the open box's separating walls are on (default true).
    pub walls: bool,
    /// Whether airborne particles are a dispersed phase (default false; the weather sets it).
    /// A particle is airborne when the scene's static mass at its nearest grid node is zero
    /// and it is more than [`CONTACT_CELLS`] cells above the ground plane; an airborne
    /// particle carries no stress and keeps no elastic memory (`F = I`, its plastic state
    /// kept). Falling snowflakes, raindrops and sand grains are far apart for their size and
    /// do not push on each other; a continuum would join them, once a few share a cell, into
    /// a solid column standing on the ground (measured: at 1 particle per cell the snow 0.5 m
    /// above the ground fell at 0.4 m/s instead of 3 m/s). In contact with the scene or the
    /// ground the material law applies as usual.
    pub dispersed: bool,
}

/// Cells above the ground plane within which a particle counts as in contact with it
/// ([`SolverConfig::dispersed`]): the quadratic B-spline stencil reaches 1.5 cells, so a
/// particle within 2 cells feels the ground nodes through its stencil.
pub const CONTACT_CELLS: f32 = 2.0;

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            resolution: DEFAULT_RESOLUTION,
            gravity: Vec3::new(0.0, -9.8, 0.0),
            ground_height: None,
            walls: true,
            dispersed: false,
        }
    }
}

/// What one [`MpmSolver::step_frame`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameReport {
    /// Substeps taken.
    pub substeps: u32,
    /// Length of each substep, seconds.
    pub dt: f32,
    /// The CFL bound the substep length had to respect, seconds.
    pub dt_cfl: f32,
    /// Indices of the particles that left the grid during the frame (now inactive), ascending
    /// within each substep.
    pub left: Vec<usize>,
}

/// The MLS-MPM solver (module notes).
#[derive(Debug, Clone)]
pub struct MpmSolver {
    config: SolverConfig,
    pub(super) n: usize,
    dx: f32,
    inv_dx: f32,
    pub(super) materials: Vec<MaterialParams>,
    pub(super) particles: Particles,
    pub(super) next_id: u64,
    pub(super) grid: Grid,
    pub(super) static_mass: StaticMass,
    pub(super) bins: BlockBins,
    left: Vec<usize>,
    pub(super) last_dt: f32,
    pub(super) last_substeps: u32,
    /// Per particle (by index), what its next P2G scatters, built by G2P for substeps of
    /// length `records_dt` (see [`P2gRecord`]).
    pub(super) records: Vec<P2gRecord>,
    /// The substep length the records were built for; `None` when particles changed since.
    pub(super) records_dt: Option<f32>,
}

/// Everything one particle's P2G reads, in one 64-byte cache line.
///
/// P2G visits the particles block by block, i.e. in an order unrelated to their indices, so
/// reading `x`, `v`, `C`, `τ` and the material from five arrays costs five or more cache misses
/// per particle; G2P, which visits the particles in index order, writes this record instead
/// and P2G misses once. `a_dx = (m C − dt V (4/dx²) τ) dx` depends on `dt`, so the records
/// are rebuilt from the particle arrays when a substep has another length or the particles
/// changed (once per frame at most).
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(64))]
pub(super) struct P2gRecord {
    x: Vec3,
    mass: f32,
    momentum: Vec3,
    a_dx: Mat3,
}

impl P2gRecord {
    #[inline]
    pub(super) fn new(x: Vec3, v: Vec3, c: Mat3, tau: Mat3, mass: f32, stress_scale: f32, dx: f32) -> Self {
        Self { x, mass, momentum: v * mass, a_dx: (c * mass - tau * stress_scale) * dx }
    }
}

impl MpmSolver {
    /// A solver with no materials and no particles.
    pub fn new(config: SolverConfig) -> Result<Self, SimError> {
        let n = config.resolution;
        if !(MIN_RESOLUTION..=MAX_RESOLUTION).contains(&n) {
            return Err(SimError::InvalidConfig { field: "resolution", value: n as f32, expected: "8 ..= 1024" });
        }
        if !config.gravity.is_finite() {
            return Err(SimError::InvalidConfig { field: "gravity", value: f32::NAN, expected: "finite" });
        }
        if let Some(g) = config.ground_height
            && !g.is_finite()
        {
            return Err(SimError::InvalidConfig { field: "ground_height", value: g, expected: "finite" });
        }
        Ok(Self {
            config,
            n,
            dx: 1.0 / n as f32,
            inv_dx: n as f32,
            materials: Vec::new(),
            particles: Particles::default(),
            next_id: 0,
            grid: Grid::new(n),
            static_mass: StaticMass::new(n),
            bins: BlockBins::new(n),
            left: Vec::new(),
            last_dt: 0.0,
            last_substeps: 0,
            records: Vec::new(),
            records_dt: None,
        })
    }

    /// Registers a material.
    pub fn add_material(&mut self, params: MaterialParams) -> Result<MaterialId, SimError> {
        let id = u16::try_from(self.materials.len()).map_err(|_| SimError::TooManyMaterials)?;
        self.materials.push(params);
        Ok(MaterialId(id))
    }

    /// The constants of a registered material.
    pub fn material(&self, id: MaterialId) -> Result<&MaterialParams, SimError> {
        self.materials.get(id.index()).ok_or(SimError::UnknownMaterial(id.0))
    }

    /// Mass of one particle of `material`, `ρ dx³` (kg).
    pub fn particle_mass(&self, material: MaterialId) -> Result<f32, SimError> {
        Ok(self.material(material)?.density * self.dx.powi(3))
    }

    /// Adds moving particles (`C = 0`, `F = I`) and returns their index range. Particles
    /// outside the grid are accepted and reported as having left at the next substep.
    pub fn add_particles(
        &mut self,
        positions: &[Vec3],
        velocities: &[Vec3],
        material: MaterialId,
    ) -> Result<Range<usize>, SimError> {
        let params = *self.material(material)?;
        if params.kind == MaterialKind::Stationary {
            return Err(SimError::StationaryParticles);
        }
        if positions.len() != velocities.len() {
            return Err(SimError::LengthMismatch { positions: positions.len(), velocities: velocities.len() });
        }
        self.records_dt = None;
        let start = self.particles.len();
        for (&x, &v) in positions.iter().zip(velocities) {
            self.particles.push(x, v, material, params.initial_jp(), self.next_id);
            self.next_id += 1;
            let key = self.key_of(x);
            if let Some(k) = self.particles.key.last_mut() {
                *k = key;
            }
        }
        Ok(start..self.particles.len())
    }

    /// Adds the scene's stationary particles of `material` (which must be stationary) to the
    /// static mass field, `ρ dx³` each; they are never iterated again. Returns the mass that
    /// landed on the grid.
    pub fn add_stationary_particles(&mut self, positions: &[Vec3], material: MaterialId) -> Result<f32, SimError> {
        let params = *self.material(material)?;
        if params.kind != MaterialKind::Stationary {
            return Err(SimError::NotStationary);
        }
        let mass = params.density * self.dx.powi(3);
        Ok(positions.iter().map(|&x| self.static_mass.add(x, mass)).sum())
    }

    /// Adds `mass` kg of static mass at `position` (e.g. a collided snow particle that should keep
    /// acting as an obstacle). Returns the mass that landed on the grid.
    pub fn add_static_mass_at(&mut self, position: Vec3, mass: f32) -> f32 {
        self.static_mass.add(position, mass)
    }

    /// Deactivates particle `i`: it keeps its state but is no longer simulated.
    pub fn freeze(&mut self, i: usize) -> Result<(), SimError> {
        let len = self.particles.len();
        let active = self.particles.active.get_mut(i).ok_or(SimError::NoSuchParticle { index: i, len })?;
        *active = false;
        self.particles.key[i] = KEY_INACTIVE;
        self.records_dt = None;
        Ok(())
    }

    /// Drops every inactive particle (indices of the rest shift down, ids stay); returns how
    /// many were removed.
    pub fn remove_inactive(&mut self) -> usize {
        let before = self.particles.len();
        self.records_dt = None;
        let keep = self.particles.active.clone();
        self.particles.retain(&keep);
        before - self.particles.len()
    }

    /// Advances one frame of `frame_dt` seconds in equal CFL-bounded substeps (module notes).
    pub fn step_frame(&mut self, frame_dt: f32) -> Result<FrameReport, SimError> {
        if !(frame_dt.is_finite() && frame_dt > 0.0) {
            return Err(SimError::InvalidFrameDt(frame_dt));
        }
        let dt_cfl = self.cfl_dt();
        let substeps = substeps_for(frame_dt, dt_cfl, self.dx)?;
        let dt = frame_dt / substeps as f32;
        for _ in 0..substeps {
            self.substep(dt);
        }
        self.collect_left();
        self.last_dt = dt;
        self.last_substeps = substeps;
        Ok(FrameReport { substeps, dt, dt_cfl, left: std::mem::take(&mut self.left) })
    }

    /// The CFL bound `CFL · dx / max(c_max, |v|_max)` over active particles (∞ when none).
    pub fn cfl_dt(&self) -> f32 {
        let p = &self.particles;
        let materials = &self.materials;
        let speed = (p.v.par_iter(), p.jp.par_iter(), p.material.par_iter(), p.active.par_iter())
            .into_par_iter()
            .with_min_len(PARTICLES_PER_TASK)
            .filter(|(_, _, _, active)| **active)
            .map(|(v, &jp, m, _)| {
                let mat = &materials[m.index()];
                mat.wave_speed(mat.hardening_factor(jp)).max(v.length())
            })
            .reduce(|| 0.0f32, f32::max);
        cfl_dt_for(speed, self.dx)
    }

    /// One substep of `dt` seconds: bin → P2G → grid update → G2P. Particles that leave the
    /// grid are queued for [`take_left`](Self::take_left).
    pub fn substep(&mut self, dt: f32) {
        self.p2g_and_grid_update(dt, false);
        self.g2p(dt);
    }

    /// [`substep`](Self::substep) with the grid update over every grid node (the slow
    /// reference of the live-region pass).
    #[cfg(test)]
    pub(super) fn substep_full_grid(&mut self, dt: f32) {
        self.p2g_and_grid_update(dt, true);
        self.g2p(dt);
    }

    /// Bin, P2G and the grid update in one pass over the nodes that G2P reads, the union of
    /// the occupied blocks' footprints (`full`: over every node; the same values there, and
    /// every other node zero).
    fn p2g_and_grid_update(&mut self, dt: f32, full: bool) {
        self.collect_left();
        self.bins.bin(&self.particles.key);
        let (n, dx) = (self.n, self.dx);
        let (dt_g, bc) = (self.config.gravity * dt, self.boundary());
        self.prepare_records(dt);
        let static_mass = self.static_mass.mass();
        let node_fn = |sum, i: usize, ijk| update_node(sum, static_mass[i], ijk, n, dx, dt_g, bc);
        p2g_scatter(&mut self.bins, &mut self.grid.nodes, &self.records, n, self.inv_dx, full, node_fn);
    }

    fn boundary(&self) -> GridBoundary {
        GridBoundary { ground: self.config.ground_height, walls: self.config.walls }
    }

    /// Takes the indices of particles that left the grid since the last call.
    pub fn take_left(&mut self) -> Vec<usize> {
        self.collect_left();
        std::mem::take(&mut self.left)
    }

    /// Deactivates and queues the particles whose key says they left.
    fn collect_left(&mut self) {
        let p = &mut self.particles;
        for (i, key) in p.key.iter_mut().enumerate() {
            if *key == KEY_LEFT {
                *key = KEY_INACTIVE;
                p.active[i] = false;
                self.left.push(i);
            }
        }
    }

    /// The block key of a particle at `x`, or [`KEY_LEFT`] when its stencil is off the grid.
    pub(super) fn key_of(&self, x: Vec3) -> u32 {
        if stencil_inside(x, self.inv_dx, self.n) { self.bins.key(stencil_base(x, self.inv_dx)) } else { KEY_LEFT }
    }

    /// P2G alone: mass and APIC momentum (with the stress impulse) on the grid
    /// ([`substep`](Self::substep) applies the grid update in the same pass instead).
    #[cfg(test)]
    pub(super) fn p2g(&mut self, dt: f32) {
        self.records_dt = None; // the tests edit the particle arrays directly
        self.collect_left();
        self.bins.bin(&self.particles.key);
        self.prepare_records(dt);
        p2g_scatter(&mut self.bins, &mut self.grid.nodes, &self.records, self.n, self.inv_dx, false, |sum, _, _| sum);
    }

    /// The P2G records for `dt` (rebuilt unless G2P left them for this `dt`).
    fn prepare_records(&mut self, dt: f32) {
        if self.records_dt != Some(dt) {
            self.build_records(dt);
        }
    }

    /// `dt V (4/dx²)`, the factor of `τ` in the P2G affine term.
    pub(super) fn stress_scale(&self, dt: f32) -> f32 {
        let p_vol = self.dx * self.dx * self.dx;
        dt * p_vol * 4.0 * self.inv_dx * self.inv_dx
    }

    /// Rebuilds every active particle's [`P2gRecord`] from the particle arrays.
    fn build_records(&mut self, dt: f32) {
        let (dx, stress_scale) = (self.dx, self.stress_scale(dt));
        let p_vol = dx * dx * dx;
        let (p, materials) = (&self.particles, &self.materials);
        self.records.resize(p.len(), P2gRecord::default());
        (self.records.par_iter_mut(), p.x.par_iter(), p.v.par_iter(), p.c.par_iter(), p.tau.par_iter())
            .into_par_iter()
            .zip(p.material.par_iter())
            .with_min_len(PARTICLES_PER_TASK)
            .for_each(|((r, x, v, c, tau), m)| {
                *r = P2gRecord::new(*x, *v, *c, *tau, materials[m.index()].density * p_vol, stress_scale, dx);
            });
        self.records_dt = Some(dt);
    }

    /// Grid update: velocities from momenta (plus the static mass), gravity, boundaries.
    #[cfg(test)]
    pub(super) fn grid_update(&mut self, dt: f32) {
        let (n, dx) = (self.n, self.dx);
        let dt_g = self.config.gravity * dt;
        let bc = self.boundary();
        let static_mass = self.static_mass.mass();
        self.grid.nodes.par_chunks_mut(n * n).zip(static_mass.par_chunks(n * n)).enumerate().for_each(
            |(i, (slab, static_slab))| {
                for (jk, (node, &sm)) in slab.iter_mut().zip(static_slab).enumerate() {
                    *node = update_node(*node, sm, [i, jk / n, jk % n], n, dx, dt_g, bc);
                }
            },
        );
    }

    // ---- read access -------------------------------------------------------------------

    /// Takes a frame computed elsewhere (the GPU solver, which wrote the particle arrays):
    /// the particles that left are deactivated and the frame's step is recorded.
    #[cfg(feature = "gpu")]
    pub(super) fn finish_external_frame(&mut self, left: &[usize], dt: f32, substeps: u32) {
        self.records_dt = None;
        for &i in left {
            self.particles.active[i] = false;
            self.particles.key[i] = KEY_INACTIVE;
        }
        for i in 0..self.particles.len() {
            if self.particles.active[i] {
                self.particles.key[i] = self.key_of(self.particles.x[i]);
            }
        }
        self.last_dt = dt;
        self.last_substeps = substeps;
    }

    /// The registered materials, by [`MaterialId`] index.
    pub fn materials(&self) -> &[MaterialParams] {
        &self.materials
    }

    /// The settings.
    pub fn config(&self) -> &SolverConfig {
        &self.config
    }
    /// Node spacing, metres.
    pub fn dx(&self) -> f32 {
        self.dx
    }
    /// Number of particles, active or not.
    pub fn len(&self) -> usize {
        self.particles.len()
    }
    /// Whether the solver holds no particles.
    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }
    /// Number of active particles.
    pub fn active_count(&self) -> usize {
        self.particles.active.iter().filter(|a| **a).count()
    }
    /// Positions, metres in the unit box.
    pub fn positions(&self) -> &[Vec3] {
        &self.particles.x
    }
    /// Velocities, m/s.
    pub fn velocities(&self) -> &[Vec3] {
        &self.particles.v
    }
    /// APIC affine velocities `C ≈ ∇v`, 1/s.
    pub fn affine_velocities(&self) -> &[Mat3] {
        &self.particles.c
    }
    /// Elastic deformation gradients.
    pub fn deformation_gradients(&self) -> &[Mat3] {
        &self.particles.f
    }
    /// Plastic state: snow's plastic volume ratio, water's `J`, sand's log-volume correction.
    pub fn plastic_state(&self) -> &[f32] {
        &self.particles.jp
    }
    /// Material of each particle.
    pub fn particle_materials(&self) -> &[MaterialId] {
        &self.particles.material
    }
    /// Whether each particle is simulated.
    pub fn active(&self) -> &[bool] {
        &self.particles.active
    }
    /// The id the next added particle gets.
    pub fn next_id(&self) -> u64 {
        self.next_id
    }
    /// Stable particle ids, in insertion order.
    pub fn ids(&self) -> &[u64] {
        &self.particles.id
    }
    /// The grid after the last substep (node velocities and masses, the static mass included),
    /// on the nodes of the regions the occupied blocks' footprints overlap; every other node is zero.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// The stationary mass field.
    pub fn static_mass(&self) -> &StaticMass {
        &self.static_mass
    }
    /// Substep length of the last frame, seconds (0 before the first).
    pub fn last_dt(&self) -> f32 {
        self.last_dt
    }
    /// Substeps of the last frame (0 before the first).
    pub fn last_substeps(&self) -> u32 {
        self.last_substeps
    }
    /// Number of 4³-cell blocks that held particles in the last substep.
    pub fn occupied_blocks(&self) -> usize {
        self.bins.occupied_blocks()
    }

    /// Total mass of the active particles, kg.
    pub fn active_mass(&self) -> f64 {
        self.sum_active(|mass, _| f64::from(mass))
    }
    /// Momentum of the active particles, kg m/s.
    pub fn momentum(&self) -> glam::DVec3 {
        let p = &self.particles;
        let mut total = glam::DVec3::ZERO;
        for i in (0..p.len()).filter(|&i| p.active[i]) {
            total += (p.v[i] * self.materials[p.material[i].index()].density * self.dx.powi(3)).as_dvec3();
        }
        total
    }
    /// Kinetic energy of the active particles, J.
    pub fn kinetic_energy(&self) -> f64 {
        self.sum_active(|mass, v| 0.5 * f64::from(mass) * f64::from(v.length_squared()))
    }

    fn sum_active(&self, term: impl Fn(f32, Vec3) -> f64) -> f64 {
        let p = &self.particles;
        let vol = self.dx.powi(3);
        (0..p.len())
            .filter(|&i| p.active[i])
            .map(|i| term(self.materials[p.material[i].index()].density * vol, p.v[i]))
            .sum()
    }
}

/// The CFL bound `CFL · dx / speed` of a grid whose fastest signal is `speed` (∞ at rest);
/// shared by this solver and the GPU solver.
pub(crate) fn cfl_dt_for(speed: f32, dx: f32) -> f32 {
    if speed > 0.0 { CFL * dx / speed } else { f32::INFINITY }
}

/// Substeps for a frame: `max(⌈frame_dt / dt_cfl⌉, ⌊frame_dt / (0.02 dx)⌋ + 1)` (the
/// reference's fixed count is a floor); shared by this solver and the GPU solver.
pub(crate) fn substeps_for(frame_dt: f32, dt_cfl: f32, dx: f32) -> Result<u32, SimError> {
    let reference = (f64::from(frame_dt) / (REFERENCE_DT_PER_DX * f64::from(dx))).floor() + 1.0;
    let cfl = (f64::from(frame_dt) / f64::from(dt_cfl)).ceil();
    let needed = cfl.max(reference);
    if needed.is_nan() || needed > f64::from(MAX_SUBSTEPS_PER_FRAME) {
        return Err(SimError::TooManySubsteps { needed, max: MAX_SUBSTEPS_PER_FRAME });
    }
    Ok(needed as u32)
}

/// P2G of `records` into the grid `nodes`, block row by block row
/// ([`BlockBins::scatter_and_update`]), then `node_fn` on the live nodes.
///
/// Node `o` receives `w_o · (m v + A (o − fx) dx)` with `A = m C − dt V (4/dx²) τ` and
/// `w_o = wx wy wz`. Per particle the `z` factors `wz` and `wz · oz · A_z dx` are formed
/// once, so a node costs `wxy · (wz · q_xy + t_z)`: two multiplies and two adds.
fn p2g_scatter(
    bins: &mut BlockBins,
    nodes: &mut [Vec4],
    records: &[P2gRecord],
    n: usize,
    inv_dx: f32,
    full: bool,
    node_fn: impl Fn(Vec4, usize, [usize; 3]) -> Vec4 + Sync,
) {
    let scatter = |particles: &[u32], ahead: &[u32], slab: &mut [Vec4], x0: usize| {
        // The records lie scattered in memory (binned order is not index order): prefetch
        // the record a few particles ahead so its cache miss overlaps the work in between.
        for (j, &i) in particles.iter().enumerate() {
            let next = particles.get(j + PREFETCH_AHEAD).or_else(|| ahead.get(j + PREFETCH_AHEAD - particles.len()));
            if let Some(&k) = next {
                prefetch(&records[k as usize]);
            }
            scatter_particle(&records[i as usize], slab, x0, n, inv_dx);
        }
    };
    bins.scatter_and_update(nodes, n, PREFETCH_AHEAD, full, scatter, node_fn);
}

/// Adds one particle's P2G contribution to the grid slab of whole planes from `x0` that
/// holds its stencil (see `p2g_scatter`).
#[inline(always)]
fn scatter_particle(r: &P2gRecord, slab: &mut [Vec4], x0: usize, n: usize, inv_dx: f32) {
    let s = Stencil::new(r.x, inv_dx);
    let a_dx = r.a_dx;
    let q0 = (r.momentum - a_dx * s.fx).extend(r.mass);
    let cols = [a_dx.x_axis.extend(0.0), a_dx.y_axis.extend(0.0), a_dx.z_axis.extend(0.0)];
    let wz = [0, 1, 2].map(|o| Vec4::splat(s.w[o][2]));
    let tz = [Vec4::ZERO, cols[2] * s.w[1][2], cols[2] * (2.0 * s.w[2][2])];
    let l = [s.base[0] as usize - x0, s.base[1] as usize, s.base[2] as usize];
    for ox in 0..STENCIL {
        let qx = q0 + cols[0] * ox as f32;
        for oy in 0..STENCIL {
            let qxy = qx + cols[1] * oy as f32;
            let wxy = Vec4::splat(s.w[ox][0] * s.w[oy][1]);
            let row = ((l[0] + ox) * n + l[1] + oy) * n + l[2];
            for ((node, wz), tz) in slab[row..row + STENCIL].iter_mut().zip(&wz).zip(&tz) {
                *node += wxy * (*wz * qxy + *tz);
            }
        }
    }
}

/// Hints the CPU to fetch the cache line holding `r` (no effect on the program's results).
#[inline(always)]
pub(super) fn prefetch<T>(r: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `_mm_prefetch` is a pure hint: it never faults, reads nothing architecturally and
    // writes nothing; the pointer comes from a live reference anyway.
    unsafe {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>(std::ptr::from_ref(r).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = r;
}
