//! GPU Gaussian splatting inside Bevy's 3D renderer: [`SplatRenderPlugin`].
//!
//! Every visible [`SplatCloudInstance`](crate::plugin::SplatCloudInstance) (once its asset has
//! loaded) and [`DynamicSplats`](crate::plugin::DynamicSplats) is
//! drawn by every perspective 3D camera. Per frame and view:
//!
//! | stage | where | what |
//! |---|---|---|
//! | extract | `extract` | visible clouds + transforms; changed `DynamicSplats` packed for upload |
//! | upload | `gpu_cloud` | centre, activated opacity, local covariance Σ = R S Sᵀ Rᵀ, SH ≤ degree 3 |
//! | upload | `shading` | changed [`SplatShading`](crate::plugin::SplatShading) grids (wetness, snow cover) |
//! | prepare | `view` | clouds laid end to end; our pinhole camera from Bevy's view ([`camera_from_view_matrices`]) |
//! | project | `shaders/splat_project.wgsl` | EWA projection, the twin of [`crate::render::project_gaussian`] |
//! | sort | `radix`, `shaders/splat_radix_sort.wgsl` | (depth key, index) radix sort, or rayon on the CPU ([`SortMode`]) |
//! | draw | `pass`, `shaders/splat_draw.wgsl` | instanced 3σ quads, back to front, premultiplied "over" |
//!
//! **Where it runs.** Bevy 0.19 has no render graph; the work is one system in the `Core3d`
//! schedule, ordered after `main_transparent_pass_3d` (inside [`Core3dSystems::MainPass`]).
//! It records the compute passes and then begins its own render pass on the view's main
//! colour texture with the view's depth attachment loaded, so opaque meshes drawn by the main
//! pass occlude splats (reverse-z `GreaterEqual` test, no depth write), and tonemapping and
//! post-processing see the splats. We chose this over a `Transparent3d` phase item
//! (bevy_gaussian_splatting's route) because one system per view is simple to order and
//! deterministic; the price is that splats are composited *after* Bevy's transparent meshes
//! rather than sorted among them.
//!
//! **Blending.** Back to front with `BlendState::PREMULTIPLIED_ALPHA_BLENDING` (the fragment
//! writes (α·c, α)): this composites over whatever the opaque pass left — the clear colour or
//! meshes — which front-to-back "under" blending cannot. The result equals the CPU
//! reference's front-to-back sum except for its early stop at transmittance 10⁻⁴.
//!
//! **Colour.** Splat colours are display-referred and blended as stored. An HDR camera
//! (`Hdr`, main texture `Rgba16Float`) blends them at full precision and without clamping,
//! which is what the CPU reference computes; a non-HDR camera's `Rgba8UnormSrgb` main texture
//! re-quantises after every blend (and clamps colours above 1). For numbers that match the
//! CPU, use an HDR camera with `Tonemapping::None` rendering into a non-sRGB target
//! (`Rgba8Unorm` or `Rgba16Float`). MSAA works (the pipeline follows the view's sample count)
//! but is not needed: splats have no hard edges.
//!
//! **Not supported:** orthographic cameras (skipped with a warning), `RenderLayers`
//! (every camera sees every visible cloud), per-view visibility culling of whole clouds.

mod camera;
mod extract;
mod gpu_cloud;
mod pass;
mod pipelines;
mod radix;
mod shading;
mod view;

use bevy::core_pipeline::core_3d::main_transparent_pass_3d;
use bevy::core_pipeline::{Core3d, Core3dSystems};
use bevy::prelude::*;
use bevy::render::render_asset::RenderAssetPlugin;
use bevy::render::{ExtractSchedule, GpuResourceAppExt, Render, RenderApp, RenderSystems};

pub use camera::{bevy_camera_for, camera_from_bevy, camera_from_view_matrices};
pub(crate) use extract::ExtractedSplats;
pub use pass::{DRAW_SPAN, PROJECT_SORT_SPAN};
pub use radix::{GpuRadixSort, RadixSortBuffers};

/// How the splats of a view are depth-sorted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Reflect)]
pub enum SortMode {
    /// Radix sort on the GPU, every frame (the default).
    #[default]
    Gpu,
    /// rayon sort of the view depths on the CPU, uploaded every frame (a fallback for GPUs
    /// where the compute sort misbehaves; costs CPU time and upload bandwidth).
    Cpu,
}

/// Settings of the splat renderer (a main-world resource, read every frame).
#[derive(Resource, Debug, Clone, Copy, PartialEq, Eq, Reflect)]
#[reflect(Resource)]
pub struct SplatRenderSettings {
    /// Depth sort.
    pub sort: SortMode,
    /// Highest SH degree evaluated (0–3; capped by each cloud's own degree).
    pub max_sh_degree: u8,
}

impl Default for SplatRenderSettings {
    /// GPU sort, full SH.
    fn default() -> Self {
        Self { sort: SortMode::Gpu, max_sh_degree: crate::render::MAX_SH_DEGREE }
    }
}

/// Draws [`SplatCloudInstance`](crate::plugin::SplatCloudInstance)s and
/// [`DynamicSplats`](crate::plugin::DynamicSplats) with every 3D camera.
///
/// Adds [`SplatRenderSettings`]; the render side is set up only when the app has a
/// `RenderApp` (add it after `DefaultPlugins`), so the plugin is harmless in headless apps
/// built on `MinimalPlugins`.
#[derive(Debug, Default)]
pub struct SplatRenderPlugin;

impl Plugin for SplatRenderPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<SplatRenderSettings>().register_type::<SplatRenderSettings>();
        if app.get_sub_app(RenderApp).is_none() {
            return;
        }
        app.add_plugins(RenderAssetPlugin::<gpu_cloud::GpuSplatCloud>::default());
        let Some(render_app) = app.get_sub_app_mut(RenderApp) else { return };
        render_app
            .init_resource::<extract::ExtractedSplats>()
            .init_resource::<view::DynamicSplatBuffers>()
            .init_resource::<shading::ShadingBuffers>()
            .init_resource::<view::SplatFrame>()
            .init_resource::<view::SplatViews>()
            .init_gpu_resource::<pipelines::SplatPipelines>()
            .init_gpu_resource::<shading::NoShading>()
            .add_systems(ExtractSchedule, extract::extract_splats)
            .add_systems(
                Render,
                (
                    view::upload_dynamic_splats,
                    shading::upload_shading,
                    view::prepare_splat_frame,
                    view::prepare_splat_views,
                )
                    .chain()
                    .in_set(RenderSystems::PrepareResources),
            )
            .add_systems(Core3d, pass::draw_splats.after(main_transparent_pass_3d).in_set(Core3dSystems::MainPass));
    }
}

#[cfg(test)]
mod tests {
    const PROJECT: &str = include_str!("../../../shaders/splat_project.wgsl");

    /// The sizes the splatting passes dispatch with are the shaders' own.
    #[test]
    fn the_splatting_passes_use_the_plugins_sizes() {
        use super::pass::PROJECT_WORKGROUP;
        use super::radix::{RADIX_BITS_PER_PASS, RADIX_BLOCK};
        use super::view::CULLED_KEY;
        let sort = include_str!("../../../shaders/splat_radix_sort.wgsl");
        let one = |src: &str, name: &str| {
            crate::wgsl_consts::wgsl_constant(src, name).unwrap_or_else(|| panic!("no const {name}"))[0]
        };
        assert_eq!(one(PROJECT, "CULLED_KEY"), f64::from(CULLED_KEY));
        assert_eq!(one(PROJECT, "WORKGROUP"), f64::from(PROJECT_WORKGROUP));
        assert_eq!(one(PROJECT, "AXIS_LEVELS"), f64::from(crate::splat::packed::AXIS_LEVELS));
        assert_eq!(one(sort, "BLOCK"), f64::from(RADIX_BLOCK));
        assert_eq!(one(sort, "DIGITS"), f64::from(1u32 << RADIX_BITS_PER_PASS));
        assert_eq!(one(sort, "DIGIT_MASK"), f64::from((1u32 << RADIX_BITS_PER_PASS) - 1));
    }
}
