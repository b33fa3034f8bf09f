//! The fixed-point units of the GPU's P2G.
//!
//! Every P2G term is rounded to the nearest multiple of its unit and summed as an `i32`
//! (`shaders/mpm_p2g.wgsl`). With `m_p` the heaviest particle's mass (ρ dx³):
//!
//! ```text
//! mass unit      u_m = m_p / 2²²            range ±2⁹  = 512 particle masses per node
//! momentum unit  u_q = m_p · 1 m/s / 2²¹    range ±2¹⁰ = 1024 m_p·m/s per node
//! ```
//!
//! A node's weights from one particle sum to at most 1 and a collided pile holds a few
//! particles per cell, so 512 masses is two orders of magnitude of headroom; 1024 m_p·m/s
//! holds, e.g., 50 particles' worth of mass at 20 m/s, ten times the presets' fastest rain.
//! The P2G sums are exact integers, so the only error is the rounding of each term, at most
//! ½ unit: a node receiving N terms is off by at most N/2 units, and its velocity
//! v = (mv)/m by (N/2) u_q / m. A particle gathers the node with the weight w it scattered
//! with, and w m_p ≤ m, so its gathered velocity is off by at most (N/2) u_q / m_p =
//! N · 2.4e-7 m/s per node: below 0.07 mm/s per node for N ≤ 270 (ten particles around every
//! node). A sum that leaves the range is detected (the add wraps or a term does not fit) and
//! reported as [`GpuError::Overflow`](super::GpuError::Overflow), never used.

/// Fraction bits of the mass unit.
pub const MASS_BITS: i32 = 22;
/// Fraction bits of the momentum unit (per m/s).
pub const MOMENTUM_BITS: i32 = 21;

/// `(mass unit, momentum unit)` for particles of at most `particle_mass` kg.
pub fn units(particle_mass: f32) -> (f32, f32) {
    let m = f64::from(particle_mass.max(f32::MIN_POSITIVE));
    ((m / 2f64.powi(MASS_BITS)) as f32, (m / 2f64.powi(MOMENTUM_BITS)) as f32)
}

/// The mass range of a node, in particle masses.
pub fn mass_capacity() -> f64 {
    2f64.powi(31 - MASS_BITS)
}

/// A value as the kernel rounds it: the nearest multiple of `unit` (ties to even, WGSL's
/// `round`).
pub fn quantise(value: f32, unit: f32) -> f32 {
    (value / unit).round_ties_even() * unit
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_resolve_a_millionth_of_a_particle_and_leave_headroom() {
        let m = 1000.0 * (1.0f32 / 64.0).powi(3);
        let (mu, qu) = units(m);
        assert!((mu / m - 2.3841858e-7).abs() < 1e-12);
        assert!((qu / m - 4.7683716e-7).abs() < 1e-12);
        assert_eq!(mass_capacity(), 512.0);
        assert!((quantise(0.3 * m, mu) - 0.3 * m).abs() <= 0.5 * mu);
    }
}
