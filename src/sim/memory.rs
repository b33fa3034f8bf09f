//! What the solver's memory is made of, for the up-front checks of [`crate::limits`]: the
//! grid's bytes per node and the particles' bytes each, upper bounds measured by
//! `tests/resource_bounds.rs` (a million particles on a 64³ grid, one frame).

/// Heap bytes per grid node: the node (momentum and mass, 16), its static mass (4) and the
/// block bins' share (under 1).
pub const BYTES_PER_NODE: u64 = 24;

/// Heap bytes per particle while the solver steps: the state arrays (position, velocity,
/// `C`, `F`, `Jp`, stress, SVD warm start, material, flags, id, block key: 187), the P2G
/// record (64) and the bins' share, with the arrays' spare capacity after growing by
/// doubling. Measured: 270 bytes at 1,000,000 particles, 447 at 2²⁰ + 1 (every array just
/// doubled, the worst case).
pub const BYTES_PER_PARTICLE: u64 = 480;

/// Estimated heap of a solver on an `n`³ grid holding `particles` particles.
pub fn solver_bytes(n: usize, particles: usize) -> u64 {
    (n as u64)
        .pow(3)
        .saturating_mul(BYTES_PER_NODE)
        .saturating_add((particles as u64).saturating_mul(BYTES_PER_PARTICLE))
}
