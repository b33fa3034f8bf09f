//! The differentiable rasteriser: the exact backward of the CPU reference
//! ([`crate::render::render`]) for a marked subset of Gaussians — the weather's.
//!
//! The bake renders short clips from one camera: the scene is the same in every frame and
//! needs no gradient, the weather changes every frame and needs all of them. So a
//! [`DiffRasterizer`] is built once per camera from the scene (projected, sorted, binned, and
//! every pixel's scene contributions cached, see `composite`), and then renders any number of
//! weather clouds over it ([`DiffRasterizer::forward`]) and differentiates them
//! ([`DiffRasterizer::backward`]). Scene Gaussians occlude and blend exactly as in the
//! reference; only the weather's parameters get gradients.
//!
//! **Derivation.** The forward is the reference's, step by step (EWA projection with the
//! frustum-clamped Jacobian and the 0.3 px² low-pass, 3σ tile squares, α = min(0.99, o·e^power)
//! with α ≥ 1/255, front-to-back blending that stops before T would fall below 10⁻⁴). Its
//! gradient is taken in two stages, each derived in its module:
//! 1. `composite`: per pixel, ∂L/∂C → ∂L/∂(colour, opacity, 2D mean, conic) of each
//!    blended weather splat, walking front to back with the forward's arithmetic and
//!    S_i = C_out − Σ_{j≤i} w_j c_j for what lies behind splat i;
//! 2. `project_backward`: the chain rule through the conic inverse, the EWA covariance
//!    (J W R S), the perspective mean, the quaternion normalisation, the log-scale, the
//!    opacity sigmoid and the SH-0 colour.
//!
//! The thresholds (alpha cutoff, 3σ square, early stop) are piecewise constant: their
//! derivative is zero where it exists, and a finite difference that crosses one sees a jump.
//! [`Cutoff::Smooth`] replaces them by C¹ rules (see `alpha`) so that finite differences and
//! analytic gradients can be compared everywhere, as Brush's tests do.
//!
//! **Memory** grows with the scene's per-pixel contributions (12 bytes each, once per
//! camera), the weather splats and their tile entries (36 bytes of gradient each) and the
//! image — never with all Gaussians × pixels. **Determinism**: tiles run in parallel and
//! their partial gradients are summed in tile order, so any thread count gives the same bits.

mod alpha;
mod composite;
mod layer;
mod project_backward;

use glam::{Vec3, Vec4};

pub use alpha::{Cutoff, SMOOTH_BAND};
pub use project_backward::ParamGrad;

use composite::SceneCache;
use layer::Layer;
use rayon::prelude::*;

use crate::render::project::ProjectionView;
use crate::render::raster::TileGrid;
use crate::render::{MAX_SH_DEGREE, rgba8_from_colors};
use crate::scene::Camera;
use crate::splat::GaussianCloud;

/// How to render and differentiate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiffOptions {
    /// Colour behind everything.
    pub background: Vec3,
    /// Highest SH degree evaluated for the scene (the weather is degree 0).
    pub max_sh_degree: u8,
    /// Threshold rules.
    pub cutoff: Cutoff,
}

impl Default for DiffOptions {
    /// Black background, full SH, the reference's hard thresholds.
    fn default() -> Self {
        Self { background: Vec3::ZERO, max_sh_degree: MAX_SH_DEGREE, cutoff: Cutoff::Hard }
    }
}

/// Why a render or its gradient could not be computed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DiffError {
    /// The weather cloud has view-dependent colour, which the gradient does not cover.
    #[error("the differentiable Gaussians must have SH degree 0 (found degree {0})")]
    WeatherShDegree(u8),
    /// The weather cloud's arrays have different lengths.
    #[error("the weather cloud is inconsistent: its arrays have different lengths")]
    InconsistentWeather,
    /// The pixel gradient does not match the image.
    #[error("the image gradient has {found} pixels, the image {expected}")]
    GradientSize {
        /// Pixels of the image.
        expected: usize,
        /// Pixels of the gradient.
        found: usize,
    },
    /// The frame was rendered from other weather than the one given to the backward pass.
    #[error("the weather given to the backward pass has {found} Gaussians, the frame was rendered with {expected}")]
    WeatherMismatch {
        /// Gaussians at render time.
        expected: usize,
        /// Gaussians now.
        found: usize,
    },
}

/// A rendered image: colour (composited over the background) and alpha, row-major, top row
/// first, `width × height` entries each.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DiffImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// C + T·background per pixel.
    pub color: Vec<Vec3>,
    /// 1 − T per pixel.
    pub alpha: Vec<f32>,
}

impl DiffImage {
    /// 8-bit RGBA, as [`crate::render::RenderOutput::to_rgba8`].
    pub fn to_rgba8(&self) -> Vec<u8> {
        rgba8_from_colors(&self.color)
    }
}

/// One rendered frame and what its backward pass needs.
#[derive(Debug, Clone)]
pub struct DiffFrame {
    /// The image.
    pub image: DiffImage,
    weather: Layer,
    weather_count: usize,
}

/// Gradients of the weather Gaussians' parameters, indexed like the weather cloud.
/// Gaussians that were culled or never blended get zeros.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WeatherGradients {
    /// ∂L/∂position.
    pub position: Vec<Vec3>,
    /// ∂L/∂log-scale.
    pub log_scale: Vec<Vec3>,
    /// ∂L/∂quaternion as stored, (x, y, z, w).
    pub rotation: Vec<Vec4>,
    /// ∂L/∂opacity logit.
    pub opacity_logit: Vec<f32>,
    /// ∂L/∂SH DC coefficient.
    pub sh_dc: Vec<Vec3>,
    /// ∂L/∂opacity (activated, before the logit chain).
    pub opacity: Vec<f32>,
    /// ∂L/∂colour (the rendered RGB, before the SH chain).
    pub color: Vec<Vec3>,
}

impl WeatherGradients {
    fn zeros(n: usize) -> Self {
        Self {
            position: vec![Vec3::ZERO; n],
            log_scale: vec![Vec3::ZERO; n],
            rotation: vec![Vec4::ZERO; n],
            opacity_logit: vec![0.0; n],
            sh_dc: vec![Vec3::ZERO; n],
            opacity: vec![0.0; n],
            color: vec![Vec3::ZERO; n],
        }
    }

    /// Gradient of Gaussian `i`.
    pub fn get(&self, i: usize) -> ParamGrad {
        ParamGrad {
            position: self.position[i],
            log_scale: self.log_scale[i],
            rotation: self.rotation[i],
            opacity: self.opacity[i],
            opacity_logit: self.opacity_logit[i],
            color: self.color[i],
            sh_dc: self.sh_dc[i],
        }
    }
}

/// A camera and a scene, ready to render and differentiate weather over them.
#[derive(Debug, Clone)]
pub struct DiffRasterizer {
    view: ProjectionView,
    grid: TileGrid,
    options: DiffOptions,
    scene: Layer,
    cache: SceneCache,
}

impl DiffRasterizer {
    /// Projects, sorts and bins `scene` for `camera` and caches every pixel's scene
    /// contributions.
    pub fn new(scene: &GaussianCloud, camera: &Camera, options: &DiffOptions) -> Self {
        let view = ProjectionView::new(camera, options.max_sh_degree);
        let grid = TileGrid::new(camera.width, camera.height);
        let count = crate::render::complete_gaussians(scene);
        let layer = Layer::build(scene, count, &view, &grid, options.cutoff);
        let cache = composite::build_scene_cache(&layer, &grid, options.cutoff);
        Self { view, grid, options: *options, scene: layer, cache }
    }

    /// Scene contributions cached over all pixels.
    pub fn cached_scene_contributions(&self) -> usize {
        self.cache.entries()
    }

    /// Image width and height.
    pub fn size(&self) -> (u32, u32) {
        (self.grid.width, self.grid.height)
    }

    /// Renders the scene with `weather` (SH degree 0) in it. With [`Cutoff::Hard`] the
    /// image equals [`crate::render::render`] of the scene followed by the weather.
    pub fn forward(&self, weather: &GaussianCloud) -> Result<DiffFrame, DiffError> {
        check_weather(weather)?;
        let layer = Layer::build(weather, weather.len(), &self.view, &self.grid, self.options.cutoff);
        let (color, alpha) = composite::forward(
            &self.grid,
            self.options.cutoff,
            &self.scene,
            &self.cache,
            &layer,
            self.options.background,
        );
        let image = DiffImage { width: self.grid.width, height: self.grid.height, color, alpha };
        Ok(DiffFrame { image, weather: layer, weather_count: weather.len() })
    }

    /// Gradients of the weather's parameters for ∂L/∂colour `grad_color` (one per pixel,
    /// row-major) of `frame`, which `forward` rendered from this same `weather`.
    pub fn backward(
        &self,
        frame: &DiffFrame,
        weather: &GaussianCloud,
        grad_color: &[Vec3],
    ) -> Result<WeatherGradients, DiffError> {
        check_weather(weather)?;
        if weather.len() != frame.weather_count {
            return Err(DiffError::WeatherMismatch { expected: frame.weather_count, found: weather.len() });
        }
        let pixels = frame.image.color.len();
        if grad_color.len() != pixels {
            return Err(DiffError::GradientSize { expected: pixels, found: grad_color.len() });
        }
        let screen = composite::backward(
            &self.grid,
            self.options.cutoff,
            &self.scene,
            &self.cache,
            &frame.weather,
            &frame.image.color,
            grad_color,
        );
        let params: Vec<(usize, ParamGrad)> = frame
            .weather
            .splats
            .par_iter()
            .zip(&screen)
            .filter(|(_, g)| **g != composite::ScreenGrad::default())
            .map(|(s, g)| {
                (s.index as usize, project_backward::project_backward(weather, s.index as usize, &self.view, g))
            })
            .collect();
        let mut out = WeatherGradients::zeros(weather.len());
        for (i, g) in params {
            out.position[i] = g.position;
            out.log_scale[i] = g.log_scale;
            out.rotation[i] = g.rotation;
            out.opacity_logit[i] = g.opacity_logit;
            out.sh_dc[i] = g.sh_dc;
            out.opacity[i] = g.opacity;
            out.color[i] = g.color;
        }
        Ok(out)
    }
}

fn check_weather(weather: &GaussianCloud) -> Result<(), DiffError> {
    if weather.sh_degree != 0 {
        return Err(DiffError::WeatherShDegree(weather.sh_degree));
    }
    if !weather.is_consistent() {
        return Err(DiffError::InconsistentWeather);
    }
    Ok(())
}
