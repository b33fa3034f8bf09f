//! The embedded demo scene: a small park corner — ground, bench, tree, rock — built
//! deterministically from a seed, so every command has a default that needs no data.
//!
//! [`build_demo_scene`] returns both the Gaussians and the exact triangle mesh they were
//! sampled from. The mesh is the union of the shapes' closed meshes (the ground is an open
//! heightfield); it is the scene's collision mesh and a known truth for tests: every
//! Gaussian centre lies on it. Gaussians are flat SH-degree-0 discs tangent to the surface,
//! placed area-weighted with a per-shape density (see the `sampling` submodule) and coloured per
//! material (see `appearance`).
//!
//! Determinism: the seed drives a `SplitMix64` that first hands out one sub-seed per
//! stage (terrain, palette, rock, then one per surface), so the same seed gives a
//! bit-identical scene and changing the Gaussian budget never changes the mesh.

mod appearance;
mod layout;
mod sampling;

use std::ops::Range;

use glam::Vec3;

use crate::mesh::TriangleMesh;
use crate::rng::SplitMix64;
use crate::splat::GaussianCloud;

/// Fewest Gaussians any shape gets (when the budget allows): enough for a small object,
/// such as the bench's iron frame, to read as solid.
pub const MIN_GAUSSIANS_PER_PART: usize = 2_500;
/// Point the default camera orbits: between the bench seat and the tree crown, metres.
const CAMERA_TARGET: Vec3 = Vec3::new(0.0, 0.9, -0.2);
/// Orbit radius that frames the 6 m ground patch and the 3.3 m tree for a ~60° field of
/// view, metres.
const ORBIT_RADIUS: f32 = 6.0;

/// How to build the demo scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DemoSceneOptions {
    /// Seed of every random choice (ground undulation, rock shape, sample positions, colours).
    pub seed: u64,
    /// Total number of Gaussians to place (the result has exactly this many unless a shape
    /// is almost entirely hidden).
    pub target_gaussians: usize,
}

impl Default for DemoSceneOptions {
    fn default() -> Self {
        Self { seed: 0, target_gaussians: 50_000 }
    }
}

/// One shape of the demo scene and where its triangles and Gaussians are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoPart {
    /// What it is ("ground", "bench wood", "tree trunk", ...).
    pub name: &'static str,
    /// Its triangles in [`DemoScene::mesh`].
    pub triangles: Range<usize>,
    /// Its Gaussians in [`DemoScene::cloud`].
    pub gaussians: Range<usize>,
}

/// The demo scene: Gaussians, the mesh they lie on, and a suggested camera.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoScene {
    /// SH-degree-0 Gaussians on the shapes' surfaces.
    pub cloud: GaussianCloud,
    /// The union of the shapes' exact triangle meshes (y-up, metres).
    pub mesh: TriangleMesh,
    /// Point a default orbit camera looks at.
    pub camera_target: Vec3,
    /// Distance from `camera_target` at which the whole scene is in view.
    pub suggested_orbit_radius: f32,
    /// The shapes, in mesh and cloud order: ground, bench wood, bench metal, tree trunk,
    /// four foliage clusters, rock.
    pub parts: Vec<DemoPart>,
}

/// Builds the demo scene; the same options give a bit-identical result.
pub fn build_demo_scene(opts: &DemoSceneOptions) -> DemoScene {
    let mut seeds = SplitMix64::new(opts.seed);
    let terrain = layout::Terrain::new(&mut SplitMix64::new(seeds.next_u64()));
    let palette = appearance::Palette::new(
        &mut SplitMix64::new(seeds.next_u64()),
        layout::canopy_footprint(),
        layout::worn_ground(),
    );
    let surfaces = layout::lay_out_surfaces(&terrain, &mut SplitMix64::new(seeds.next_u64()));
    let height = |x: f32, z: f32| terrain.height(x, z);

    let weights: Vec<f64> =
        surfaces.iter().map(|s| f64::from(s.density) * f64::from(s.visible_area(&height))).collect();
    let counts = sampling::allocate_counts(&weights, opts.target_gaussians, MIN_GAUSSIANS_PER_PART);

    let mut cloud = GaussianCloud::with_capacity(0, opts.target_gaussians);
    let mut mesh = TriangleMesh::new();
    let mut parts = Vec::with_capacity(surfaces.len());
    for (surface, &count) in surfaces.iter().zip(&counts) {
        let (first_triangle, first_gaussian) = (mesh.triangle_count(), cloud.len());
        mesh.append(&surface.mesh);
        let mut rng = SplitMix64::new(seeds.next_u64());
        sampling::sample_surface(surface, count, &height, &palette, &mut rng, &mut cloud);
        parts.push(DemoPart {
            name: surface.name,
            triangles: first_triangle..mesh.triangle_count(),
            gaussians: first_gaussian..cloud.len(),
        });
    }
    DemoScene { cloud, mesh, camera_target: CAMERA_TARGET, suggested_orbit_radius: ORBIT_RADIUS, parts }
}
