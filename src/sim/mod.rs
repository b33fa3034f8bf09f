//! The weather physics: an MLS-MPM solver (Hu et al. 2018, *A moving least squares material
//! point method with displacement discontinuity and two-way rigid body coupling*) with APIC
//! transfers (Jiang et al. 2015/2016) and quadratic B-splines on a dense `n`³ grid over the unit
//! simulation box `[0, 1]³` (metres, y up).
//!
//! Materials follow the paper's solver (a taichi_elements fork): snow (Stomakhin et al. 2013),
//! water (J-only fluid), sand (Drucker–Prager, Klár et al. 2016) and the stationary scene,
//! whose grid mass is precomputed once ([`StaticMass`]) instead of iterating it each substep.
//! The solver is parallel (rayon) and deterministic: the same inputs give bit-identical states
//! for any thread count (see [`blocks`] for the race-free P2G).
//!
//! | submodule | what |
//! |---|---|
//! | [`kernel`] | quadratic B-spline weights and the stencil bounds check |
//! | [`material`] | material constants (`E = 1e6 · E_scale` Pa, ν, ρ, snow and sand parameters) |
//! | [`constitutive`] | return mappings and Kirchhoff stresses (on [`crate::svd`]) |
//! | [`grid`] | the grid, its boundary conditions and the stationary mass field |
//! | [`blocks`] | particle binning and the parallel P2G scatter/gather |
//! | [`solver`] | [`MpmSolver`]: substeps, CFL time step, P2G, particle management |
//! | `g2p` | G2P: the gather, advection and the return mapping, in one pass per chunk |
//! | [`reorder`] | particles sorted into grid-block order for memory locality |
//! | [`memory`] | bytes per node and per particle, for the up-front memory checks |
//! | [`snapshot`] | [`SolverState`]: the state between frames, for checkpoints |
//!
//! ```
//! use bevy_splat_weather::glam::Vec3;
//! use bevy_splat_weather::sim::{MaterialParams, MpmSolver, SolverConfig};
//!
//! let mut solver = MpmSolver::new(SolverConfig { resolution: 16, ..SolverConfig::default() })?;
//! let snow = solver.add_material(MaterialParams::paper_snow())?;
//! solver.add_particles(&[Vec3::splat(0.5)], &[Vec3::ZERO], snow)?;
//! let report = solver.step_frame(4e-3)?;
//! assert!(solver.positions()[0].y < 0.5 && report.left.is_empty());
//! # Ok::<(), bevy_splat_weather::sim::SimError>(())
//! ```

pub mod blocks;
pub mod constitutive;
mod g2p;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod grid;
pub mod kernel;
pub mod material;
pub mod memory;
mod particles;
pub mod reorder;
pub mod snapshot;
pub mod solver;

#[cfg(test)]
mod tests;

pub use grid::{BOUNDARY_CELLS, DEFAULT_RESOLUTION, Grid, StaticMass};
pub use material::{MaterialKind, MaterialParams, MaterialSpec};
pub use memory::{BYTES_PER_NODE, BYTES_PER_PARTICLE, solver_bytes};
pub use particles::MaterialId;
pub use snapshot::SolverState;
pub use solver::{CFL, FrameReport, MpmSolver, SolverConfig};

/// Errors of the simulation API.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A material constant is out of range.
    #[error("material `{field}` = {value} is invalid: expected {expected}")]
    InvalidMaterial {
        /// Field name.
        field: &'static str,
        /// Offending value.
        value: f32,
        /// What is accepted.
        expected: &'static str,
    },
    /// A solver setting is out of range.
    #[error("solver setting `{field}` = {value} is invalid: expected {expected}")]
    InvalidConfig {
        /// Field name.
        field: &'static str,
        /// Offending value.
        value: f32,
        /// What is accepted.
        expected: &'static str,
    },
    /// More than 65,536 materials.
    #[error("too many materials (at most 65536)")]
    TooManyMaterials,
    /// A material id that this solver did not hand out.
    #[error("unknown material id {0}")]
    UnknownMaterial(u16),
    /// Stationary material passed to `add_particles`.
    #[error("stationary particles are not simulated: use `add_stationary_particles`")]
    StationaryParticles,
    /// A moving material passed to `add_stationary_particles`.
    #[error("`add_stationary_particles` needs a stationary material")]
    NotStationary,
    /// `positions` and `velocities` differ in length.
    #[error("{positions} positions but {velocities} velocities")]
    LengthMismatch {
        /// Number of positions.
        positions: usize,
        /// Number of velocities.
        velocities: usize,
    },
    /// A particle index past the end.
    #[error("no particle {index} (the solver holds {len})")]
    NoSuchParticle {
        /// Requested index.
        index: usize,
        /// Number of particles.
        len: usize,
    },
    /// A [`SolverState`] that does not fit this solver (a damaged or foreign checkpoint).
    #[error("solver state `{field}`: {problem}")]
    InvalidState {
        /// The state's field.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// `frame_dt` is not a positive finite number.
    #[error("frame_dt = {0} s is invalid: expected a positive duration")]
    InvalidFrameDt(f32),
    /// The CFL bound asks for an absurd number of substeps (the run has blown up).
    #[error("the CFL bound needs {needed} substeps for one frame (limit {max}): the simulation is unstable")]
    TooManySubsteps {
        /// Substeps the bound asks for (NaN when velocities are not finite).
        needed: f64,
        /// [`solver::MAX_SUBSTEPS_PER_FRAME`].
        max: u32,
    },
}
