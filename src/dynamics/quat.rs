//! Quaternion pieces of the recurrence and their vector–Jacobian products, on plain
//! 4-vectors (x, y, z, w) so that gradients (which are not rotations) use the same code.
//!
//! - Hamilton product u = a ⊗ b; with the Euclidean inner product on ℝ⁴, right
//!   multiplication by b has adjoint right multiplication by b̄: ∂a = ∂u ⊗ b̄, ∂b = ā ⊗ ∂u.
//! - Normalisation q̂ = u/|u|: ∂u = (∂q̂ − q̂ (q̂·∂q̂)) / |u|.
//! - Axis-angle step (the authors' `dq`, dt = 1 frame): θ = |ω|,
//!   dq(ω) = (k(θ)·ω, cos(θ/2)) with k = sin(θ/2)/θ (k → ½ − θ²/48 as θ → 0).
//!   ∂ω = k·∂v + ((∂v·ω)·κ − ∂w·k/2)·ω with κ = k'(θ)/θ (→ −1/24 + θ²/960).

use glam::Vec4;

/// θ below which the series forms of k and κ are used (their next terms are < 1e-10).
pub(crate) const SMALL_ANGLE: f32 = 1e-2;

/// Hamilton product, (x, y, z, w) order.
#[inline]
pub fn mul(a: Vec4, b: Vec4) -> Vec4 {
    Vec4::new(
        a.w * b.x + a.x * b.w + (a.y * b.z - a.z * b.y),
        a.w * b.y + a.y * b.w + (a.z * b.x - a.x * b.z),
        a.w * b.z + a.z * b.w + (a.x * b.y - a.y * b.x),
        a.w * b.w - (a.x * b.x + a.y * b.y + a.z * b.z),
    )
}

/// Conjugate.
#[inline]
pub fn conj(q: Vec4) -> Vec4 {
    Vec4::new(-q.x, -q.y, -q.z, q.w)
}

/// VJP of `mul(a, b)`: (∂a, ∂b).
#[inline]
pub fn mul_backward(a: Vec4, b: Vec4, g: Vec4) -> (Vec4, Vec4) {
    (mul(g, conj(b)), mul(conj(a), g))
}

/// `u / |u|`.
#[inline]
pub fn normalize(u: Vec4) -> Vec4 {
    u / u.length()
}

/// VJP of [`normalize`] at `u`.
#[inline]
pub fn normalize_backward(u: Vec4, g: Vec4) -> Vec4 {
    let n = u.length();
    let q = u / n;
    (g - q * q.dot(g)) / n
}

/// k(θ) = sin(θ/2)/θ and κ(θ) = k'(θ)/θ.
fn k_and_kappa(theta: f32) -> (f32, f32) {
    if theta < SMALL_ANGLE {
        let t2 = theta * theta;
        (0.5 - t2 / 48.0, -1.0 / 24.0 + t2 / 960.0)
    } else {
        let (s, c) = (0.5 * theta).sin_cos();
        let k = s / theta;
        (k, (0.5 * theta * c - s) / (theta * theta * theta))
    }
}

/// The rotation by the axis-angle vector `omega` (radians), (x, y, z, w).
#[inline]
pub fn from_axis_angle(omega: glam::Vec3) -> Vec4 {
    let theta = omega.length();
    let (k, _) = k_and_kappa(theta);
    let v = omega * k;
    Vec4::new(v.x, v.y, v.z, (0.5 * theta).cos())
}

/// VJP of [`from_axis_angle`].
#[inline]
pub fn from_axis_angle_backward(omega: glam::Vec3, g: Vec4) -> glam::Vec3 {
    let theta = omega.length();
    let (k, kappa) = k_and_kappa(theta);
    let gv = g.truncate();
    gv * k + omega * (gv.dot(omega) * kappa - g.w * k * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    fn fd_check(f: impl Fn(Vec4) -> f64, x: Vec4, analytic: Vec4) {
        for k in 0..4 {
            let h = 1e-3f32;
            let (mut p, mut m) = (x, x);
            p[k] += h;
            m[k] -= h;
            let fd = (f(p) - f(m)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(analytic[k])).abs() < 2e-3 * (1.0 + fd.abs()),
                "component {k}: {fd} vs {}",
                analytic[k]
            );
        }
    }

    #[test]
    fn hamilton_product_matches_glam() {
        let a = Quat::from_xyzw(0.1, -0.4, 0.3, 0.8).normalize();
        let b = Quat::from_xyzw(-0.5, 0.2, 0.6, 0.5).normalize();
        let ours = mul(Vec4::from(a), Vec4::from(b));
        assert!((ours - Vec4::from(a * b)).abs().max_element() < 1e-6);
        // The identity is exact.
        assert_eq!(mul(Vec4::W, Vec4::from(b)), Vec4::from(b));
    }

    #[test]
    fn product_and_normalisation_gradients_match_finite_differences() {
        let a = Vec4::new(0.3, -0.2, 0.5, 0.9);
        let b = Vec4::new(-0.1, 0.7, 0.2, 0.4);
        let w = Vec4::new(0.7, -1.1, 0.4, 0.9);
        let (da, db) = mul_backward(a, b, w);
        fd_check(|x| f64::from(mul(x, b).dot(w)), a, da);
        fd_check(|x| f64::from(mul(a, x).dot(w)), b, db);
        fd_check(|x| f64::from(normalize(x).dot(w)), a, normalize_backward(a, w));
    }

    #[test]
    fn axis_angle_matches_glam_and_its_gradient_matches_finite_differences() {
        for omega in [Vec3::new(0.3, -0.8, 0.5), Vec3::new(2e-3, 1e-3, -3e-3), Vec3::ZERO] {
            let q = from_axis_angle(omega);
            let want = if omega == Vec3::ZERO { Quat::IDENTITY } else { Quat::from_scaled_axis(omega) };
            assert!((q - Vec4::from(want)).abs().max_element() < 1e-6, "{omega}");
            let w = Vec4::new(0.4, 0.9, -0.6, 1.3);
            let g = from_axis_angle_backward(omega, w);
            for a in 0..3 {
                let h = 1e-3;
                let (mut p, mut m) = (omega, omega);
                p[a] += h;
                m[a] -= h;
                let fd = f64::from(from_axis_angle(p).dot(w) - from_axis_angle(m).dot(w)) / (2.0 * f64::from(h));
                assert!((fd - f64::from(g[a])).abs() < 2e-3, "{omega} axis {a}: {fd} vs {}", g[a]);
            }
        }
        assert_eq!(from_axis_angle(Vec3::ZERO), Vec4::W, "no rotation is exactly the identity");
    }
}
