//! The networks' input embeddings (the authors' `models/embeddings.py`).
//!
//! **Fourier features** γ(x) of a 3-vector: per axis c, `n` frequencies
//! f_ck = N(0, 1) · b_k with the band b_k = 0.5 + 0.5·k/(n − 1) (n = 2: b = [0.5, 1.0], the
//! authors' `N(0,1)·[0.5, 1.0]`), drawn once from a seeded generator and stored with the
//! weights. With u = s·x (s the input scale, see [`super::DynamicsConfig`]):
//! `γ = [sin(f_ck u_c) for c, k] ++ [cos(f_ck u_c) for c, k]`, width 6n (the authors' 12 for
//! n = 2; the supplement's 24 for n = 4). Gradient:
//! `∂u_c = Σ_k f_ck (cos(f_ck u_c)·∂sin_ck − sin(f_ck u_c)·∂cos_ck)`, `∂x = s·∂u`.
//!
//! **Time features** γ_t(t) of the integer frame index: m = width/2 frequencies
//! φ_i = exp(−ln(10⁴)·i/m), `γ_t = [cos(t φ_i)] ++ [sin(t φ_i)]` (the authors': 6 frequencies,
//! 12 values).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::rng::SplitMix64;

/// Base of the sinusoidal time embedding (transformer convention).
pub const TIME_EMBEDDING_BASE: f32 = 1.0e4;

/// Random Fourier features of a 3-vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FourierEmbedding {
    /// Frequencies, `3 × per_axis`, row-major by axis.
    pub frequencies: Vec<f32>,
    /// Factor applied to the input before the frequencies.
    pub input_scale: f32,
}

impl FourierEmbedding {
    /// An embedding of `width` values (a positive multiple of 6) with seeded frequencies.
    pub fn new(width: usize, input_scale: f32, rng: &mut SplitMix64) -> Self {
        let per_axis = (width / 6).max(1);
        let band = |k: usize| if per_axis == 1 { 1.0 } else { 0.5 + 0.5 * k as f32 / (per_axis - 1) as f32 };
        let frequencies = (0..3 * per_axis).map(|j| rng.normal_f32() * band(j % per_axis)).collect();
        Self { frequencies, input_scale }
    }

    /// Frequencies per axis.
    pub fn per_axis(&self) -> usize {
        self.frequencies.len() / 3
    }

    /// Output width.
    pub fn width(&self) -> usize {
        2 * self.frequencies.len()
    }

    /// Writes γ(x) into `out` (`width()` values).
    pub fn encode(&self, x: Vec3, out: &mut [f32]) {
        let n = self.frequencies.len();
        let per = self.per_axis();
        for (j, f) in self.frequencies.iter().enumerate() {
            let (s, c) = (f * self.input_scale * x[j / per]).sin_cos();
            out[j] = s;
            out[n + j] = c;
        }
    }

    /// ∂L/∂x from ∂L/∂γ (`width()` values) at `x`.
    pub fn backward(&self, x: Vec3, d_out: &[f32]) -> Vec3 {
        let n = self.frequencies.len();
        let per = self.per_axis();
        let mut dx = Vec3::ZERO;
        for (j, f) in self.frequencies.iter().enumerate() {
            let a = j / per;
            let (s, c) = (f * self.input_scale * x[a]).sin_cos();
            dx[a] += f * self.input_scale * (c * d_out[j] - s * d_out[n + j]);
        }
        dx
    }
}

/// Writes γ_t(t) of width `width` (even) into `out`.
pub fn time_embedding(t: u32, width: usize, out: &mut [f32]) {
    let m = width / 2;
    for i in 0..m {
        let phi = (-(TIME_EMBEDDING_BASE.ln()) * i as f32 / m as f32).exp();
        let (s, c) = (t as f32 * phi).sin_cos();
        out[i] = c;
        out[m + i] = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourier_gradient_matches_finite_differences() {
        let mut rng = SplitMix64::new(4);
        let e = FourierEmbedding::new(24, 3.0, &mut rng);
        assert_eq!(e.width(), 24);
        let x = Vec3::new(0.3, -0.7, 1.1);
        let d: Vec<f32> = (0..24).map(|_| rng.range_f32(-1.0, 1.0)).collect();
        let loss = |x: Vec3| {
            let mut out = vec![0.0; 24];
            e.encode(x, &mut out);
            out.iter().zip(&d).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum::<f64>()
        };
        let g = e.backward(x, &d);
        for a in 0..3 {
            let h = 1e-3;
            let (mut p, mut m) = (x, x);
            p[a] += h;
            m[a] -= h;
            let fd = (loss(p) - loss(m)) / (2.0 * f64::from(h));
            assert!((fd - f64::from(g[a])).abs() < 1e-3 * (1.0 + fd.abs()), "axis {a}: {fd} vs {}", g[a]);
        }
    }

    #[test]
    fn band_scales_follow_the_authors_for_two_frequencies() {
        // Same generator, same draws: the second frequency of each axis is a unit normal,
        // the first half of one.
        let e = FourierEmbedding::new(12, 1.0, &mut SplitMix64::new(9));
        let mut rng = SplitMix64::new(9);
        let raw: Vec<f32> = (0..6).map(|_| rng.normal_f32()).collect();
        for axis in 0..3 {
            assert_eq!(e.frequencies[2 * axis], raw[2 * axis] * 0.5);
            assert_eq!(e.frequencies[2 * axis + 1], raw[2 * axis + 1]);
        }
    }

    #[test]
    fn time_embedding_is_cos_then_sin_of_geometric_frequencies() {
        let mut out = [0.0f32; 12];
        time_embedding(7, 12, &mut out);
        for i in 0..6 {
            let phi = 10_000f64.powf(-(i as f64) / 6.0);
            assert!((f64::from(out[i]) - (7.0 * phi).cos()).abs() < 1e-5);
            assert!((f64::from(out[6 + i]) - (7.0 * phi).sin()).abs() < 1e-5);
        }
    }
}
