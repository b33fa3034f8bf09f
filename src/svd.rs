//! Robust 3 × 3 singular value decomposition `F = U Σ Vᵀ` with rotation-valued `U` and `V`.
//!
//! Method: the symmetric eigenproblem `FᵀF = V Σ² Vᵀ` is solved by cyclic Jacobi rotations in
//! `f64` (Golub & Van Loan, *Matrix Computations*, §8.5) with the square-root-free approximate
//! Givens angles of McAdams et al. 2011 (*Computing the SVD of 3×3 matrices with minimal
//! branching and elementary floating point operations*),
//! the eigenvalues are sorted in decreasing order, and `U` is built column by column:
//! `u₀ = F v₀ / ‖F v₀‖`, `u₁` = the part of `F v₁` orthogonal to `u₀` (any unit vector ⟂ `u₀`
//! when `F` has rank < 2), `u₂ = u₀ × u₁`. `V` is made a rotation by flipping `v₂` when
//! `det V < 0`; then `σ₂ = u₂ · F v₂` carries the sign of `det F`. This is the convention of
//! Irving et al. 2004 and Stomakhin et al. 2013 (the reflection of an inverted element is moved
//! onto the smallest singular value), so `det U = det V = 1`, `σ₀ ≥ σ₁ ≥ |σ₂|`, and
//! `R = U Vᵀ` is the closest rotation to `F` (the polar factor used by fixed-corotated
//! elasticity). Computing `U` from `F V` rather than from a second eigenproblem keeps
//! `U Σ Vᵀ = F` to rounding even for singular and repeated-singular-value matrices; relative
//! accuracy of very small singular values is ~`1e-16·σ₀²/σ₂`, far below `f32` resolution for
//! every deformation MPM produces.

use glam::{DMat3, DVec3, Mat3, Vec3};

/// Jacobi sweeps at most; a sweep is three rotations. With approximate Givens angles the
/// off-diagonal mass falls about cubically per sweep once the angles are small, reaching the
/// tolerance in 3–5 sweeps for MPM deformations; 16 is a safe cap for adversarial input.
const MAX_SWEEPS: usize = 16;

/// `cot²(π/8) = 3 + 2√2`: the first-order half-angle is used while it is below π/8.
const GAMMA: f64 = 5.828_427_124_746_19;

/// Off-diagonal mass, relative to the squared Frobenius norm, below which `FᵀF` counts as
/// diagonal: off-diagonal entries below 1e-10 of the norm, far below `f32` resolution of the
/// results.
const OFF_DIAGONAL_TOLERANCE: f64 = 1e-20;

/// A singular value below this fraction of `σ₀` is treated as zero when building `U`'s columns.
const RANK_TOLERANCE: f64 = 1e-12;

/// `F = U · diag(sigma) · Vᵀ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Svd3 {
    /// Left rotation, `det U = 1`.
    pub u: Mat3,
    /// Singular values `σ₀ ≥ σ₁ ≥ |σ₂|`; `σ₂ < 0` exactly when `det F < 0`.
    pub sigma: Vec3,
    /// Right rotation, `det V = 1`.
    pub v: Mat3,
}

impl Default for Svd3 {
    /// The SVD of the identity.
    fn default() -> Self {
        Self { u: Mat3::IDENTITY, sigma: Vec3::ONE, v: Mat3::IDENTITY }
    }
}

impl Svd3 {
    /// `U · diag(sigma) · Vᵀ`.
    pub fn reconstruct(&self) -> Mat3 {
        self.u * Mat3::from_diagonal(self.sigma) * self.v.transpose()
    }
}

/// The SVD of `f` (see the module notes for the conventions).
pub fn svd3(f: Mat3) -> Svd3 {
    let fd = f.as_dmat3();
    let (v, lambda) = jacobi_eigen(fd.transpose() * fd);
    let (u, sigma) = left_vectors(fd, v, lambda);
    Svd3 { u: u.as_mat3(), sigma: sigma.as_vec3(), v: v.as_mat3() }
}

/// The SVD of `f`, with the Jacobi iteration started from the guess `v_guess` of the right
/// singular vectors (e.g. the particle's `V` of the previous substep).
///
/// Same algorithm, tolerance and conventions as [`svd3`]; only the starting basis differs: the
/// guess is re-orthonormalised (Gram–Schmidt in `f64`, `v₂ = v₀ × v₁`, so the start is an exact
/// rotation however the stored `f32` guess has drifted) and the eigenproblem is solved for
/// `(F Q)ᵀ(F Q) = Qᵀ FᵀF Q`, which is already nearly diagonal when `F` changed little since `Q`
/// was computed: two sweeps (rarely three) reach the tolerance instead of two to five. A guess
/// that is not close to a rotation (non-finite, or columns far from unit and orthogonal) is
/// replaced by the identity, i.e. the cold start of [`svd3`]. The result agrees with [`svd3`]
/// to rounding in `σ`, `U Σ Vᵀ` and `U Vᵀ` (`U`, `V` themselves are only unique up to rotations
/// within repeated singular values). This is lane 0 of [`svd3_warm_batch`]; the solver calls
/// the batch.
pub fn svd3_warm(f: Mat3, v_guess: Mat3) -> Svd3 {
    let mut fs = [Mat3::IDENTITY; LANES];
    let mut vs = [Mat3::IDENTITY; LANES];
    fs[0] = f;
    vs[0] = v_guess;
    svd3_warm_batch(&fs, &vs)[0]
}

/// Matrices per call of [`svd3_warm_batch`].
pub const LANES: usize = 4;

/// One `f64` per lane.
type Lanes = [f64; LANES];

/// [`svd3_warm`] of [`LANES`] matrices at once (unused lanes can hold the identity).
///
/// The Jacobi sweeps, the bulk of the cost, run on all lanes together in structure-of-arrays
/// form, so the compiler vectorises them and the lanes' long dependency chains (a division per
/// rotation) overlap. Each lane is computed exactly as it would be alone: a lane that has
/// converged is rotated by the identity (`c = 1`, `s = 0`, an exact no-op) while the others
/// finish, so a particle's result never depends on which particles share its batch.
pub fn svd3_warm_batch(f: &[Mat3; LANES], v_guess: &[Mat3; LANES]) -> [Svd3; LANES] {
    // Column-major 3 × 3 matrices and 3-vectors with one f64 lane per input matrix.
    let fm: LaneMat = tri(|c| tri(|r| lanes(|k| f64::from(f[k].col(c)[r]))));
    let gm: LaneMat = tri(|c| tri(|r| lanes(|k| f64::from(v_guess[k].col(c)[r]))));
    // Gram–Schmidt of the guess, `q₂ = q₀ × q₁`; a guess that is not close to a rotation
    // starts from the identity (the cold start of `svd3`, same rotations and tolerance).
    let l0 = sqrt_lanes(dot(&gm[0], &gm[0]));
    let c0 = scale_vec(&gm[0], lanes(|k| 1.0 / l0[k]));
    let d01 = dot(&c0, &gm[1]);
    let r1: LaneVec = tri(|r| lanes(|k| gm[1][r][k] - c0[r][k] * d01[k]));
    let l1 = sqrt_lanes(dot(&r1, &r1));
    let c1 = scale_vec(&r1, lanes(|k| 1.0 / l1[k]));
    let c2 = cross(&c0, &c1);
    let near: [bool; LANES] = lane_flags(|k| (l0[k] - 1.0).abs() < 1e-2 && (l1[k] - 1.0).abs() < 1e-2);
    let pick = |c: &LaneVec, axis: usize| -> LaneVec {
        tri(|r| lanes(|k| if near[k] { c[r][k] } else { f64::from(u8::from(r == axis)) }))
    };
    let mut v: LaneMat = [pick(&c0, 0), pick(&c1, 1), pick(&c2, 2)];
    // The eigenproblem of (F Q)ᵀ(F Q), nearly diagonal for a good guess.
    let g: LaneMat = tri(|j| mat_vec(&fm, &v[j]));
    let (mut a00, mut a11, mut a22) = (dot(&g[0], &g[0]), dot(&g[1], &g[1]), dot(&g[2], &g[2]));
    let (mut a01, mut a02, mut a12) = (dot(&g[0], &g[1]), dot(&g[0], &g[2]), dot(&g[1], &g[2]));
    let norm2: Lanes = lanes(|k| {
        a00[k] * a00[k]
            + a11[k] * a11[k]
            + a22[k] * a22[k]
            + 2.0 * (a01[k] * a01[k] + a02[k] * a02[k] + a12[k] * a12[k])
    });
    for _ in 0..MAX_SWEEPS {
        let active: [bool; LANES] =
            lane_flags(|k| a01[k] * a01[k] + a02[k] * a02[k] + a12[k] * a12[k] > OFF_DIAGONAL_TOLERANCE * norm2[k]);
        if !active.contains(&true) {
            break;
        }
        let [v0, v1, v2] = &mut v;
        rotate_lanes(&active, &mut a00, &mut a11, &mut a01, &mut a02, &mut a12, v0, v1);
        rotate_lanes(&active, &mut a00, &mut a22, &mut a02, &mut a01, &mut a12, v0, v2);
        rotate_lanes(&active, &mut a11, &mut a22, &mut a12, &mut a01, &mut a02, v1, v2);
    }
    // Sort by decreasing eigenvalue (three compare-exchanges per lane), then make V a rotation.
    let mut lambda = [a00, a11, a22];
    for (i, j) in [(0, 1), (1, 2), (0, 1)] {
        for k in 0..LANES {
            if lambda[i][k] < lambda[j][k] {
                (lambda[i][k], lambda[j][k]) = (lambda[j][k], lambda[i][k]);
                let [lo, hi] = v.get_disjoint_mut([i, j]).unwrap_or_else(|_| unreachable!("i < j"));
                for (a, b) in lo.iter_mut().zip(hi.iter_mut()) {
                    std::mem::swap(&mut a[k], &mut b[k]);
                }
            }
        }
    }
    let det = dot(&v[0], &cross(&v[1], &v[2]));
    for k in (0..LANES).filter(|&k| det[k] < 0.0) {
        for component in &mut v[2] {
            component[k] = -component[k];
        }
    }
    // `U` from F V as in `left_vectors`; lanes that need its rank-deficient branches redo it.
    let fv: LaneMat = tri(|j| mat_vec(&fm, &v[j]));
    let s0 = sqrt_lanes(dot(&fv[0], &fv[0]));
    let u0 = scale_vec(&fv[0], lanes(|k| 1.0 / s0[k]));
    let d = dot(&u0, &fv[1]);
    let r1: LaneVec = tri(|r| lanes(|k| fv[1][r][k] - u0[r][k] * d[k]));
    let l1 = sqrt_lanes(dot(&r1, &r1));
    let u1 = scale_vec(&r1, lanes(|k| 1.0 / l1[k]));
    let u2 = cross(&u0, &u1);
    let sigma = [dot(&u0, &fv[0]), dot(&u1, &fv[1]), dot(&u2, &fv[2])];
    let mut out = [Svd3::default(); LANES];
    for (k, out) in out.iter_mut().enumerate() {
        let col = |c: &LaneVec| DVec3::new(c[0][k], c[1][k], c[2][k]);
        let vm = DMat3::from_cols(col(&v[0]), col(&v[1]), col(&v[2]));
        let scale = lambda[0][k].max(0.0).sqrt().max(s0[k]);
        let regular =
            scale > 0.0 && scale.is_finite() && s0[k] > RANK_TOLERANCE * scale && l1[k] > RANK_TOLERANCE * scale;
        let (u, sig) = if regular {
            (DMat3::from_cols(col(&u0), col(&u1), col(&u2)), DVec3::new(sigma[0][k], sigma[1][k], sigma[2][k]))
        } else {
            left_vectors(fm_lane(&fm, k), vm, DVec3::new(lambda[0][k], lambda[1][k], lambda[2][k]))
        };
        *out = Svd3 { u: u.as_mat3(), sigma: sig.as_vec3(), v: vm.as_mat3() };
    }
    out
}

/// A 3-vector with one lane per matrix of a batch.
type LaneVec = [Lanes; 3];
/// A column-major 3 × 3 matrix with one lane per matrix of a batch.
type LaneMat = [LaneVec; 3];

// Plain loops rather than `std::array::from_fn`, which does not always inline.
#[inline(always)]
fn lanes(mut f: impl FnMut(usize) -> f64) -> Lanes {
    let mut out = [0.0; LANES];
    for (k, o) in out.iter_mut().enumerate() {
        *o = f(k);
    }
    out
}

#[inline(always)]
fn lane_flags(mut f: impl FnMut(usize) -> bool) -> [bool; LANES] {
    let mut out = [false; LANES];
    for (k, o) in out.iter_mut().enumerate() {
        *o = f(k);
    }
    out
}

#[inline(always)]
fn tri<T>(mut f: impl FnMut(usize) -> T) -> [T; 3] {
    [f(0), f(1), f(2)]
}

#[inline(always)]
fn sqrt_lanes(x: Lanes) -> Lanes {
    x.map(f64::sqrt)
}

#[inline(always)]
fn dot(a: &LaneVec, b: &LaneVec) -> Lanes {
    lanes(|k| a[0][k] * b[0][k] + a[1][k] * b[1][k] + a[2][k] * b[2][k])
}

#[inline(always)]
fn cross(a: &LaneVec, b: &LaneVec) -> LaneVec {
    [
        lanes(|k| a[1][k] * b[2][k] - b[1][k] * a[2][k]),
        lanes(|k| a[2][k] * b[0][k] - b[2][k] * a[0][k]),
        lanes(|k| a[0][k] * b[1][k] - b[0][k] * a[1][k]),
    ]
}

#[inline(always)]
fn scale_vec(a: &LaneVec, s: Lanes) -> LaneVec {
    a.map(|c| lanes(|k| c[k] * s[k]))
}

/// `m · v` per lane (`m` column-major).
#[inline(always)]
fn mat_vec(m: &LaneMat, v: &LaneVec) -> LaneVec {
    tri(|r| lanes(|k| m[0][r][k] * v[0][k] + m[1][r][k] * v[1][k] + m[2][r][k] * v[2][k]))
}

/// Lane `k` of `m`.
fn fm_lane(m: &LaneMat, k: usize) -> DMat3 {
    DMat3::from_cols_array_2d(&tri(|c| tri(|r| m[c][r][k])))
}

/// [`rotate`] on every lane, the identity on lanes that are not `active`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rotate_lanes(
    active: &[bool; LANES],
    app: &mut Lanes,
    aqq: &mut Lanes,
    apq: &mut Lanes,
    apr: &mut Lanes,
    aqr: &mut Lanes,
    vp: &mut [Lanes; 3],
    vq: &mut [Lanes; 3],
) {
    for k in 0..LANES {
        let (ch, sh) = (2.0 * (aqq[k] - app[k]), apq[k]);
        let (ch2, sh2) = (ch * ch, sh * sh);
        let inv = 1.0 / (ch2 + sh2 + f64::MIN_POSITIVE);
        let small = GAMMA * sh2 < ch2;
        let c = if small { (ch2 - sh2) * inv } else { std::f64::consts::FRAC_1_SQRT_2 };
        let s = if small { 2.0 * ch * sh * inv } else { std::f64::consts::FRAC_1_SQRT_2 };
        let (c, s) = if active[k] { (c, s) } else { (1.0, 0.0) };
        let (p, q, pq) = (app[k], aqq[k], apq[k]);
        let (cc, ss, cs) = (c * c, s * s, c * s);
        app[k] = cc * p - 2.0 * cs * pq + ss * q;
        aqq[k] = ss * p + 2.0 * cs * pq + cc * q;
        apq[k] = (cc - ss) * pq + cs * (p - q);
        let (pr, qr) = (apr[k], aqr[k]);
        apr[k] = c * pr - s * qr;
        aqr[k] = s * pr + c * qr;
        for d in 0..3 {
            let (a, b) = (vp[d][k], vq[d][k]);
            vp[d][k] = c * a - s * b;
            vq[d][k] = s * a + c * b;
        }
    }
}

/// Eigenvectors (columns, a rotation) and eigenvalues, sorted decreasingly, of the symmetric `a`.
fn jacobi_eigen(a: DMat3) -> (DMat3, DVec3) {
    // The six distinct entries and the eigenvector columns live in registers; the three
    // rotations of a sweep are unrolled with constant indices.
    let (mut a00, mut a11, mut a22) = (a.x_axis.x, a.y_axis.y, a.z_axis.z);
    let (mut a01, mut a02, mut a12) = (a.y_axis.x, a.z_axis.x, a.z_axis.y);
    let (mut v0, mut v1, mut v2) = (DVec3::X, DVec3::Y, DVec3::Z);
    let norm2 = a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12);
    for _ in 0..MAX_SWEEPS {
        if a01 * a01 + a02 * a02 + a12 * a12 <= OFF_DIAGONAL_TOLERANCE * norm2 {
            break;
        }
        rotate(&mut a00, &mut a11, &mut a01, &mut a02, &mut a12, &mut v0, &mut v1);
        rotate(&mut a00, &mut a22, &mut a02, &mut a01, &mut a12, &mut v0, &mut v2);
        rotate(&mut a11, &mut a22, &mut a12, &mut a01, &mut a02, &mut v1, &mut v2);
    }
    sort_eigenpairs([(a00, v0), (a11, v1), (a22, v2)])
}

/// Sorts eigenpairs by decreasing eigenvalue and makes the eigenvector matrix a rotation.
#[inline]
fn sort_eigenpairs(mut cols: [(f64, DVec3); 3]) -> (DMat3, DVec3) {
    // Three compare-exchanges sort the eigenpairs by decreasing eigenvalue.
    for (i, j) in [(0, 1), (1, 2), (0, 1)] {
        if cols[i].0 < cols[j].0 {
            cols.swap(i, j);
        }
    }
    let mut vs = DMat3::from_cols(cols[0].1, cols[1].1, cols[2].1);
    if vs.determinant() < 0.0 {
        vs.z_axis = -vs.z_axis;
    }
    (vs, DVec3::new(cols[0].0, cols[1].0, cols[2].0))
}

/// One Jacobi rotation `A ← Jᵀ A J`, `V ← V J` in the (p, q) plane, `r` the third index.
///
/// Approximate Givens angle (McAdams et al. 2011): the half-angle tangent is taken to first
/// order, `tan(θ/2) ≈ a_pq / (2(a_qq − a_pp))`, so `cos θ`, `sin θ` need one division and no
/// square root; when that half-angle exceeds π/8 the rotation is θ = π/4 instead, which still
/// reduces the off-diagonal mass, so the sweeps converge (about cubically once angles are
/// small). Written without branches so consecutive particles' SVDs overlap in the CPU.
#[inline(always)]
fn rotate(app: &mut f64, aqq: &mut f64, apq: &mut f64, apr: &mut f64, aqr: &mut f64, vp: &mut DVec3, vq: &mut DVec3) {
    let (ch, sh) = (2.0 * (*aqq - *app), *apq);
    let (ch2, sh2) = (ch * ch, sh * sh);
    let inv = 1.0 / (ch2 + sh2 + f64::MIN_POSITIVE);
    let small = f64::from(u8::from(GAMMA * sh2 < ch2));
    let c = small * ((ch2 - sh2) * inv) + (1.0 - small) * std::f64::consts::FRAC_1_SQRT_2;
    let s = small * (2.0 * ch * sh * inv) + (1.0 - small) * std::f64::consts::FRAC_1_SQRT_2;
    let (p, q, pq) = (*app, *aqq, *apq);
    let (cc, ss, cs) = (c * c, s * s, c * s);
    *app = cc * p - 2.0 * cs * pq + ss * q;
    *aqq = ss * p + 2.0 * cs * pq + cc * q;
    *apq = (cc - ss) * pq + cs * (p - q);
    let (pr, qr) = (*apr, *aqr);
    *apr = c * pr - s * qr;
    *aqr = s * pr + c * qr;
    let (a, b) = (*vp, *vq);
    *vp = c * a - s * b;
    *vq = s * a + c * b;
}

/// `U` (a rotation) and the signed singular values from `F` and its right singular vectors.
fn left_vectors(f: DMat3, v: DMat3, lambda: DVec3) -> (DMat3, DVec3) {
    let fv0 = f * v.x_axis;
    let fv1 = f * v.y_axis;
    let fv2 = f * v.z_axis;
    let s0 = fv0.length();
    let scale = lambda.x.max(0.0).sqrt().max(s0);
    if scale == 0.0 || !scale.is_finite() {
        // F = 0 (or non-finite): any rotation pair works; U = V gives U Σ Vᵀ = 0.
        return (v, DVec3::new(s0, fv1.length(), fv2.length()));
    }
    let u0 = if s0 > RANK_TOLERANCE * scale { fv0 / s0 } else { v.x_axis };
    let r1 = fv1 - u0 * u0.dot(fv1);
    let l1 = r1.length();
    let u1 = if l1 > RANK_TOLERANCE * scale { r1 / l1 } else { any_orthogonal(u0) };
    let u2 = u0.cross(u1);
    let u = DMat3::from_cols(u0, u1, u2);
    (u, DVec3::new(u0.dot(fv0), u1.dot(fv1), u2.dot(fv2)))
}

/// A unit vector orthogonal to the unit vector `a`.
fn any_orthogonal(a: DVec3) -> DVec3 {
    let axis = if a.x.abs() < 0.57 {
        DVec3::X
    } else if a.y.abs() < 0.57 {
        DVec3::Y
    } else {
        DVec3::Z
    };
    a.cross(axis).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn check(f: Mat3) {
        check_svd(f, svd3(f));
    }

    /// The conventions of the module notes for a computed SVD `s` of `f`.
    fn check_svd(f: Mat3, s: Svd3) {
        let scale = f.to_cols_array().iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-30);
        let err = (s.reconstruct() - f).to_cols_array().iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(err <= 2e-6 * scale, "reconstruction error {err} for {f:?} -> {s:?}");
        for q in [s.u, s.v] {
            let e = (q.transpose() * q - Mat3::IDENTITY).to_cols_array().iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(e < 2e-6, "not orthogonal ({e}): {q:?}");
            assert!((q.determinant() - 1.0).abs() < 2e-6, "det = {}", q.determinant());
        }
        assert!(s.sigma.x >= s.sigma.y && s.sigma.y >= s.sigma.z.abs() - 1e-6 * scale, "order {:?}", s.sigma);
        let det = f.as_dmat3().determinant();
        if det.abs() > 1e-6 * f64::from(scale).powi(3) {
            assert_eq!(s.sigma.z < 0.0, det < 0.0, "sign of σ₂ {:?} vs det {det}", s.sigma);
        }
    }

    fn random_rotation(rng: &mut SplitMix64) -> Mat3 {
        let axis = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()).normalize_or(Vec3::X);
        Mat3::from_axis_angle(axis, rng.range_f32(0.0, std::f32::consts::TAU))
    }

    #[test]
    fn svd_reconstructs_random_matrices_with_rotation_factors() {
        let mut rng = SplitMix64::new(11);
        for _ in 0..2000 {
            let f = Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-2.0, 2.0)));
            check(f);
            // Near-identity deformations, the common case in MPM.
            let g = Mat3::IDENTITY + 0.05 * Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-1.0, 1.0)));
            check(g);
        }
    }

    #[test]
    fn svd_handles_degenerate_and_inverted_matrices() {
        let mut rng = SplitMix64::new(5);
        check(Mat3::ZERO);
        check(Mat3::IDENTITY);
        check(-Mat3::IDENTITY);
        check(Mat3::from_diagonal(Vec3::new(1.0, 1.0, -1.0)));
        check(Mat3::from_diagonal(Vec3::new(2.0, 0.0, 0.0)));
        check(Mat3::from_diagonal(Vec3::new(1e-8, 3.0, 1e-8)));
        for _ in 0..500 {
            let (r1, r2) = (random_rotation(&mut rng), random_rotation(&mut rng));
            let a = rng.range_f32(0.1, 3.0);
            let cases = [
                Vec3::new(a, a, a),           // repeated (all equal)
                Vec3::new(a, a, 0.5 * a),     // repeated pair
                Vec3::new(a, 0.0, 0.0),       // rank 1
                Vec3::new(a, 0.3 * a, 0.0),   // rank 2
                Vec3::new(a, 0.5 * a, -0.2),  // inverted
                Vec3::new(a, a * 1e-4, 1e-7), // badly conditioned
            ];
            for d in cases {
                check(r1 * Mat3::from_diagonal(d) * r2.transpose());
            }
            let u = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            let w = Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            check(Mat3::from_cols(u * w.x, u * w.y, u * w.z)); // outer product, rank 1
        }
    }

    fn max_abs(m: Mat3) -> f32 {
        m.to_cols_array().iter().fold(0.0f32, |a, x| a.max(x.abs()))
    }

    #[test]
    fn warm_started_svd_meets_the_conventions_for_any_guess() {
        let mut rng = SplitMix64::new(23);
        let junk = [Mat3::ZERO, Mat3::from_diagonal(Vec3::splat(f32::NAN)), 3.0 * Mat3::IDENTITY, -Mat3::IDENTITY];
        for i in 0..2000 {
            let f = Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-2.0, 2.0)));
            let g = Mat3::IDENTITY + 0.05 * Mat3::from_cols_array(&std::array::from_fn(|_| rng.range_f32(-1.0, 1.0)));
            let guess = if i % 5 == 0 { junk[i / 5 % junk.len()] } else { random_rotation(&mut rng) };
            check_svd(f, svd3_warm(f, guess));
            check_svd(g, svd3_warm(g, guess));
        }
        for d in [Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(1.0, 1.0, -1.0), Vec3::new(1e-8, 3.0, 1e-8)] {
            let f = Mat3::from_diagonal(d);
            check_svd(f, svd3_warm(f, random_rotation(&mut rng)));
        }
    }

    /// The fast path (warm start, batched lanes) against the robust `svd3` on the matrices MPM
    /// produces: a deformation gradient updated by small velocity gradients, the guess being
    /// the previous step's `V`. The singular values, `U Σ Vᵀ` and the polar factor `U Vᵀ` (all
    /// unique) agree to `f32` rounding.
    #[test]
    fn warm_started_batched_svd_agrees_with_the_robust_path() {
        let mut rng = SplitMix64::new(31);
        let mut fs = [Mat3::IDENTITY; LANES];
        let mut vs = [Mat3::IDENTITY; LANES];
        let (mut worst_sigma, mut worst_r) = (0.0f32, 0.0f32);
        for step in 0..3000 {
            for (k, f) in fs.iter_mut().enumerate() {
                let amplitude = [1e-3, 1e-2, 5e-2, 0.2][k];
                let c = Mat3::from_cols_array(&std::array::from_fn(|_| amplitude * rng.normal_f32()));
                *f = (Mat3::IDENTITY + c) * *f;
                if step % 500 == 0 {
                    *f = random_rotation(&mut rng) * Mat3::from_diagonal(Vec3::new(1.01, 0.98, 0.995));
                }
            }
            let fast = svd3_warm_batch(&fs, &vs);
            for k in 0..LANES {
                let robust = svd3(fs[k]);
                check_svd(fs[k], fast[k]);
                let scale = robust.sigma.x;
                worst_sigma = worst_sigma.max((fast[k].sigma - robust.sigma).abs().max_element() / scale);
                if robust.sigma.z > 1e-3 * scale {
                    let r = fast[k].u * fast[k].v.transpose() - robust.u * robust.v.transpose();
                    worst_r = worst_r.max(max_abs(r));
                }
                // A lane's result does not depend on the other lanes of its batch.
                let mut alone_f = [Mat3::IDENTITY; LANES];
                let mut alone_v = [Mat3::IDENTITY; LANES];
                (alone_f[LANES - 1 - k], alone_v[LANES - 1 - k]) = (fs[k], vs[k]);
                assert_eq!(svd3_warm_batch(&alone_f, &alone_v)[LANES - 1 - k], fast[k], "lane {k}");
                vs[k] = fast[k].v;
                // Keep F bounded like the return mapping does.
                fs[k] = fast[k].u
                    * Mat3::from_diagonal(fast[k].sigma.clamp(Vec3::splat(0.5), Vec3::splat(2.0)))
                    * fast[k].v.transpose();
            }
        }
        assert!(worst_sigma < 2e-6, "relative σ difference {worst_sigma}");
        assert!(worst_r < 1e-5, "polar factor difference {worst_r}");
    }

    #[test]
    fn polar_factor_of_a_rotated_stretch_is_the_rotation() {
        let mut rng = SplitMix64::new(9);
        for _ in 0..200 {
            let r = random_rotation(&mut rng);
            let s = Mat3::from_diagonal(Vec3::new(1.02, 0.99, 0.97));
            let q = random_rotation(&mut rng);
            let f = r * q * s * q.transpose();
            let d = svd3(f);
            let err = (d.u * d.v.transpose() - r).to_cols_array().iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(err < 1e-5, "R error {err}");
        }
    }
}
