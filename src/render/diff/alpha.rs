//! The per-pixel alpha of one splat and its derivative, under the two cutoff rules.
//!
//! **Hard** (the reference, [`crate::render::raster`] line for line):
//! `power = −½(A dx² + C dy²) − B dx dy`; skip when `power > 0` or
//! `power < ln(τ/o) − margin` (a conservative pre-test that never changes a decision);
//! `α = min(MAX_ALPHA, o·e^power)`; skip when `α < τ` (τ = [`ALPHA_THRESHOLD`]).
//!
//! **Smooth** (C¹, for finite-difference tests, after Brush's `BackwardSmoothCutoff`):
//! `α = min(MAX_ALPHA, a)·s(a)` with `a = o·e^power` and the smoothstep
//! `s(a) = h²(3 − 2h)`, `h = clamp((a − τ + β)/(2β), 0, 1)`, β = [`SMOOTH_BAND`]: α goes to
//! zero with zero slope at `a = τ − β`, so moving a splat never makes a pixel's alpha jump.
//! The `min` stays (a kink, not a jump; tests keep `a` below it).
//!
//! The derivative returned is `∂α/∂a`; with `∂a/∂o = e^power` and `∂a/∂power = a` the
//! caller chains it to the opacity and the screen-space parameters.

use glam::{Vec2, Vec3};

use crate::render::project::{ALPHA_THRESHOLD, ProjectedGaussian};
use crate::render::raster::{MAX_ALPHA, POWER_SKIP_MARGIN};

/// Half-width of the smooth cutoff's band around [`ALPHA_THRESHOLD`] (Brush uses 1e-3).
pub const SMOOTH_BAND: f32 = 1e-3;

/// Which alpha threshold and extent rules the renderer applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Cutoff {
    /// The reference's rules: hard alpha threshold, 3σ tile squares, early stop at
    /// T < [`crate::render::TRANSMITTANCE_THRESHOLD`]. The forward equals [`crate::render::render`].
    #[default]
    Hard,
    /// C¹ everywhere: smoothstep alpha threshold, no 3σ square (tiles follow the footprint),
    /// no early stop. For finite-difference tests of the gradients.
    Smooth,
}

impl Cutoff {
    /// The smallest raw alpha `o·e^power` that can contribute.
    pub fn min_alpha(self) -> f32 {
        match self {
            Cutoff::Hard => ALPHA_THRESHOLD,
            Cutoff::Smooth => ALPHA_THRESHOLD - SMOOTH_BAND,
        }
    }
}

/// A splat's alpha at one pixel and what its derivatives need.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AlphaHit {
    /// The alpha that is blended.
    pub alpha: f32,
    /// e^power.
    pub gauss: f32,
    /// ∂α/∂a with a = o·e^power (0 where the MAX_ALPHA clamp holds).
    pub dalpha_draw: f32,
    /// Mean minus sample point.
    pub d: Vec2,
}

/// Per-splat constants of [`alpha_at`], computed once per splat.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AlphaSplat {
    pub mean: Vec2,
    pub conic: Vec3,
    pub opacity: f32,
    /// `power` below this is skipped without evaluating exp (hard rule).
    pub skip_below: f32,
}

impl AlphaSplat {
    pub fn new(g: &ProjectedGaussian, cutoff: Cutoff) -> Self {
        let skip_below = match cutoff {
            Cutoff::Hard => (ALPHA_THRESHOLD / g.opacity).ln() - POWER_SKIP_MARGIN,
            Cutoff::Smooth => ((ALPHA_THRESHOLD - SMOOTH_BAND) / g.opacity).ln() - POWER_SKIP_MARGIN,
        };
        Self { mean: g.mean, conic: g.conic, opacity: g.opacity, skip_below }
    }
}

/// The alpha of `s` at sample point `p`, or `None` when the splat is skipped there.
#[inline(always)]
pub(crate) fn alpha_at(s: &AlphaSplat, p: Vec2, cutoff: Cutoff) -> Option<AlphaHit> {
    let d = s.mean - p;
    let power = -0.5 * (s.conic.x * d.x * d.x + s.conic.z * d.y * d.y) - s.conic.y * d.x * d.y;
    if power > 0.0 || power < s.skip_below {
        return None;
    }
    let gauss = power.exp();
    let raw = s.opacity * gauss;
    let clamped = raw > MAX_ALPHA;
    let alpha = raw.min(MAX_ALPHA);
    match cutoff {
        Cutoff::Hard => {
            if alpha < ALPHA_THRESHOLD {
                return None;
            }
            Some(AlphaHit { alpha, gauss, dalpha_draw: if clamped { 0.0 } else { 1.0 }, d })
        }
        Cutoff::Smooth => {
            let lo = ALPHA_THRESHOLD - SMOOTH_BAND;
            if raw <= lo {
                return None;
            }
            let h = ((raw - lo) / (2.0 * SMOOTH_BAND)).min(1.0);
            let step = h * h * (3.0 - 2.0 * h);
            let dstep = if h < 1.0 { 6.0 * h * (1.0 - h) / (2.0 * SMOOTH_BAND) } else { 0.0 };
            let dclamp = if clamped { 0.0 } else { 1.0 };
            Some(AlphaHit { alpha: alpha * step, gauss, dalpha_draw: dclamp * step + alpha * dstep, d })
        }
    }
}
