//! How many particles a run may hold: the up-front memory plan of [`crate::limits`] for the
//! solver's grid and particles and the driver's per-particle copies.

use super::WeatherSimulation;

/// Heap bytes per particle the driver adds to the solver's ([`crate::sim::BYTES_PER_PARTICLE`]):
/// the previous position (12), the frame record (id, position, velocity, rotation: 44) and the
/// trajectory encoder's copy of it (44).
pub const DRIVER_BYTES_PER_PARTICLE: u64 = 100;

impl WeatherSimulation {
    /// Refuses, up front, a run on an `n`³ grid that would hold `particles` particles beyond
    /// `limit` (the solver's grid and particles and the driver's per-particle copies).
    pub fn plan_particles(
        n: u32,
        particles: usize,
        limit: crate::limits::MemoryLimit,
    ) -> Result<(), crate::limits::OverBudget> {
        let estimate = crate::sim::solver_bytes(n as usize, particles)
            .saturating_add((particles as u64).saturating_mul(DRIVER_BYTES_PER_PARTICLE));
        let what = || format!("holding {} particles on a {n}³ grid", crate::limits::grouped(particles as u64));
        crate::limits::check(what, estimate, limit)
    }

    /// The most particles the memory limit lets this run hold at once.
    pub fn max_particles(&self) -> usize {
        self.max_particles
    }

    /// The memory limit the run plans with (read at setup).
    pub fn memory_limit(&self) -> crate::limits::MemoryLimit {
        self.limit
    }
}
