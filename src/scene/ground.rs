//! The ground plane of a captured scene: seeded RANSAC, a least-squares refit, and the sign
//! of "up" resolved.
//!
//! After the reference's `prepare_scene.py` (let_it_snow_code.md §3), which fits a plane with
//! Open3D's `segment_plane` to the lowest 30 % of the Gaussians along the file's y. Here:
//!
//! 1. **Candidates.** The lowest [`DEFAULT_LOWEST_FRACTION`] of the finite points along a
//!    provisional up axis. With an explicit `--up` ([`GroundOptions::up`]) that axis is used.
//!    Without one the axis is the file's y, as in the reference, but its sign is not known
//!    (INRIA/COLMAP captures are often y-down), so both ends, +y and −y, are fitted and the
//!    plane with more inliers wins (ties: +y, the reference's choice).
//! 2. **RANSAC.** [`DEFAULT_ITERATIONS`] hypotheses through three candidates drawn by a seeded
//!    [`SplitMix64`] (the same seed gives the same plane, independent of the thread count:
//!    the triples are drawn sequentially and only the scoring is parallel). The inlier
//!    threshold is [`DEFAULT_THRESHOLD_FRACTION`] × the **scene size**, which is the longest
//!    side of the robust bounds (the 1st–99th percentile box of all finite points). The
//!    longest side, not the diagonal, because [`super::frame::SimFrame`] normalises by the
//!    longest side too: the threshold is then a fixed fraction of the simulation box, 0.02,
//!    a little more than one 64³ grid cell (0.0156). The reference's threshold is an
//!    absolute 0.02 scene units, which only suits scenes of a few units.
//! 3. **Refit.** The plane through the inliers' centroid whose normal is the covariance's
//!    smallest eigenvector (total least squares, via [`svd3`]), then the inliers are
//!    recounted against the refitted plane.
//! 4. **Up.** The normal is oriented to point up: along the explicit override when given,
//!    else toward the majority of the camera centres when given, else toward the bulk of the
//!    scene (the median signed distance of all points is positive). The reference leaves the
//!    sign to chance (it maps the fitted normal to −y while the solver treats +y as up).
//!
//! Degenerate inputs — fewer than three finite points, all points on one line, or no
//! non-degenerate triple among the candidates — are errors ([`SceneError`]).

use std::fmt;
use std::str::FromStr;

use glam::{DVec3, Mat3, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::rng::SplitMix64;
use crate::svd::svd3;

/// Default RANSAC seed (the ASCII bytes of "ground"): fixed so every run on the same scene
/// finds the same plane.
pub const DEFAULT_GROUND_SEED: u64 = 0x6772_6f75_6e64;
/// RANSAC hypotheses (the reference's `num_iterations = 2000`). With 30 % inliers a single
/// triple is all-inlier with probability 0.027, so 2,000 draws miss every time with
/// probability (1 − 0.027)^2000 ≈ 1e-24.
pub const DEFAULT_ITERATIONS: u32 = 2_000;
/// Fraction of the points, lowest along the provisional up axis, that may be ground (the
/// reference's `percentile(y, 30)`).
pub const DEFAULT_LOWEST_FRACTION: f32 = 0.30;
/// Inlier threshold as a fraction of the scene size (the reference's `distance_threshold`
/// 0.02, made relative; see the module notes).
pub const DEFAULT_THRESHOLD_FRACTION: f32 = 0.02;
/// Percentile trimmed from each end of each axis for the robust bounds: splat scenes carry
/// floaters far outside the scene, and 1 % of them must not set its size.
const ROBUST_QUANTILE: f32 = 0.01;
/// Points scored per RANSAC hypothesis at most. Above this the candidates are subsampled at
/// a fixed stride for scoring only (the refit uses all of them): the inlier fraction of
/// 65,536 samples has a standard error below 0.2 %, far less than the gap between the ground
/// and any other plane, and the cost stays ~0.1 s for any scene size.
const MAX_SCORED_POINTS: usize = 65_536;
/// A triple whose cross product is below this fraction of size² spans no plane: it is
/// collinear to within f32 rounding (ε ≈ 1.2e-7, times a few operations).
const DEGENERATE_TRIPLE: f32 = 1e-6;
/// The cloud is collinear when its covariance's middle eigenvalue is below this fraction of
/// the largest (f64 rounding of centred f32 data sits near 1e-14).
const COLLINEAR_RATIO: f32 = 1e-10;

/// Why a scene frame (ground plane or simulation frame) cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// Fewer finite points than a plane needs.
    #[error("ground plane: {found} finite points, at least {needed} are needed")]
    TooFewPoints {
        /// Finite points given.
        found: usize,
        /// Points needed.
        needed: usize,
    },
    /// Every point lies on one line (or one point), so no plane is defined.
    #[error("ground plane: all {count} points are collinear; no plane is defined")]
    Collinear {
        /// Finite points given.
        count: usize,
    },
    /// RANSAC found no non-degenerate plane among the candidates.
    #[error("ground plane: no plane found among {candidates} candidates in {iterations} RANSAC iterations")]
    NoPlane {
        /// Candidate points (the lowest fraction).
        candidates: usize,
        /// Hypotheses tried.
        iterations: u32,
    },
    /// An option is out of range.
    #[error("scene frame: option `{field}` = {value} is invalid; expected {expected}")]
    InvalidOption {
        /// The option's name.
        field: &'static str,
        /// Its value, as text.
        value: String,
        /// The allowed range.
        expected: &'static str,
    },
    /// An `--up` value that names no axis.
    #[error("unknown up axis `{value}`; expected one of +x, -x, +y, -y, +z, -z")]
    UnknownUpAxis {
        /// The text given.
        value: String,
    },
    /// No finite point lies inside the region the simulation frame is fitted to.
    #[error("simulation frame: none of the {total} points lies inside the chosen region")]
    EmptyRegion {
        /// Points given.
        total: usize,
    },
    /// The simulation frame would be singular or non-finite.
    #[error("simulation frame: {field} = {value} is not a valid transform ({expected})")]
    InvalidFrame {
        /// The offending number.
        field: &'static str,
        /// Its value, as text.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
}

/// A signed coordinate axis, the value of `--up`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum UpAxis {
    /// +x
    PosX,
    /// −x
    NegX,
    /// +y (the reference's convention)
    PosY,
    /// −y (common for COLMAP/INRIA captures)
    NegY,
    /// +z (common for CAD and robotics exports)
    PosZ,
    /// −z
    NegZ,
}

impl UpAxis {
    /// The unit vector of the axis.
    pub fn vector(self) -> Vec3 {
        match self {
            Self::PosX => Vec3::X,
            Self::NegX => Vec3::NEG_X,
            Self::PosY => Vec3::Y,
            Self::NegY => Vec3::NEG_Y,
            Self::PosZ => Vec3::Z,
            Self::NegZ => Vec3::NEG_Z,
        }
    }
}

impl fmt::Display for UpAxis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::PosX => "+x",
            Self::NegX => "-x",
            Self::PosY => "+y",
            Self::NegY => "-y",
            Self::PosZ => "+z",
            Self::NegZ => "-z",
        })
    }
}

impl FromStr for UpAxis {
    type Err = SceneError;

    /// Parses `+y`, `-y`, `y` (= `+y`), … in any case.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s.trim().to_ascii_lowercase().as_str() {
            "+x" | "x" => Self::PosX,
            "-x" => Self::NegX,
            "+y" | "y" => Self::PosY,
            "-y" => Self::NegY,
            "+z" | "z" => Self::PosZ,
            "-z" => Self::NegZ,
            _ => return Err(SceneError::UnknownUpAxis { value: s.to_owned() }),
        })
    }
}

/// How to fit the ground plane.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundOptions {
    /// Explicit up axis (`--up`): picks the candidate end and wins the sign resolution.
    pub up: Option<UpAxis>,
    /// Camera centres in scene space; when given (and no `up`), the normal points toward
    /// most of them.
    pub camera_centers: Vec<Vec3>,
    /// RANSAC seed.
    pub seed: u64,
    /// RANSAC hypotheses.
    pub iterations: u32,
    /// Fraction of the points, lowest along the provisional up axis, that are candidates.
    pub lowest_fraction: f32,
    /// Inlier threshold as a fraction of the scene size.
    pub threshold_fraction: f32,
}

impl Default for GroundOptions {
    fn default() -> Self {
        Self {
            up: None,
            camera_centers: Vec::new(),
            seed: DEFAULT_GROUND_SEED,
            iterations: DEFAULT_ITERATIONS,
            lowest_fraction: DEFAULT_LOWEST_FRACTION,
            threshold_fraction: DEFAULT_THRESHOLD_FRACTION,
        }
    }
}

/// What decided the sign of the ground normal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum UpSource {
    /// The explicit `--up` axis.
    Override,
    /// The majority of the camera centres.
    Cameras,
    /// The bulk of the scene (most points off the plane are above it).
    Bulk,
}

/// A fitted ground plane: `normal · p = offset()`, with `normal` pointing up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundPlane {
    /// Unit normal, pointing up (scene space).
    pub normal: Vec3,
    /// A point on the plane: the centroid of the inliers (scene space).
    pub point: Vec3,
    /// Candidates within `threshold` of the refitted plane.
    pub inliers: usize,
    /// Candidate points (the lowest fraction of the finite points).
    pub candidates: usize,
    /// Inlier distance threshold, scene units.
    pub threshold: f32,
    /// Scene size: longest side of the robust (1–99 %) bounds, scene units.
    pub scene_size: f32,
    /// What decided the sign of `normal`.
    pub up_source: UpSource,
}

impl GroundPlane {
    /// The plane's offset `d` in `normal · p = d`.
    pub fn offset(&self) -> f32 {
        self.normal.dot(self.point)
    }

    /// Signed height of `p` above the plane, scene units.
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.normal.dot(p - self.point)
    }

    /// The foot of `p` on the plane.
    pub fn project(&self, p: Vec3) -> Vec3 {
        p - self.signed_distance(p) * self.normal
    }

    /// Fraction of the candidates that are inliers.
    pub fn inlier_fraction(&self) -> f32 {
        if self.candidates == 0 { 0.0 } else { self.inliers as f32 / self.candidates as f32 }
    }
}

impl fmt::Display for GroundPlane {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.normal;
        write!(
            f,
            "normal ({:.4}, {:.4}, {:.4}), offset {:.4}, inliers {}/{} ({:.1} %), threshold {:.4} of size {:.4}, up from {:?}",
            n.x,
            n.y,
            n.z,
            self.offset(),
            self.inliers,
            self.candidates,
            100.0 * self.inlier_fraction(),
            self.threshold,
            self.scene_size,
            self.up_source
        )
    }
}

/// A plane hypothesis: unit normal (unoriented), a point on it, and its inlier count.
#[derive(Debug, Clone, Copy)]
struct Fit {
    normal: Vec3,
    point: Vec3,
    inliers: usize,
}

/// Fits the ground plane of `points` (scene space); see the module notes.
pub fn fit_ground_plane(points: &[Vec3], opts: &GroundOptions) -> Result<GroundPlane, SceneError> {
    validate_options(opts)?;
    let finite: Vec<Vec3> = points.iter().copied().filter(|p| p.is_finite()).collect();
    if finite.len() < 3 {
        return Err(SceneError::TooFewPoints { found: finite.len(), needed: 3 });
    }
    check_not_collinear(&finite)?;
    let scene_size = robust_size(&finite);
    let threshold = opts.threshold_fraction * scene_size;
    let ends: Vec<Vec3> = match opts.up {
        Some(up) => vec![up.vector()],
        None => vec![Vec3::Y, Vec3::NEG_Y],
    };
    let mut best: Option<(Fit, usize)> = None;
    for up in ends {
        let candidates = lowest_slab(&finite, up, opts.lowest_fraction);
        let fit = ransac(&candidates, threshold, scene_size, opts)?;
        let fit = refit(&candidates, fit, threshold);
        if best.is_none_or(|(b, _)| fit.inliers > b.inliers) {
            best = Some((fit, candidates.len()));
        }
    }
    let Some((fit, candidates)) = best else { return Err(SceneError::NoPlane { candidates: 0, iterations: 0 }) };
    let (normal, up_source) = orient_up(fit.normal, fit.point, &finite, threshold, opts);
    Ok(GroundPlane { normal, point: fit.point, inliers: fit.inliers, candidates, threshold, scene_size, up_source })
}

fn validate_options(opts: &GroundOptions) -> Result<(), SceneError> {
    let fraction = |field, v: f32| {
        if v > 0.0 && v <= 1.0 {
            Ok(())
        } else {
            Err(SceneError::InvalidOption { field, value: v.to_string(), expected: "a fraction in (0, 1]" })
        }
    };
    fraction("lowest_fraction", opts.lowest_fraction)?;
    fraction("threshold_fraction", opts.threshold_fraction)?;
    if opts.iterations == 0 {
        return Err(SceneError::InvalidOption { field: "iterations", value: "0".into(), expected: "at least 1" });
    }
    Ok(())
}

/// Mean and covariance of points, accumulated in f64 about a first-point shift.
pub(crate) fn mean_and_covariance(points: &[Vec3]) -> (Vec3, Mat3) {
    let shift = points.first().copied().unwrap_or(Vec3::ZERO).as_dvec3();
    let n = points.len().max(1) as f64;
    let mean = points.iter().map(|p| p.as_dvec3() - shift).fold(DVec3::ZERO, |a, b| a + b) / n;
    let mut c = [[0.0f64; 3]; 3];
    for p in points {
        let d = p.as_dvec3() - shift - mean;
        for (i, row) in c.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += d[i] * d[j];
            }
        }
    }
    let cols = [0, 1, 2].map(|j| Vec3::new((c[0][j] / n) as f32, (c[1][j] / n) as f32, (c[2][j] / n) as f32));
    ((mean + shift).as_vec3(), Mat3::from_cols(cols[0], cols[1], cols[2]))
}

fn check_not_collinear(points: &[Vec3]) -> Result<(), SceneError> {
    let (_, cov) = mean_and_covariance(points);
    let sigma = svd3(cov).sigma;
    if sigma.y.is_nan() || sigma.y <= COLLINEAR_RATIO * sigma.x {
        return Err(SceneError::Collinear { count: points.len() });
    }
    Ok(())
}

/// The `q`-quantile of `values` (reorders them).
fn quantile(values: &mut [f32], q: f32) -> f32 {
    let k = ((values.len() - 1) as f32 * q).round() as usize;
    *values.select_nth_unstable_by(k.min(values.len() - 1), f32::total_cmp).1
}

/// Longest side of the 1–99 % percentile box of `points` (non-empty, finite).
fn robust_size(points: &[Vec3]) -> f32 {
    let mut side = 0.0f32;
    for axis in 0..3 {
        let mut v: Vec<f32> = points.iter().map(|p| p[axis]).collect();
        let lo = quantile(&mut v, ROBUST_QUANTILE);
        let hi = quantile(&mut v, 1.0 - ROBUST_QUANTILE);
        side = side.max(hi - lo);
    }
    if side > 0.0 {
        side
    } else {
        // Fewer than ~1 % of the points differ from the rest: fall back to the exact bounds.
        let (lo, hi) = points.iter().fold((points[0], points[0]), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        (hi - lo).max_element()
    }
}

/// The points whose height along `up` is at most the `fraction` quantile.
fn lowest_slab(points: &[Vec3], up: Vec3, fraction: f32) -> Vec<Vec3> {
    let mut heights: Vec<f32> = points.iter().map(|p| p.dot(up)).collect();
    let cut = quantile(&mut heights, fraction);
    points.iter().copied().filter(|p| p.dot(up) <= cut).collect()
}

/// Seeded RANSAC: the best plane through three candidates.
fn ransac(candidates: &[Vec3], threshold: f32, size: f32, opts: &GroundOptions) -> Result<Fit, SceneError> {
    let no_plane = || SceneError::NoPlane { candidates: candidates.len(), iterations: opts.iterations };
    if candidates.len() < 3 {
        return Err(no_plane());
    }
    let stride = candidates.len().div_ceil(MAX_SCORED_POINTS);
    let scored: Vec<Vec3> = candidates.iter().step_by(stride).copied().collect();
    let n = u32::try_from(candidates.len()).unwrap_or(u32::MAX);
    let mut rng = SplitMix64::new(opts.seed);
    let triples: Vec<[u32; 3]> = (0..opts.iterations).map(|_| [rng.below(n), rng.below(n), rng.below(n)]).collect();
    let min_area = DEGENERATE_TRIPLE * size * size;
    let best = triples
        .par_iter()
        .enumerate()
        .filter_map(|(i, t)| {
            let [a, b, c] = t.map(|k| candidates[k as usize]);
            let cross = (b - a).cross(c - a);
            let len = cross.length();
            (len > min_area).then(|| {
                let normal = cross / len;
                (count_inliers(&scored, normal, a, threshold), i, normal, a)
            })
        })
        .max_by(|x, y| x.0.cmp(&y.0).then(y.1.cmp(&x.1)));
    let (inliers, _, normal, point) = best.ok_or_else(no_plane)?;
    Ok(Fit { normal, point, inliers })
}

fn count_inliers(points: &[Vec3], normal: Vec3, point: Vec3, threshold: f32) -> usize {
    points.iter().filter(|p| normal.dot(**p - point).abs() <= threshold).count()
}

/// Total-least-squares refit of the hypothesis' inliers, then the inliers recounted.
fn refit(candidates: &[Vec3], fit: Fit, threshold: f32) -> Fit {
    let inliers: Vec<Vec3> =
        candidates.iter().copied().filter(|p| fit.normal.dot(*p - fit.point).abs() <= threshold).collect();
    if inliers.len() < 3 {
        return fit;
    }
    let (centroid, cov) = mean_and_covariance(&inliers);
    let normal = svd3(cov).v.z_axis.normalize_or_zero();
    if normal == Vec3::ZERO || !normal.is_finite() {
        return fit;
    }
    let count = count_inliers(candidates, normal, centroid, threshold);
    Fit { normal, point: centroid, inliers: count }
}

/// Orients `normal` up: the override, else the cameras' majority, else the majority of the
/// off-plane points (a tie keeps the fitted sign).
fn orient_up(normal: Vec3, point: Vec3, points: &[Vec3], threshold: f32, opts: &GroundOptions) -> (Vec3, UpSource) {
    let flip_if = |negative: bool| if negative { -normal } else { normal };
    if let Some(up) = opts.up {
        return (flip_if(normal.dot(up.vector()) < 0.0), UpSource::Override);
    }
    let votes: i64 = opts
        .camera_centers
        .iter()
        .filter(|c| c.is_finite())
        .map(|c| normal.dot(*c - point))
        .map(|d| {
            if d > 0.0 {
                1
            } else if d < 0.0 {
                -1
            } else {
                0
            }
        })
        .sum();
    if votes != 0 {
        return (flip_if(votes < 0), UpSource::Cameras);
    }
    let off_plane_votes: i64 = points
        .iter()
        .map(|p| normal.dot(*p - point))
        .filter(|d| d.abs() > threshold)
        .map(|d| if d > 0.0 { 1 } else { -1 })
        .sum();
    (flip_if(off_plane_votes < 0), UpSource::Bulk)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_axis_parses_signed_and_bare_names() {
        assert_eq!("+y".parse::<UpAxis>().ok(), Some(UpAxis::PosY));
        assert_eq!("-Z".parse::<UpAxis>().ok(), Some(UpAxis::NegZ));
        assert_eq!("x".parse::<UpAxis>().ok(), Some(UpAxis::PosX));
        assert!(matches!("up".parse::<UpAxis>(), Err(SceneError::UnknownUpAxis { .. })));
        for axis in [UpAxis::PosX, UpAxis::NegX, UpAxis::PosY, UpAxis::NegY, UpAxis::PosZ, UpAxis::NegZ] {
            assert_eq!(axis.to_string().parse::<UpAxis>().ok(), Some(axis));
        }
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let opts = GroundOptions::default();
        let two = [Vec3::ZERO, Vec3::X];
        assert!(matches!(fit_ground_plane(&two, &opts), Err(SceneError::TooFewPoints { found: 2, .. })));
        let nan = [Vec3::ZERO, Vec3::X, Vec3::splat(f32::NAN)];
        assert!(matches!(fit_ground_plane(&nan, &opts), Err(SceneError::TooFewPoints { found: 2, .. })));
        let line: Vec<Vec3> = (0..100).map(|i| Vec3::new(1.0, 2.0, 3.0) * i as f32).collect();
        assert!(matches!(fit_ground_plane(&line, &opts), Err(SceneError::Collinear { count: 100 })));
        let bad = GroundOptions { lowest_fraction: 0.0, ..GroundOptions::default() };
        assert!(matches!(fit_ground_plane(&line, &bad), Err(SceneError::InvalidOption { .. })));
    }

    #[test]
    fn flat_square_gives_its_plane_with_up_from_the_bulk() {
        let mut pts: Vec<Vec3> = (0..400).map(|i| Vec3::new((i % 20) as f32, 0.0, (i / 20) as f32)).collect();
        pts.extend((0..400).map(|i| Vec3::new((i % 20) as f32, 1.0 + (i / 20) as f32, 3.0)));
        let plane = fit_ground_plane(&pts, &GroundOptions::default()).unwrap();
        assert!(plane.normal.dot(Vec3::Y) > 0.9999, "{plane}");
        assert!(plane.offset().abs() < 1e-4, "{plane}");
        assert_eq!(plane.up_source, UpSource::Bulk);
    }
}
