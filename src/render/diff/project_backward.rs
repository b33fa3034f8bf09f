//! Vector–Jacobian product of [`crate::render::project_gaussian`] for an SH-degree-0
//! Gaussian: screen-space gradients (mean, conic, colour, opacity) → gradients of the stored
//! parameters (position, log-scale, quaternion as stored, opacity logit, SH DC).
//!
//! The forward quantities are recomputed with the projection's own expressions
//! (p = Wμ + t, q̂ = q/|q|, L = W R(q̂) S, J rows j₀, j₁ at the frustum-clamped x/z, y/z,
//! m_k = Lᵀ j_k, Σ2D = [[m₀·m₀ + ε, m₀·m₁], [m₀·m₁, m₁·m₁ + ε]], det = ac − b²), then:
//!
//! ```text
//! conic (A, B, C) = (c, −b, a)/det:
//!   ∂L/∂a = (−c²·gA + bc·gB − b²·gC)/det²
//!   ∂L/∂b = (2bc·gA − (det + 2b²)·gB + 2ab·gC)/det²
//!   ∂L/∂c = (−b²·gA + ab·gB − a²·gC)/det²
//! Σ2D → m:  ∂m₀ = 2·∂a·m₀ + ∂b·m₁,  ∂m₁ = ∂b·m₀ + 2·∂c·m₁
//! m_k = Lᵀ j_k:  ∂L += j₀ ⊗ ∂m₀ + j₁ ⊗ ∂m₁,  ∂j_k = L ∂m_k
//! j₀ = (fx/z, 0, −fx·x̃/z), x̃ = clamp(x/z): ∂x̃/∂x = 1/z, ∂x̃/∂z = −x/z² unless clamped (0)
//! mean = (fx x/z + cx, fy y/z + cy);  ∂μ = Wᵀ ∂p
//! L = M diag(s), M = W R:  ∂s_c = Σ_r M_rc ∂L_rc,  ∂(log s) = s ⊙ ∂s,  ∂R = Wᵀ (∂L diag(s))
//! R(q̂) (Hamilton, w first) → ∂q̂;  q̂ = q/|q|:  ∂q = (∂q̂ − q̂(q̂·∂q̂))/|q|
//! opacity = σ(logit): ∂logit = o(1 − o)·∂o;  colour = max(0, ½ + C0·dc): ∂dc = C0·∂rgb where > 0
//! ```
//!
//! Degree 0 has no view dependence, so there is no view-direction → position term.

use glam::{Mat3, Vec2, Vec3, Vec4};

use super::composite::ScreenGrad;
use crate::render::project::{LOW_PASS_VARIANCE, ProjectionView};
use crate::splat::{GaussianCloud, SH_C0, sigmoid};

/// Gradients of one Gaussian's parameters.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ParamGrad {
    /// ∂L/∂position (world).
    pub position: Vec3,
    /// ∂L/∂log-scale.
    pub log_scale: Vec3,
    /// ∂L/∂quaternion as stored, (x, y, z, w) in glam's order.
    pub rotation: Vec4,
    /// ∂L/∂opacity (activated).
    pub opacity: f32,
    /// ∂L/∂opacity logit.
    pub opacity_logit: f32,
    /// ∂L/∂colour (the rendered RGB).
    pub color: Vec3,
    /// ∂L/∂SH DC coefficient.
    pub sh_dc: Vec3,
}

/// The VJP of the projection of Gaussian `i` (see the module notes). `i` must be a
/// Gaussian that `project_gaussian` did not cull.
pub(crate) fn project_backward(cloud: &GaussianCloud, i: usize, view: &ProjectionView, g: &ScreenGrad) -> ParamGrad {
    let position = cloud.positions[i];
    let q = cloud.rotations[i];
    let scale = cloud.log_scales[i].exp();
    let w = view.rotation;

    let p = w * position + view.translation;
    let inv_z = 1.0 / p.z;
    let qn = q.length();
    let qh = q / qn;
    let r = Mat3::from_quat(qh);
    let m = w * r;
    let l = m * Mat3::from_diagonal(scale);
    let x_raw = p.x * inv_z;
    let y_raw = p.y * inv_z;
    let x_over_z = x_raw.clamp(-view.lim_x_neg, view.lim_x_pos);
    let y_over_z = y_raw.clamp(-view.lim_y_neg, view.lim_y_pos);
    let j0 = Vec3::new(view.fx * inv_z, 0.0, -view.fx * x_over_z * inv_z);
    let j1 = Vec3::new(0.0, view.fy * inv_z, -view.fy * y_over_z * inv_z);
    let lt = l.transpose();
    let m0 = lt * j0;
    let m1 = lt * j1;
    let a = m0.dot(m0) + LOW_PASS_VARIANCE;
    let b = m0.dot(m1);
    let c = m1.dot(m1) + LOW_PASS_VARIANCE;
    let det = a * c - b * b;

    // Conic → covariance.
    let Vec3 { x: ga, y: gb, z: gc } = g.conic;
    let inv_det2 = 1.0 / (det * det);
    let da = (-c * c * ga + b * c * gb - b * b * gc) * inv_det2;
    let db = (2.0 * b * c * ga - (det + 2.0 * b * b) * gb + 2.0 * a * b * gc) * inv_det2;
    let dc = (-b * b * ga + a * b * gb - a * a * gc) * inv_det2;

    // Covariance → rows of J L.
    let dm0 = 2.0 * da * m0 + db * m1;
    let dm1 = db * m0 + 2.0 * dc * m1;
    // m_k = Lᵀ j_k: ∂L[r][c] = j0[r] ∂m0[c] + j1[r] ∂m1[c] (row r, column c).
    let dl = outer(j0, dm0) + outer(j1, dm1);
    let dj0 = l * dm0;
    let dj1 = l * dm1;

    // J and the mean → camera-space centre.
    let inv_z2 = inv_z * inv_z;
    let mut dp = Vec3::ZERO;
    let Vec2 { x: gmx, y: gmy } = g.mean;
    dp.x += gmx * view.fx * inv_z;
    dp.y += gmy * view.fy * inv_z;
    dp.z += -(gmx * view.fx * p.x + gmy * view.fy * p.y) * inv_z2;
    dp.z += -dj0.x * view.fx * inv_z2 - dj1.y * view.fy * inv_z2;
    // j0.z = −fx·x̃/z: ∂/∂z at fixed x̃ is fx·x̃/z²; through x̃ (when not clamped) −fx/z·∂x̃.
    dp.z += dj0.z * view.fx * x_over_z * inv_z2 + dj1.z * view.fy * y_over_z * inv_z2;
    if x_over_z == x_raw {
        let dx_over_z = -dj0.z * view.fx * inv_z;
        dp.x += dx_over_z * inv_z;
        dp.z += -dx_over_z * p.x * inv_z2;
    }
    if y_over_z == y_raw {
        let dy_over_z = -dj1.z * view.fy * inv_z;
        dp.y += dy_over_z * inv_z;
        dp.z += -dy_over_z * p.y * inv_z2;
    }
    let position_grad = w.transpose() * dp;

    // L = M diag(s), M = W R.
    let dlog_scale = Vec3::new(
        m.x_axis.dot(dl.x_axis) * scale.x,
        m.y_axis.dot(dl.y_axis) * scale.y,
        m.z_axis.dot(dl.z_axis) * scale.z,
    );
    let dm = Mat3::from_cols(dl.x_axis * scale.x, dl.y_axis * scale.y, dl.z_axis * scale.z);
    let dr = w.transpose() * dm;
    let dqh = rotation_vjp(qh, dr);
    let dq = (dqh - Vec4::from(qh) * Vec4::from(qh).dot(dqh)) / qn;

    let opacity = sigmoid(cloud.opacity_logits[i]);
    let dc_raw = cloud.sh_dc[i] * SH_C0 + Vec3::splat(0.5);
    let unclamped = Vec3::select(dc_raw.cmpgt(Vec3::ZERO), Vec3::ONE, Vec3::ZERO);
    ParamGrad {
        position: position_grad,
        log_scale: dlog_scale,
        rotation: dq,
        opacity: g.opacity,
        opacity_logit: g.opacity * opacity * (1.0 - opacity),
        color: g.color,
        sh_dc: g.color * unclamped * SH_C0,
    }
}

/// u vᵀ as a column-major matrix: entry (row r, column c) = u[r]·v[c].
fn outer(u: Vec3, v: Vec3) -> Mat3 {
    Mat3::from_cols(u * v.x, u * v.y, u * v.z)
}

/// ∂L/∂q̂ (x, y, z, w) from ∂L/∂R for R = R(q̂) of a unit quaternion (glam's `from_quat`).
fn rotation_vjp(q: glam::Quat, dr: Mat3) -> Vec4 {
    let (x, y, z, w) = (q.x, q.y, q.z, q.w);
    // dR[row][col] = column `col`, component `row`.
    let e = |row: usize, col: usize| dr.col(col)[row];
    let (r00, r01, r02) = (e(0, 0), e(0, 1), e(0, 2));
    let (r10, r11, r12) = (e(1, 0), e(1, 1), e(1, 2));
    let (r20, r21, r22) = (e(2, 0), e(2, 1), e(2, 2));
    let dw = 2.0 * (-z * r01 + y * r02 + z * r10 - x * r12 - y * r20 + x * r21);
    let dx = 2.0 * (y * r01 + z * r02 + y * r10 - 2.0 * x * r11 - w * r12 + z * r20 + w * r21 - 2.0 * x * r22);
    let dy = 2.0 * (-2.0 * y * r00 + x * r01 + w * r02 + x * r10 + z * r12 - w * r20 + z * r21 - 2.0 * y * r22);
    let dz = 2.0 * (-2.0 * z * r00 - w * r01 + x * r02 + w * r10 - 2.0 * z * r11 + y * r12 + x * r20 + y * r21);
    Vec4::new(dx, dy, dz, dw)
}
