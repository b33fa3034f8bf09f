//! A set of projected splats in front-to-back order with their tile bins: one for the
//! scene (once per camera) and one for the weather (once per frame).
//!
//! The reference renders one cloud sorted by (depth, index). Splitting it into the scene
//! (indices first) and the weather (indices after) and binning each alone changes nothing:
//! a splat's tiles depend on the splat only, and a per-tile merge by depth with ties to the
//! scene rebuilds the reference's order exactly.

use rayon::prelude::*;

use super::alpha::{AlphaSplat, Cutoff};
use crate::render::project::{ProjectedGaussian, ProjectionView, project_gaussian};
use crate::render::raster::{TileBins, TileGrid};
use crate::splat::GaussianCloud;

/// Projected, sorted and binned splats.
#[derive(Debug, Clone)]
pub(crate) struct Layer {
    /// Front to back by (depth, index); `index` is the Gaussian's index in its own cloud.
    pub splats: Vec<ProjectedGaussian>,
    /// Per-splat constants of the alpha test.
    pub alpha: Vec<AlphaSplat>,
    /// Tile lists (indices into `splats`).
    pub bins: TileBins,
}

impl Layer {
    /// Projects the first `count` Gaussians of `cloud` for `view`, sorts and bins them.
    pub fn build(cloud: &GaussianCloud, count: usize, view: &ProjectionView, grid: &TileGrid, cutoff: Cutoff) -> Self {
        let mut splats: Vec<ProjectedGaussian> =
            (0..count).into_par_iter().filter_map(|i| project_gaussian(cloud, i, view)).collect();
        splats.par_sort_unstable_by(|a, b| a.depth.total_cmp(&b.depth).then(a.index.cmp(&b.index)));
        let bins = match cutoff {
            Cutoff::Hard => TileBins::new(&splats, grid),
            Cutoff::Smooth => TileBins::by_footprint(&splats, grid, cutoff.min_alpha()),
        };
        let alpha = splats.iter().map(|g| AlphaSplat::new(g, cutoff)).collect();
        Self { splats, alpha, bins }
    }
}
