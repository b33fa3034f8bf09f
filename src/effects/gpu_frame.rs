//! The scene ↔ box transform as the GPU kernels read it (`SceneFrame` of
//! `shaders/scene_frame.wgsl`, prefixed to the emission, freeze and look kernels).

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use crate::scene::frame::SimFrame;

/// The WGSL `SceneFrame`: the rows of R, `(t, s)` and `(o, 1/s)` of [`SimFrame`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(crate) struct SceneFrameUniform {
    r: [[f32; 4]; 3],
    t: [f32; 4],
    o: [f32; 4],
}

/// The WGSL source of the transform.
pub(crate) const SCENE_FRAME_SHADER: &str = include_str!("../../shaders/scene_frame.wgsl");

impl SceneFrameUniform {
    /// `frame` in f32.
    pub(crate) fn of(frame: &SimFrame) -> Self {
        // Rᵀ eᵢ is row i of R.
        let row = |axis: Vec3| frame.direction_to_scene(axis).extend(0.0).to_array();
        let s = frame.length_to_sim(1.0);
        Self {
            r: [row(Vec3::X), row(Vec3::Y), row(Vec3::Z)],
            t: frame.translation().extend(s).to_array(),
            o: frame.origin().extend(1.0 / s).to_array(),
        }
    }
}
