//! Constitutive updates: plastic return mapping and Kirchhoff stress per material.
//!
//! Each update takes the trial deformation gradient `F_tr = (I + dt C) F` of one particle
//! (Hu et al. 2018, MLS-MPM eq. 17) and its plastic state `Jp`, projects `F_tr` onto the
//! elastic region, and returns the projected elastic `F_E`, the new `Jp` and the Kirchhoff
//! stress `τ = P Fᵀ` that the next P2G scatters. With the SVD `F = U Σ Vᵀ`:
//!
//! * **Snow** (Stomakhin et al. 2013, §5): fixed-corotated elasticity with Lamé parameters
//!   scaled by the hardening `h = exp(ξ(1 − Jp))`, `τ = 2μ (F − R) Fᵀ + λ J (J − 1) I`
//!   `= U diag(2μ (σ − 1) σ) Uᵀ + λ J (J − 1) I` with `R = U Vᵀ`. Plasticity clamps each
//!   singular value to `[1 − θc, 1 + θs]` and moves the removed volume into
//!   `Jp ← Jp · Π σ/σ_clamped`, so `Jp · det F_E = det F_total` (the total deformation).
//!   `h` is evaluated with `Jp` before this step's update, as in the reference solver.
//! * **Water** (weakly compressible, reference "J-only" fluid): `F` is kept as `diag(J, 1, 1)`,
//!   `J ← det F_tr`, `μ = 0`, `τ = λ J (J − 1) I`; `Jp` mirrors `J` as in the reference.
//! * **Sand** (Klár et al. 2016, §7.3, with the volume correction of Tampubolon et al. 2017):
//!   Hencky strain `ε = ln Σ`; Drucker–Prager return mapping onto the cone
//!   `‖ε̂‖ + (3λ + 2μ)/(2μ) · tr ε · α ≤ 0`; stress-free in tension; `Jp` holds the log-volume
//!   correction. `τ = U diag(2μ ε + λ tr ε) Uᵀ` (the derivative of the Hencky energy
//!   `μ‖ε‖² + λ/2 (tr ε)²`).

use glam::{Mat3, Vec3};

use super::material::{MaterialKind, MaterialParams};
use crate::svd::{Svd3, svd3, svd3_warm};

/// Lower clamp of the snow plastic volume ratio `Jp`. Hardening multiplies the wave speed by
/// `√h = exp(ξ(1 − Jp)/2)`, so without a floor a compacted particle could demand an arbitrarily
/// small time step — and one compacted particle sets the step of the whole grid. With 0.9,
/// hardening saturates at `h = e^{ξ·0.1} = e ≈ 2.7` (`c ≤ 1.65 c₀`: at most 22 substeps per
/// 4 ms frame at 64³ instead of 13). Snow compacted further still flows plastically; it only
/// stops stiffening. (taichi's C++ solver uses 0.6, `h ≤ e⁴ ≈ 55`, `c ≤ 7.4 c₀`: up to 96
/// substeps per frame, which made the paper's 500-frame snowfall on fox.ply 3.7× slower for
/// flakes that freeze a frame after landing anyway.)
pub const JP_MIN: f32 = 0.9;
/// Upper clamp of the snow `Jp` (taichi's C++ solver): bounds the softening of stretched snow
/// at `h ≥ e⁻¹⁹⁰` and keeps `Jp` finite under repeated tension.
pub const JP_MAX: f32 = 20.0;

/// Smallest |σ| whose logarithm the sand projection takes (the reference's 1e-4).
pub(crate) const SAND_MIN_SIGMA: f32 = 1e-4;
/// Guard added to ‖ε̂‖ before dividing by it (the reference's 1e-20).
pub(crate) const SAND_NORM_EPS: f32 = 1e-20;

/// The result of one constitutive update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElasticState {
    /// Elastic deformation gradient after the return mapping.
    pub f: Mat3,
    /// Plastic state after the return mapping (volume ratio; log-volume correction for sand).
    pub jp: f32,
    /// Kirchhoff stress τ, Pa.
    pub tau: Mat3,
}

/// Projects `f_trial` for `material` and returns the elastic state and stress.
pub fn update(material: &MaterialParams, f_trial: Mat3, jp: f32) -> ElasticState {
    match material.kind {
        MaterialKind::Snow => snow(material, f_trial, jp),
        MaterialKind::Water => water(material, f_trial),
        MaterialKind::Sand => sand(material, f_trial, jp),
        MaterialKind::Stationary => ElasticState { f: Mat3::IDENTITY, jp, tau: Mat3::ZERO },
    }
}

/// [`update`] with the SVD warm-started from `v_guess`, the right singular vectors of the
/// particle's previous update (see [`svd3_warm`]); returns the state and the new right singular
/// vectors to pass next time (`v_guess` itself for materials that take no SVD). Agrees with
/// [`update`] to `f32` rounding. (The solver does the same with the SVDs of four particles
/// at a time: [`svd3_warm_batch`](crate::svd::svd3_warm_batch) and [`update_with_svd`].)
#[inline]
pub fn update_warm(material: &MaterialParams, f_trial: Mat3, jp: f32, v_guess: Mat3) -> (ElasticState, Mat3) {
    match material.kind {
        MaterialKind::Snow => {
            let s = svd3_warm(f_trial, v_guess);
            (snow_from_svd(material, &s, jp), s.v)
        }
        MaterialKind::Sand => {
            let s = svd3_warm(f_trial, v_guess);
            (sand_from_svd(material, &s, jp), s.v)
        }
        MaterialKind::Water => (water(material, f_trial), v_guess),
        MaterialKind::Stationary => (ElasticState { f: Mat3::IDENTITY, jp, tau: Mat3::ZERO }, v_guess),
    }
}

/// Whether `kind`'s update takes the SVD of `F_tr` (snow and sand do).
#[inline]
pub fn needs_svd(kind: MaterialKind) -> bool {
    matches!(kind, MaterialKind::Snow | MaterialKind::Sand)
}

/// [`update`] given the SVD `s` of `f_trial` (read only when [`needs_svd`]).
#[inline]
pub fn update_with_svd(material: &MaterialParams, f_trial: Mat3, jp: f32, s: &Svd3) -> ElasticState {
    match material.kind {
        MaterialKind::Snow => snow_from_svd(material, s, jp),
        MaterialKind::Sand => sand_from_svd(material, s, jp),
        MaterialKind::Water => water(material, f_trial),
        MaterialKind::Stationary => ElasticState { f: Mat3::IDENTITY, jp, tau: Mat3::ZERO },
    }
}

/// `U diag(d) Uᵀ`.
#[inline]
fn rotate_diagonal(u: Mat3, d: Vec3) -> Mat3 {
    Mat3::from_cols(u.x_axis * d.x, u.y_axis * d.y, u.z_axis * d.z) * u.transpose()
}

/// Snow: Stomakhin et al. 2013 plasticity and fixed-corotated stress (module notes).
pub fn snow(m: &MaterialParams, f_trial: Mat3, jp: f32) -> ElasticState {
    snow_from_svd(m, &svd3(f_trial), jp)
}

/// [`snow`] given the SVD `s` of the trial deformation gradient.
#[inline]
fn snow_from_svd(m: &MaterialParams, s: &Svd3, jp: f32) -> ElasticState {
    let h = m.hardening_factor(jp);
    let (mu, lambda) = (m.mu0 * h, m.lambda0 * h);
    let lo = 1.0 - m.critical_compression;
    let hi = 1.0 + m.critical_stretch;
    let clamped = s.sigma.clamp(Vec3::splat(lo), Vec3::splat(hi));
    let ratio = s.sigma / clamped;
    let jp = (jp * ratio.x * ratio.y * ratio.z).clamp(JP_MIN, JP_MAX);
    let j = clamped.x * clamped.y * clamped.z;
    let f = Mat3::from_cols(s.u.x_axis * clamped.x, s.u.y_axis * clamped.y, s.u.z_axis * clamped.z) * s.v.transpose();
    let deviatoric = 2.0 * mu * (clamped - Vec3::ONE) * clamped;
    let tau = rotate_diagonal(s.u, deviatoric) + Mat3::from_diagonal(Vec3::splat(lambda * j * (j - 1.0)));
    ElasticState { f, jp, tau }
}

/// Water: keep only `J = det F_tr`; `F = diag(J, 1, 1)`, `τ = λ J (J − 1) I`.
pub fn water(m: &MaterialParams, f_trial: Mat3) -> ElasticState {
    let j = f_trial.determinant();
    let f = Mat3::from_diagonal(Vec3::new(j, 1.0, 1.0));
    ElasticState { f, jp: j, tau: Mat3::from_diagonal(Vec3::splat(m.lambda0 * j * (j - 1.0))) }
}

/// Sand: Drucker–Prager projection in Hencky strain and the Hencky Kirchhoff stress.
pub fn sand(m: &MaterialParams, f_trial: Mat3, jp: f32) -> ElasticState {
    sand_from_svd(m, &svd3(f_trial), jp)
}

/// [`sand`] given the SVD `s` of the trial deformation gradient.
#[inline]
fn sand_from_svd(m: &MaterialParams, s: &Svd3, jp: f32) -> ElasticState {
    let (sigma, jp) = sand_projection(m, s.sigma, jp);
    let f = Mat3::from_cols(s.u.x_axis * sigma.x, s.u.y_axis * sigma.y, s.u.z_axis * sigma.z) * s.v.transpose();
    let eps = Vec3::new(sigma.x.ln(), sigma.y.ln(), sigma.z.ln());
    let tr = eps.x + eps.y + eps.z;
    let tau = rotate_diagonal(s.u, 2.0 * m.mu0 * eps + Vec3::splat(m.lambda0 * tr));
    ElasticState { f, jp, tau }
}

/// Klár et al. 2016 Drucker–Prager return mapping of the singular values, with the
/// log-volume correction `jp` (Tampubolon et al. 2017), exactly as the reference solver:
///
/// ```text
/// ε = ln max(|σ|, 1e-4),  tr = Σε + jp,  ε̂ = ε − tr/3
/// tr ≥ 0 (tension):  σ' = 1 (stress free),  jp' = tr
/// tr < 0:            jp' = 0,  Δγ = ‖ε̂‖ + (3λ + 2μ)/(2μ) · tr · α,
///                    σ' = exp(ε − max(0, Δγ) ε̂ / ‖ε̂‖)
/// ```
///
/// After a projection (`Δγ > 0`, starting from `jp = 0`) the yield function
/// `‖ε̂'‖ + (3λ + 2μ)/(2μ) · tr ε' · α` is zero: the strain lies on the cone.
pub fn sand_projection(m: &MaterialParams, sigma: Vec3, jp: f32) -> (Vec3, f32) {
    let eps = sigma.abs().max(Vec3::splat(SAND_MIN_SIGMA));
    let eps = Vec3::new(eps.x.ln(), eps.y.ln(), eps.z.ln());
    let tr = eps.x + eps.y + eps.z + jp;
    let eps_hat = eps - Vec3::splat(tr / 3.0);
    let norm = eps_hat.length() + SAND_NORM_EPS;
    if tr >= 0.0 {
        return (Vec3::ONE, tr);
    }
    let delta_gamma = norm + (3.0 * m.lambda0 + 2.0 * m.mu0) / (2.0 * m.mu0) * tr * m.alpha;
    let e = eps - (delta_gamma.max(0.0) / norm) * eps_hat;
    (Vec3::new(e.x.exp(), e.y.exp(), e.z.exp()), 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn random_f(rng: &mut SplitMix64, amplitude: f32) -> Mat3 {
        Mat3::IDENTITY + amplitude * Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-1.0, 1.0)))
    }

    fn max_abs(m: Mat3) -> f32 {
        m.to_cols_array().iter().fold(0.0f32, |a, x| a.max(x.abs()))
    }

    #[test]
    fn snow_singular_values_stay_in_the_clamp_and_jp_tracks_the_total_volume() {
        let params = MaterialParams::paper_snow();
        let mut rng = SplitMix64::new(21);
        let mut checked = 0;
        for _ in 0..500 {
            let f_trial = random_f(&mut rng, 0.04);
            let jp = rng.range_f32(0.95, 1.1);
            let out = snow(&params, f_trial, jp);
            let sigma = svd3(out.f).sigma;
            for s in sigma.to_array() {
                assert!((1.0 - 2.5e-2 - 1e-5..=1.0 + 4.5e-3 + 1e-5).contains(&s), "σ = {s}");
            }
            // Jp · det F_E = det F_total with det F_total = Jp_old · det F_trial, while the Jp
            // clamp is inactive (the clamp deliberately forgets volume beyond it).
            let total = jp * f_trial.determinant();
            if out.jp > JP_MIN && out.jp < JP_MAX {
                checked += 1;
                assert!((out.jp * out.f.determinant() - total).abs() < 1e-5 * total.abs(), "volume not conserved");
            }
            assert!(max_abs(out.tau - out.tau.transpose()) <= 1e-5 * max_abs(out.tau) + 1e-3, "τ is symmetric");
        }
        assert!(checked > 400, "only {checked} of 500 cases had an unclamped Jp");
    }

    /// The solver's fast path (warm-started SVD carried from step to step) against the robust
    /// [`update`] over a long sequence of random velocity gradients, for snow and sand.
    #[test]
    fn warm_started_update_agrees_with_the_robust_update() {
        let mut rng = SplitMix64::new(41);
        for m in [MaterialParams::paper_snow(), MaterialParams::sand(30.0).unwrap(), MaterialParams::paper_rain()] {
            let (mut f, mut jp, mut v) = (Mat3::IDENTITY, m.initial_jp(), Mat3::IDENTITY);
            for step in 0..2000 {
                let amplitude = if step % 100 < 50 { 2e-3 } else { 2e-2 };
                let f_trial = random_f(&mut rng, amplitude) * f;
                let robust = update(&m, f_trial, jp);
                let (fast, v_next) = update_warm(&m, f_trial, jp, v);
                let stress_scale = max_abs(robust.tau).max(m.mu0 * 1e-3);
                assert!(
                    max_abs(fast.f - robust.f) < 2e-6,
                    "{:?} step {step}: F {:?} vs {:?}",
                    m.kind,
                    fast.f,
                    robust.f
                );
                assert!(max_abs(fast.tau - robust.tau) < 1e-4 * stress_scale, "{:?} step {step}: τ", m.kind);
                assert!((fast.jp - robust.jp).abs() < 1e-5 * robust.jp.abs().max(1.0), "{:?} step {step}: Jp", m.kind);
                (f, jp, v) = (robust.f, robust.jp, v_next);
            }
        }
    }

    #[test]
    fn snow_jp_is_clamped_so_hardening_stays_bounded() {
        let params = MaterialParams::paper_snow();
        let crushed = snow(&params, Mat3::from_diagonal(Vec3::splat(0.5)), 0.7);
        assert_eq!(crushed.jp, JP_MIN);
        let stretched = snow(&params, Mat3::from_diagonal(Vec3::splat(3.0)), 19.0);
        assert_eq!(stretched.jp, JP_MAX);
    }

    #[test]
    fn undeformed_materials_are_stress_free() {
        for m in [MaterialParams::paper_snow(), MaterialParams::paper_rain(), MaterialParams::sand(30.0).unwrap()] {
            let out = update(&m, Mat3::IDENTITY, m.initial_jp());
            assert!(max_abs(out.tau) < 1e-3, "{:?}: τ = {:?}", m.kind, out.tau);
            assert!(max_abs(out.f - Mat3::IDENTITY) < 1e-6);
        }
    }

    #[test]
    fn water_keeps_only_the_volume_ratio() {
        let water = MaterialParams::paper_rain();
        let mut rng = SplitMix64::new(4);
        for _ in 0..100 {
            let f_trial = random_f(&mut rng, 0.05) * Mat3::from_diagonal(Vec3::new(0.97, 1.0, 1.0));
            let out = update(&water, f_trial, 0.97);
            let j = f_trial.determinant();
            assert_eq!(out.f, Mat3::from_diagonal(Vec3::new(j, 1.0, 1.0)));
            assert_eq!(out.jp, j);
            let p = water.lambda0 * j * (j - 1.0);
            assert_eq!(out.tau, Mat3::from_diagonal(Vec3::splat(p)));
        }
    }

    #[test]
    fn sand_in_tension_becomes_stress_free_rotation() {
        let sand_m = MaterialParams::sand(30.0).unwrap();
        let mut rng = SplitMix64::new(8);
        for _ in 0..100 {
            let r = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), rng.range_f32(0.0, 6.0));
            let stretch = Mat3::from_diagonal(Vec3::new(1.1, 1.05, rng.range_f32(0.99, 1.02)));
            let f_trial = r * stretch;
            let out = sand(&sand_m, f_trial, 0.0);
            let s = svd3(f_trial);
            assert!(max_abs(out.f - s.u * s.v.transpose()) < 1e-5, "F = UVᵀ expected");
            assert!(max_abs(out.tau) < 1e-2, "τ = {:?}", out.tau);
            assert!(out.jp > 0.0, "tension is stored as a log-volume correction");
        }
    }

    #[test]
    fn sand_in_compression_ends_on_or_inside_the_yield_cone() {
        let m = MaterialParams::sand(30.0).unwrap();
        let k = (3.0 * m.lambda0 + 2.0 * m.mu0) / (2.0 * m.mu0) * m.alpha;
        let mut rng = SplitMix64::new(13);
        let mut projected = 0;
        for _ in 0..500 {
            let sigma = Vec3::new(rng.range_f32(0.85, 1.05), rng.range_f32(0.85, 1.05), rng.range_f32(0.85, 1.0));
            let (out, jp) = sand_projection(&m, sigma, 0.0);
            let tr_in = sigma.x.ln() + sigma.y.ln() + sigma.z.ln();
            if tr_in >= 0.0 {
                continue;
            }
            assert_eq!(jp, 0.0);
            let eps = Vec3::new(out.x.ln(), out.y.ln(), out.z.ln());
            let tr = eps.x + eps.y + eps.z;
            assert!((tr - tr_in).abs() < 1e-5, "the projection is volume preserving");
            let hat = eps - Vec3::splat(tr / 3.0);
            let yield_fn = hat.length() + k * tr;
            assert!(yield_fn <= 1e-5, "outside the cone: {yield_fn}");
            let hat_in = Vec3::new(sigma.x.ln(), sigma.y.ln(), sigma.z.ln()) - Vec3::splat(tr_in / 3.0);
            if hat_in.length() + k * tr_in > 0.0 {
                projected += 1;
                assert!(yield_fn.abs() < 1e-5, "a projected state lies on the cone: {yield_fn}");
            } else {
                assert!((out - sigma).abs().max_element() < 1e-5, "elastic states are unchanged");
            }
        }
        assert!(projected > 50, "the sample exercised the projection ({projected})");
    }
}
