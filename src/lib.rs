//! # bevy_splat_weather
//!
//! Physically simulated weather — snowfall, rainfall, sandstorms and fog — for captured
//! 3D Gaussian Splatting scenes, after *Let it Snow! Animating 3D Gaussian Scenes with
//! Dynamic Weather Effects via Physics-Guided Score Distillation*.
//!
//! The crate follows the paper's pipeline, one module per stage, and each module imports
//! only the modules above it in this table (`tests/module_layers.rs` checks it):
//!
//! | module | stage |
//! |---|---|
//! | [`hash`], [`rng`], [`svd`], [`limits`] | basics every stage may use: FNV-1a content hashes, the seeded generator, the robust 3 × 3 SVD, the memory limit jobs plan with |
//! | [`splat`] | Gaussian data and the file formats users have (INRIA PLY, compressed PLY, `.splat`, `.spz`) |
//! | [`scene`] | ground-plane fit, the scene ↔ simulation-box frame, cameras |
//! | [`mesh`] | collision meshes: the triangle mesh and shapes, loaders and writers, BVH queries |
//! | [`demo`] | the embedded demo scene: Gaussians with the exact mesh they were sampled from |
//! | [`sim`] | the MLS-MPM solver |
//! | [`effects`] | the four weather presets (`.weather.ron`), emitters, the simulation driver, `.wtraj`, frame composition |
//! | [`render`] | CPU reference 3DGS rasteriser (colour, alpha, depth maps), its differentiable twin, PNG / GIF output |
//! | [`extract`] | collision meshes from the splats: depth maps rendered by [`render`], TSDF fusion, marching cubes |
//! | [`dynamics`] | the neural dynamics: MLPs, embeddings, the recurrence and its backward, playing a baked effect |
//! | [`bake`] | the bake: training the networks against a guidance, `.baked.ron` assets, reports |
//! | `plugin` | the Bevy integration (feature `plugin`, on by default) |
//!
//! The core modules use [`glam`] and never import Bevy, so
//! `cargo test --no-default-features` checks them without compiling the engine.

pub mod hash;
pub mod limits;
pub mod rng;
pub mod svd;

pub mod bake;
pub mod demo;
pub mod dynamics;
pub mod effects;
pub mod extract;
pub mod mesh;
pub mod render;
pub mod scene;
pub mod sim;
pub mod splat;
#[cfg(test)]
pub(crate) mod wgsl_consts;

#[cfg(feature = "plugin")]
pub mod plugin;

pub use glam;
