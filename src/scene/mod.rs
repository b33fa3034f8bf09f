//! Scene frame, ground plane and cameras.
//!
//! Every scene the crate builds or expects is y-up, right-handed, in metres.

pub mod camera;

pub use camera::Camera;
pub mod frame;
pub use frame::SimFrame;
pub mod ground;
