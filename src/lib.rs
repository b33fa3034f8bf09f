//! # bevy_splat_weather
//!
//! Physically simulated weather — snowfall, rainfall, sandstorms and fog — for captured
//! 3D Gaussian Splatting scenes, after *Let it Snow! Animating 3D Gaussian Scenes with
//! Dynamic Weather Effects via Physics-Guided Score Distillation*.
//!
//! The crate follows the paper's pipeline, one module per stage:
//!
//! | module | stage |
//! |---|---|
//! | [`hash`] | FNV-1a content hashes shared by every stage |
//! | [`splat`] | Gaussian data and the file formats users have (INRIA PLY, compressed PLY, `.splat`, `.spz`) |
//! | [`scene`] | scene frame, cameras, and the embedded demo scene |
//! | [`mesh`] | collision meshes: loaders, BVH queries, extraction from the splats |
//! | [`sim`] | the MLS-MPM solver |
//! | [`effects`] | the four weather presets (`.weather.ron`), emitters, the simulation driver, `.wtraj`, frame composition |
//! | [`render`] | CPU reference 3DGS rasteriser (colour, alpha, depth maps), its differentiable twin, PNG / GIF output |
//! | [`dynamics`] | the neural dynamics: MLPs, embeddings, the recurrence and its backward, playing a baked effect |
//! | [`bake`] | the bake: training the networks against a guidance, `.baked.ron` assets, reports |
//! | `plugin` | the Bevy integration (feature `plugin`, on by default) |
//!
//! The core modules use [`glam`] and never import Bevy, so
//! `cargo test --no-default-features` checks them without compiling the engine.

pub mod bake;
pub mod dynamics;
pub mod effects;
pub mod hash;
pub mod mesh;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sim;
pub mod splat;
#[cfg(test)]
pub(crate) mod wgsl_consts;

#[cfg(feature = "plugin")]
pub mod plugin;

pub use glam;
