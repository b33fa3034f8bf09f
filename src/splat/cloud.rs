//! `GaussianCloud`: the scene's Gaussians as a structure of arrays.
//!
//! Parameters are stored *raw*, exactly as INRIA 3DGS trains and writes them — log-scales,
//! opacity logits, SH coefficients and quaternions that need not be unit length — so a PLY
//! round-trips bit-exactly. The activation helpers (`scale`, `opacity`, `rotation`,
//! `color`) apply the reference activations: exp, sigmoid, normalise, and SH + 0.5
//! clamped at 0.

use glam::{Quat, Vec3};

use super::sh::{evaluate_sh, sh_dc_to_rgb, sh_rest_coeffs};

/// Gaussians as a structure of arrays. All vectors have `len()` entries except `sh_rest`,
/// which has `len() * rest_coeffs()` entries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GaussianCloud {
    /// Centres, in the file's world units.
    pub positions: Vec<Vec3>,
    /// Natural-log standard deviations along the local axes (`scale_0..2`).
    pub log_scales: Vec<Vec3>,
    /// Rotations as stored: `rot_0..3` = (w, x, y, z). Not necessarily unit length; use
    /// [`GaussianCloud::rotation`] for the normalised value.
    pub rotations: Vec<Quat>,
    /// Opacity before the sigmoid (`opacity`).
    pub opacity_logits: Vec<f32>,
    /// DC SH coefficient per channel (`f_dc_0..2`).
    pub sh_dc: Vec<Vec3>,
    /// Non-DC SH coefficients: entry `i * rest_coeffs() + k` is coefficient `k + 1` of
    /// Gaussian `i` as an (r, g, b) triple. (INRIA PLY stores them channel-major:
    /// `f_rest[c * rest_coeffs + k]`.)
    pub sh_rest: Vec<Vec3>,
    /// SH degree, 0–3.
    pub sh_degree: u8,
}

/// Numerically stable logistic function.
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// [`logit`] clamps probabilities into `(LOGIT_CLAMP, 1 − LOGIT_CLAMP)`, so 0 and 1 stay finite
/// (±13.8).
pub const LOGIT_CLAMP: f32 = 1e-6;

/// Inverse of [`sigmoid`]; `p` is clamped to [1e-6, 1 − 1e-6] so the result is finite.
pub fn logit(p: f32) -> f32 {
    let p = p.clamp(LOGIT_CLAMP, 1.0 - LOGIT_CLAMP);
    (p / (1.0 - p)).ln()
}

/// Axis-aligned bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Aabb {
    /// Bounds of the finite points; `None` when there are none.
    pub fn from_points<'a>(points: impl IntoIterator<Item = &'a Vec3>) -> Option<Self> {
        let mut it = points.into_iter().filter(|p| p.is_finite());
        let first = *it.next()?;
        let (min, max) = it.fold((first, first), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        Some(Self { min, max })
    }

    /// `max - min`.
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    /// Midpoint.
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }
}

/// Min / mean / max of one scalar quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Smallest finite value.
    pub min: f32,
    /// Mean of the finite values.
    pub mean: f32,
    /// Largest finite value.
    pub max: f32,
}

impl Summary {
    /// Summary of the finite values; `None` when there are none.
    pub fn of(values: impl IntoIterator<Item = f32>) -> Option<Self> {
        let (mut min, mut max, mut sum, mut n) = (f32::INFINITY, f32::NEG_INFINITY, 0.0f64, 0u64);
        for v in values.into_iter().filter(|v| v.is_finite()) {
            min = min.min(v);
            max = max.max(v);
            sum += f64::from(v);
            n += 1;
        }
        (n > 0).then(|| Self { min, mean: (sum / n as f64) as f32, max })
    }
}

/// What `splat-weather info` reports about a cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudStats {
    /// Number of Gaussians.
    pub count: usize,
    /// SH degree.
    pub sh_degree: u8,
    /// Bounds of the centres.
    pub bounds: Option<Aabb>,
    /// sigmoid(opacity).
    pub opacity: Option<Summary>,
    /// exp(log-scale), over all three axes.
    pub scale: Option<Summary>,
    /// |q| as stored.
    pub quat_norm: Option<Summary>,
    /// DC colour 0.5 + C0·f_dc over all channels.
    pub dc_color: Option<Summary>,
    /// Fraction of DC colour channels inside [0, 1].
    pub dc_color_in_unit: f32,
    /// Gaussians with at least one non-finite parameter (including ±∞ opacity logits).
    pub non_finite: usize,
    /// Of those, Gaussians whose only non-finite value is a saturated (±∞) opacity logit.
    pub saturated_opacity: usize,
    /// Gaussians the default load policy rejects: NaN anywhere, ±∞ outside the opacity,
    /// or a zero quaternion (see [`GaussianCloud::is_usable_at`]).
    pub unusable: usize,
    /// Gaussians whose stored quaternion is (near) zero and so has no rotation.
    pub zero_quaternions: usize,
}

/// Sign of each non-DC real SH basis function (degree 1–3, basis order of
/// [`super::sh::sh_basis`]) under (x, y, z) → (x, −y, −z): odd powers of y + z flip.
pub const SH_SIGNS_UNDER_X_FLIP: [f32; 15] =
    [-1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0, 1.0];

/// A stored quaternion with squared norm below this has no usable direction.
pub const ZERO_QUAT_NORM2: f32 = 1e-12;

impl GaussianCloud {
    /// Hash of the content: SH degree, count and every stored parameter's bits, in array
    /// order (FNV-1a 64, [`crate::hash`]). Two clouds hash equal exactly when they hold the
    /// same Gaussians in the same order (up to FNV collisions), whatever file format they
    /// came from.
    pub fn content_hash(&self) -> u64 {
        use crate::hash::{FNV_OFFSET, fnv1a64_update};
        let mut h = fnv1a64_update(FNV_OFFSET, &[self.sh_degree]);
        h = fnv1a64_update(h, &(self.len() as u64).to_le_bytes());
        h = fnv1a64_update(h, bytemuck::cast_slice(&self.positions));
        h = fnv1a64_update(h, bytemuck::cast_slice(&self.log_scales));
        let rotations: Vec<[f32; 4]> = self.rotations.iter().map(|q| q.to_array()).collect();
        h = fnv1a64_update(h, bytemuck::cast_slice(&rotations));
        h = fnv1a64_update(h, bytemuck::cast_slice(&self.opacity_logits));
        h = fnv1a64_update(h, bytemuck::cast_slice(&self.sh_dc));
        fnv1a64_update(h, bytemuck::cast_slice(&self.sh_rest))
    }

    /// An empty cloud of the given SH degree.
    pub fn with_degree(sh_degree: u8) -> Self {
        Self { sh_degree, ..Self::default() }
    }

    /// An empty cloud with room for `n` Gaussians. `n` must come from trusted data (e.g. a
    /// size already checked against the file length), never straight from a header.
    pub fn with_capacity(sh_degree: u8, n: usize) -> Self {
        let rest = sh_rest_coeffs(sh_degree);
        Self {
            positions: Vec::with_capacity(n),
            log_scales: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            opacity_logits: Vec::with_capacity(n),
            sh_dc: Vec::with_capacity(n),
            sh_rest: Vec::with_capacity(n * rest),
            sh_degree,
        }
    }

    /// Heap bytes of `n` Gaussians of `sh_degree`: 56 per Gaussian (position, log-scale,
    /// rotation, opacity, DC colour) plus 12 per rest coefficient (45 floats at degree 3).
    pub fn bytes_for(sh_degree: u8, n: usize) -> u64 {
        let per = 3 * 4 + 3 * 4 + 4 * 4 + 4 + 3 * 4 + 12 * sh_rest_coeffs(sh_degree) as u64;
        (n as u64).saturating_mul(per)
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// True when there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Non-DC SH coefficients per channel: (deg+1)² − 1.
    pub fn rest_coeffs(&self) -> usize {
        sh_rest_coeffs(self.sh_degree)
    }

    /// Appends one Gaussian. `rest` must hold `rest_coeffs()` triples.
    pub fn push(
        &mut self,
        position: Vec3,
        log_scale: Vec3,
        rotation: Quat,
        opacity_logit: f32,
        dc: Vec3,
        rest: &[Vec3],
    ) {
        debug_assert_eq!(rest.len(), self.rest_coeffs());
        self.positions.push(position);
        self.log_scales.push(log_scale);
        self.rotations.push(rotation);
        self.opacity_logits.push(opacity_logit);
        self.sh_dc.push(dc);
        self.sh_rest.extend_from_slice(rest);
    }

    /// Appends the Gaussians of `src` after this cloud's. `src` has at most this cloud's SH
    /// degree; its missing higher coefficients are zero.
    pub fn append(&mut self, src: &GaussianCloud) {
        let (dk, sk) = (self.rest_coeffs(), src.rest_coeffs());
        debug_assert!(sk <= dk, "append: source SH degree above the destination's");
        self.positions.extend_from_slice(&src.positions);
        self.log_scales.extend_from_slice(&src.log_scales);
        self.rotations.extend_from_slice(&src.rotations);
        self.opacity_logits.extend_from_slice(&src.opacity_logits);
        self.sh_dc.extend_from_slice(&src.sh_dc);
        if sk == dk {
            self.sh_rest.extend_from_slice(&src.sh_rest);
            return;
        }
        self.sh_rest.reserve(src.len() * dk);
        for i in 0..src.len() {
            let own = &src.sh_rest[i * sk..(i + 1) * sk];
            self.sh_rest.extend(own.iter().take(dk).copied());
            self.sh_rest.extend(std::iter::repeat_n(Vec3::ZERO, dk.saturating_sub(sk)));
        }
    }

    /// Checks that every array has the length the Gaussian count implies.
    pub fn is_consistent(&self) -> bool {
        let n = self.len();
        self.sh_degree <= 3
            && self.log_scales.len() == n
            && self.rotations.len() == n
            && self.opacity_logits.len() == n
            && self.sh_dc.len() == n
            && self.sh_rest.len() == n * self.rest_coeffs()
    }

    /// Activated scale (standard deviations along the local axes).
    pub fn scale(&self, i: usize) -> Vec3 {
        self.log_scales[i].exp()
    }

    /// Activated opacity in (0, 1).
    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// Unit rotation (identity for a zero quaternion).
    pub fn rotation(&self, i: usize) -> Quat {
        let q = self.rotations[i];
        if q.length_squared() < ZERO_QUAT_NORM2 { Quat::IDENTITY } else { q.normalize() }
    }

    /// The rest coefficients of Gaussian `i`.
    pub fn rest(&self, i: usize) -> &[Vec3] {
        let k = self.rest_coeffs();
        &self.sh_rest[i * k..(i + 1) * k]
    }

    /// View-dependent colour seen from `camera_center`.
    pub fn color(&self, i: usize, camera_center: Vec3) -> Vec3 {
        evaluate_sh(self.sh_degree, self.sh_dc[i], self.rest(i), self.positions[i] - camera_center)
    }

    /// DC-only colour (0.5 + C0·dc), unclamped.
    pub fn base_color(&self, i: usize) -> Vec3 {
        sh_dc_to_rgb(self.sh_dc[i])
    }

    /// World-space covariance Σ = R S Sᵀ Rᵀ.
    pub fn covariance(&self, i: usize) -> glam::Mat3 {
        let r = glam::Mat3::from_quat(self.rotation(i));
        let s = glam::Mat3::from_diagonal(self.scale(i));
        let l = r * s;
        l * l.transpose()
    }

    /// True when every parameter of Gaussian `i` is finite.
    pub fn is_finite_at(&self, i: usize) -> bool {
        self.positions[i].is_finite()
            && self.log_scales[i].is_finite()
            && self.rotations[i].is_finite()
            && self.opacity_logits[i].is_finite()
            && self.sh_dc[i].is_finite()
            && self.rest(i).iter().all(|c| c.is_finite())
    }

    /// True when Gaussian `i` can be rendered and simulated: every parameter finite except
    /// that the opacity logit may be ±∞ (a saturated opacity of exactly 1 or 0, which
    /// trained files do contain — fox.ply has 37 `+inf` logits), and the quaternion is not
    /// zero.
    pub fn is_usable_at(&self, i: usize) -> bool {
        let o = self.opacity_logits[i];
        let opacity_ok = o.is_finite() || o.is_infinite();
        opacity_ok
            && self.positions[i].is_finite()
            && self.log_scales[i].is_finite()
            && self.rotations[i].is_finite()
            && self.sh_dc[i].is_finite()
            && self.rest(i).iter().all(|c| c.is_finite())
            && !self.has_zero_quaternion(i)
    }

    /// True when the stored quaternion of Gaussian `i` is (near) zero.
    pub fn has_zero_quaternion(&self, i: usize) -> bool {
        self.rotations[i].length_squared() < ZERO_QUAT_NORM2
    }

    /// Keeps the Gaussians for which `keep(i)` is true, preserving order.
    pub fn retain_indices(&mut self, keep: impl Fn(usize) -> bool) {
        let k = self.rest_coeffs();
        let mask: Vec<bool> = (0..self.len()).map(keep).collect();
        let mut it = mask.iter();
        self.positions.retain(|_| *it.next().unwrap_or(&false));
        let mut it = mask.iter();
        self.log_scales.retain(|_| *it.next().unwrap_or(&false));
        let mut it = mask.iter();
        self.rotations.retain(|_| *it.next().unwrap_or(&false));
        let mut it = mask.iter();
        self.opacity_logits.retain(|_| *it.next().unwrap_or(&false));
        let mut it = mask.iter();
        self.sh_dc.retain(|_| *it.next().unwrap_or(&false));
        if k > 0 {
            let mut j = 0usize;
            self.sh_rest.retain(|_| {
                let keep = mask.get(j / k).copied().unwrap_or(false);
                j += 1;
                keep
            });
        }
    }

    /// Rotates the whole cloud by 180° about the x axis, (x, y, z) → (x, −y, −z): the
    /// change between right-up-back (OpenGL, SPZ) and right-down-front (COLMAP, INRIA PLY)
    /// axes. Positions and rotations are conjugated, and each SH coefficient is multiplied
    /// by the sign its basis function takes under the flip ([`SH_SIGNS_UNDER_X_FLIP`]), so
    /// the view-dependent colour is preserved. The map is its own inverse.
    pub fn rotate_180_about_x(&mut self) {
        for p in &mut self.positions {
            *p = Vec3::new(p.x, -p.y, -p.z);
        }
        for q in &mut self.rotations {
            // q' = r q r⁻¹ with r = (0, 1, 0, 0) leaves w and x and negates y and z.
            *q = Quat::from_xyzw(q.x, -q.y, -q.z, q.w);
        }
        let k = self.rest_coeffs();
        if k > 0 {
            for (j, c) in self.sh_rest.iter_mut().enumerate() {
                *c *= SH_SIGNS_UNDER_X_FLIP[j % k];
            }
        }
    }

    /// Bounds of the finite centres.
    pub fn bounds(&self) -> Option<Aabb> {
        Aabb::from_points(&self.positions)
    }

    /// Robust framing of the cloud: the per-axis median of the finite centres and the median
    /// distance of those centres from it (insensitive to a few far floaters, unlike the
    /// bounds). `None` without a finite centre.
    pub fn median_center_and_distance(&self) -> Option<(Vec3, f32)> {
        let finite: Vec<Vec3> = self.positions.iter().copied().filter(|p| p.is_finite()).collect();
        if finite.is_empty() {
            return None;
        }
        let median = |mut v: Vec<f32>| {
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        };
        let center = Vec3::new(
            median(finite.iter().map(|q| q.x).collect()),
            median(finite.iter().map(|q| q.y).collect()),
            median(finite.iter().map(|q| q.z).collect()),
        );
        Some((center, median(finite.iter().map(|q| q.distance(center)).collect())))
    }

    /// The statistics `splat-weather info` prints.
    pub fn stats(&self) -> CloudStats {
        let n = self.len();
        let dc = Summary::of(self.sh_dc.iter().flat_map(|d| sh_dc_to_rgb(*d).to_array()));
        let in_unit =
            self.sh_dc.iter().flat_map(|d| sh_dc_to_rgb(*d).to_array()).filter(|c| (0.0..=1.0).contains(c)).count();
        CloudStats {
            count: n,
            sh_degree: self.sh_degree,
            bounds: self.bounds(),
            opacity: Summary::of(self.opacity_logits.iter().map(|&o| sigmoid(o))),
            scale: Summary::of(self.log_scales.iter().flat_map(|s| s.exp().to_array())),
            quat_norm: Summary::of(self.rotations.iter().map(|q| q.length())),
            dc_color: dc,
            dc_color_in_unit: if n == 0 { 0.0 } else { in_unit as f32 / (3 * n) as f32 },
            non_finite: (0..n).filter(|&i| !self.is_finite_at(i)).count(),
            saturated_opacity: (0..n)
                .filter(|&i| self.opacity_logits[i].is_infinite() && self.is_usable_at(i) && !self.is_finite_at(i))
                .count(),
            unusable: (0..n).filter(|&i| !self.is_usable_at(i)).count(),
            zero_quaternions: (0..n).filter(|&i| self.has_zero_quaternion(i)).count(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_framing_ignores_floaters_and_non_finite_centres() {
        let mut c = GaussianCloud::with_degree(0);
        assert_eq!(c.median_center_and_distance(), None);
        for x in [-1.0, 1.0, 3.0] {
            c.push(Vec3::new(x, 2.0, 0.0), Vec3::ZERO, Quat::IDENTITY, 0.0, Vec3::ZERO, &[]);
        }
        c.push(Vec3::splat(1.0e6), Vec3::ZERO, Quat::IDENTITY, 0.0, Vec3::ZERO, &[]);
        c.push(Vec3::splat(f32::NAN), Vec3::ZERO, Quat::IDENTITY, 0.0, Vec3::ZERO, &[]);
        // Finite x: -1, 1, 3, 1e6 → median (upper) 3; y: 2, 2, 2, 1e6 → 2; z: 0, 0, 0, 1e6 → 0.
        let (center, dist) = c.median_center_and_distance().expect("finite centres");
        assert_eq!(center, Vec3::new(3.0, 2.0, 0.0));
        // Distances 4, 2, 0, huge → upper median 4.
        assert_eq!(dist, 4.0);
    }

    fn two() -> GaussianCloud {
        let mut c = GaussianCloud::with_degree(1);
        let rest = [Vec3::splat(0.1); 3];
        c.push(Vec3::ZERO, Vec3::splat(-2.0), Quat::from_xyzw(0.0, 0.0, 0.0, 2.0), 0.0, Vec3::ZERO, &rest);
        c.push(Vec3::ONE, Vec3::ZERO, Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), f32::NAN, Vec3::ONE, &[Vec3::splat(0.2); 3]);
        c
    }

    #[test]
    fn activations_follow_the_reference() {
        let c = two();
        assert!((c.opacity(0) - 0.5).abs() < 1e-7);
        assert!((c.scale(0).x - (-2.0f32).exp()).abs() < 1e-7);
        assert_eq!(c.rotation(0), Quat::IDENTITY);
        assert_eq!(c.rotation(1), Quat::IDENTITY, "zero quaternion maps to identity");
        assert!((sigmoid(logit(0.3)) - 0.3).abs() < 1e-6);
        assert!(sigmoid(-100.0) >= 0.0 && sigmoid(100.0) <= 1.0);
    }

    #[test]
    fn stats_count_bad_gaussians_and_retain_keeps_rest_coefficients_aligned() {
        let mut c = two();
        let s = c.stats();
        assert_eq!((s.count, s.non_finite, s.zero_quaternions), (2, 1, 1));
        c.retain_indices(|i| i == 1);
        assert!(c.is_consistent());
        assert_eq!(c.positions, vec![Vec3::ONE]);
        assert_eq!(c.rest(0), &[Vec3::splat(0.2); 3]);
    }

    #[test]
    fn flipping_axes_preserves_view_dependent_colour_and_covariance() {
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut c = GaussianCloud::with_degree(3);
        for _ in 0..20 {
            let v = |r: &mut crate::rng::SplitMix64| Vec3::new(r.normal_f32(), r.normal_f32(), r.normal_f32());
            let rest: Vec<Vec3> = (0..15).map(|_| v(&mut rng) * 0.2).collect();
            let q = Quat::from_xyzw(rng.normal_f32(), rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
            c.push(v(&mut rng), v(&mut rng) * 0.3 - Vec3::splat(2.0), q, 0.3, v(&mut rng), &rest);
        }
        let mut f = c.clone();
        f.rotate_180_about_x();
        let flip = |p: Vec3| Vec3::new(p.x, -p.y, -p.z);
        let m = glam::Mat3::from_diagonal(Vec3::new(1.0, -1.0, -1.0));
        for i in 0..c.len() {
            for cam in [Vec3::new(3.0, 1.0, -2.0), Vec3::new(-1.0, 4.0, 0.5)] {
                let d = (c.color(i, cam) - f.color(i, flip(cam))).abs().max_element();
                assert!(d < 1e-5, "colour changed by {d}");
            }
            let want = m * c.covariance(i) * m;
            assert!((f.covariance(i) - want).abs().to_cols_array().iter().all(|e| *e < 1e-5));
        }
        f.rotate_180_about_x();
        assert_eq!(f, c, "the flip is an involution");
    }

    #[test]
    fn covariance_of_a_rotated_gaussian_is_r_s2_rt() {
        let mut c = GaussianCloud::with_degree(0);
        let q = Quat::from_rotation_z(0.7);
        c.push(Vec3::ZERO, Vec3::new(0.0, (0.5f32).ln(), (0.1f32).ln()), q, 0.0, Vec3::ZERO, &[]);
        let cov = c.covariance(0);
        let ax = q * Vec3::X;
        // Along the rotated x axis the variance is 1; along the rotated y axis 0.25.
        assert!((ax.dot(cov * ax) - 1.0).abs() < 1e-5);
        let ay = q * Vec3::Y;
        assert!((ay.dot(cov * ay) - 0.25).abs() < 1e-5);
    }

    #[test]
    fn content_hash_changes_with_any_parameter() {
        let mut c = GaussianCloud::with_degree(1);
        let rest = [glam::Vec3::ZERO; 3];
        c.push(glam::Vec3::ONE, glam::Vec3::ZERO, glam::Quat::IDENTITY, 0.5, glam::Vec3::ZERO, &rest);
        let h = c.content_hash();
        assert_eq!(h, c.clone().content_hash());
        let mut d = c.clone();
        d.sh_rest[2].y = 1e-6;
        assert_ne!(h, d.content_hash());
        let mut e = c.clone();
        e.opacity_logits[0] = 0.25;
        assert_ne!(h, e.content_hash());
    }
}
