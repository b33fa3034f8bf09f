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
//! | [`splat`] | Gaussian data and the file formats users have (INRIA PLY, compressed PLY, `.splat`, `.spz`) |
//! | [`scene`] | scene frame, cameras, and the embedded demo scene |
//! | [`mesh`] | collision meshes |
//! | [`effects`] | the four weather presets as data (`.weather.ron`) |
//! | [`render`] | CPU reference 3DGS rasteriser (colour, alpha, depth maps) and PNG / GIF output |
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

#[cfg(feature = "plugin")]
pub mod plugin;

pub use glam;
