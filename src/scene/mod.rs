//! Scene frame, cameras and the embedded demo scene.
//!
//! Every scene the crate builds or expects is y-up, right-handed, in metres.

pub mod camera;
pub mod demo;

pub use camera::Camera;
pub use demo::{DemoPart, DemoScene, DemoSceneOptions, build_demo_scene};
pub mod frame;
pub use frame::SimFrame;
pub mod ground;
