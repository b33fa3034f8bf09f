//! Real spherical harmonics of degree 0–3, as the INRIA 3DGS reference evaluates them.
//!
//! colour(d) = 0.5 + Σ_l Σ_m c_lm · Y_lm(d), clamped at 0 (Kerbl et al. 2023,
//! `utils/sh_utils.py`; the `+0.5` and clamp are the rasteriser's). `d` is the unit
//! direction from the camera centre to the Gaussian. The constants are the normalisation
//! factors of the real SH basis with the sign convention of the reference code.

use glam::Vec3;

/// Y_00 = 1 / (2√π).
pub const SH_C0: f32 = 0.282_094_8;
/// √3 / (2√π).
pub const SH_C1: f32 = 0.488_602_52;
/// Degree-2 factors.
pub const SH_C2: [f32; 5] = [1.092_548_5, -1.092_548_5, 0.315_391_57, -1.092_548_5, 0.546_274_24];
/// Degree-3 factors.
pub const SH_C3: [f32; 7] =
    [-0.590_043_6, 2.890_611_4, -0.457_045_8, 0.373_176_33, -0.457_045_8, 1.445_305_7, -0.590_043_6];

/// Number of SH coefficients per channel for a degree: (deg + 1)².
pub const fn sh_coeffs(degree: u8) -> usize {
    let d = degree as usize + 1;
    d * d
}

/// Number of non-DC ("rest") coefficients per channel: (deg + 1)² − 1.
pub const fn sh_rest_coeffs(degree: u8) -> usize {
    sh_coeffs(degree) - 1
}

/// The SH degree whose rest-coefficient count *per channel* is `rest`, if any (0, 3, 8, 15).
pub fn degree_from_rest_coeffs(rest: usize) -> Option<u8> {
    (0..=3u8).find(|&d| sh_rest_coeffs(d) == rest)
}

/// Evaluates the SH basis at unit direction `dir` into `out` (length (deg+1)², DC first).
pub fn sh_basis(degree: u8, dir: Vec3, out: &mut [f32]) {
    let (x, y, z) = (dir.x, dir.y, dir.z);
    out[0] = SH_C0;
    if degree == 0 {
        return;
    }
    out[1] = -SH_C1 * y;
    out[2] = SH_C1 * z;
    out[3] = -SH_C1 * x;
    if degree == 1 {
        return;
    }
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, yz, xz) = (x * y, y * z, x * z);
    out[4] = SH_C2[0] * xy;
    out[5] = SH_C2[1] * yz;
    out[6] = SH_C2[2] * (2.0 * zz - xx - yy);
    out[7] = SH_C2[3] * xz;
    out[8] = SH_C2[4] * (xx - yy);
    if degree == 2 {
        return;
    }
    out[9] = SH_C3[0] * y * (3.0 * xx - yy);
    out[10] = SH_C3[1] * xy * z;
    out[11] = SH_C3[2] * y * (4.0 * zz - xx - yy);
    out[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
    out[13] = SH_C3[4] * x * (4.0 * zz - xx - yy);
    out[14] = SH_C3[5] * z * (xx - yy);
    out[15] = SH_C3[6] * x * (xx - 3.0 * yy);
}

/// View-dependent RGB of one Gaussian: `0.5 + dc·Y00 + Σ rest_k·Y_k`, clamped at 0.
///
/// `rest` holds the (deg+1)²−1 non-DC coefficients, each an (r, g, b) triple, in basis
/// order; `dir` need not be normalised (a zero direction evaluates the DC term only).
pub fn evaluate_sh(degree: u8, dc: Vec3, rest: &[Vec3], dir: Vec3) -> Vec3 {
    let mut basis = [0.0f32; 16];
    let dir = dir.normalize_or_zero();
    sh_basis(degree, dir, &mut basis);
    let mut c = dc * basis[0];
    for (k, coeff) in rest.iter().take(sh_rest_coeffs(degree)).enumerate() {
        c += *coeff * basis[k + 1];
    }
    (c + Vec3::splat(0.5)).max(Vec3::ZERO)
}

/// The DC coefficient that makes a Gaussian show `rgb` from every direction.
pub fn rgb_to_sh_dc(rgb: Vec3) -> Vec3 {
    (rgb - Vec3::splat(0.5)) / SH_C0
}

/// The colour of the DC term alone (0.5 + Y00·dc, not clamped).
pub fn sh_dc_to_rgb(dc: Vec3) -> Vec3 {
    dc * SH_C0 + Vec3::splat(0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Orthonormality of the real SH basis on the sphere, by Monte-Carlo-free quadrature:
    /// a Fibonacci lattice of 20k points integrates degree ≤ 6 products to ~1e-3.
    #[test]
    fn basis_is_orthonormal_on_the_sphere() {
        let n = 20_000;
        let mut gram = [[0.0f64; 16]; 16];
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            let d = Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
            let mut b = [0.0f32; 16];
            sh_basis(3, d, &mut b);
            for a in 0..16 {
                for c in 0..16 {
                    gram[a][c] += f64::from(b[a]) * f64::from(b[c]);
                }
            }
        }
        let w = 4.0 * std::f64::consts::PI / n as f64;
        for (a, row) in gram.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let want = if a == c { 1.0 } else { 0.0 };
                assert!((v * w - want).abs() < 2e-3, "<Y{a},Y{c}> = {}", v * w);
            }
        }
    }

    #[test]
    fn dc_round_trips_through_rgb() {
        let rgb = Vec3::new(0.2, 0.5, 0.9);
        let back = sh_dc_to_rgb(rgb_to_sh_dc(rgb));
        assert!((back - rgb).abs().max_element() < 1e-6);
    }
}
