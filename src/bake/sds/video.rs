//! [`VideoSds`]: the CogVideoX guidance of the bake, one [`Guidance::guide`] call per step
//! (the algebra is in [`super::algebra`], the math in the module notes of [`super`]).
//!
//! A step draws, from the bake's generator and in this order: the timestep
//! ([`TimestepSampler::sample`], one draw), ε (one `normal_f32` per latent element, C order),
//! then ε_post for the posterior sample (as many again). Everything else is deterministic,
//! so a bake with this guidance is reproducible and resumes bit-identically (onnxruntime's CPU
//! kernels are deterministic for a fixed thread count).
//!
//! Networks per step: the encoder (mean, logvar); the transformer once with both CFG rows in
//! one batch (rows: negative, positive; NFSD adds the null prompt as a third); then the encoder
//! VJP (latent SDS, NFSD: it recomputes the forward inside the graph) or the decoder
//! (image-space). The reported |L| is ½‖g‖²/F in latent units for every variant, so the
//! paper's adaptive regulariser weights (0.1 / 1 / 35) keep their calibration; the image-space
//! variant's own pixel loss L_img is in [`Evaluation::image_loss`].

use std::path::Path;
use std::time::Instant;

use super::VideoSdsError;
use super::algebra;
use super::manifest::{CogVideoXExport, ExportCheck};
use super::networks::CogVideoXNetworks;
use super::runtime::{ExecutionProvider, OrtRuntime, RuntimeOptions, runtime};
use super::schedule::TimestepSampler;
use crate::bake::BakeError;
use crate::bake::guidance::{Guidance, GuidanceOutput, GuidanceStep, RenderedClip};
use crate::rng::SplitMix64;

/// The authors' (and threestudio's) CFG scale for SDS.
pub const DEFAULT_GUIDANCE_SCALE: f64 = 100.0;
/// threestudio's `lambda_sds_img` in its magic3d-refine example.
pub const DEFAULT_LAMBDA_IMG: f64 = 1.0;

/// Which score distillation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SdsVariant {
    /// Latent SDS with the exact encoder VJP (the authors').
    #[default]
    Latent,
    /// Image-space SDS: decode the one-step estimate (HiFA); no encoder gradient.
    Image,
    /// Noise-free score distillation (Katzir et al.).
    Nfsd,
}

impl std::str::FromStr for SdsVariant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "latent" => Ok(Self::Latent),
            "image" => Ok(Self::Image),
            "nfsd" => Ok(Self::Nfsd),
            other => Err(format!("{other}: expected latent, image or nfsd")),
        }
    }
}

impl std::fmt::Display for SdsVariant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Latent => "latent",
            Self::Image => "image",
            Self::Nfsd => "nfsd",
        })
    }
}

/// Which latent the clip becomes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LatentSample {
    /// z = k·(mean + exp(½ logvar)·ε_post), the authors' `.sample()`.
    #[default]
    Posterior,
    /// z = k·mean (deterministic; no ∂/∂logvar).
    Mean,
}

impl std::fmt::Display for LatentSample {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Posterior => "posterior",
            Self::Mean => "mean",
        })
    }
}

/// Settings of the guidance.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSdsOptions {
    /// The variant.
    pub variant: SdsVariant,
    /// The latent of the clip.
    pub sample: LatentSample,
    /// CFG scale s (100).
    pub guidance_scale: f64,
    /// λ of the image-space variant (1).
    pub lambda_img: f64,
    /// The timestep sampler (20 … 980 → 740).
    pub sampler: TimestepSampler,
    /// onnxruntime threads and provider.
    pub runtime: RuntimeOptions,
    /// How thoroughly the export's files are checked.
    pub check: ExportCheck,
}

impl Default for VideoSdsOptions {
    fn default() -> Self {
        Self {
            variant: SdsVariant::Latent,
            sample: LatentSample::Posterior,
            guidance_scale: DEFAULT_GUIDANCE_SCALE,
            lambda_img: DEFAULT_LAMBDA_IMG,
            sampler: TimestepSampler::default(),
            runtime: RuntimeOptions::default(),
            check: ExportCheck::default(),
        }
    }
}

impl VideoSdsOptions {
    /// The settings that change the gradient, as text (for checkpoint fingerprints).
    pub fn summary(&self) -> String {
        let mut s = format!("sds {}, s {}, {} latent", self.variant, self.guidance_scale, self.sample);
        if self.variant == SdsVariant::Image {
            s.push_str(&format!(", lambda_img {}", self.lambda_img));
        }
        s
    }
}

/// The noise of one evaluation, [1, C, F', h, w] each.
#[derive(Debug, Clone, PartialEq)]
pub struct Noise {
    /// ε of the forward diffusion.
    pub eps: Vec<f32>,
    /// ε_post of the posterior sample (`None` for the mean).
    pub eps_post: Option<Vec<f32>>,
}

/// Everything one evaluation computed.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The timestep.
    pub t: u32,
    /// ᾱ_t.
    pub alpha_bar: f64,
    /// The transformer's v for the negative, positive (and null) prompts, VAE layout.
    pub v: Vec<Vec<f32>>,
    /// ẑ0 of the CFG prediction.
    pub z0_hat: Vec<f64>,
    /// The latent residual the gradient follows (g of SDS or of NFSD).
    pub g: Vec<f64>,
    /// |L| = ½‖g‖²/F in latent units (image-space: of the latent SDS g).
    pub loss: f64,
    /// ∂L/∂x, [1, 3, F, H, W].
    pub grad: Vec<f32>,
    /// x̂0 of the image-space variant.
    pub x0_hat: Option<Vec<f32>>,
    /// L_img of the image-space variant (pixel units).
    pub image_loss: Option<f64>,
    /// Seconds per stage.
    pub timings: Vec<(&'static str, f64)>,
}

/// Video-SDS with CogVideoX (see the module notes).
#[derive(Debug)]
pub struct VideoSds {
    export: CogVideoXExport,
    options: VideoSdsOptions,
    networks: CogVideoXNetworks,
    runtime: &'static OrtRuntime,
    /// e_neg, e_pos (and e_null for NFSD), [rows, L, D].
    text: Vec<f32>,
}

impl VideoSds {
    /// Reads the export in `dir` and opens its graphs.
    pub fn open(dir: &Path, options: VideoSdsOptions) -> Result<Self, VideoSdsError> {
        let export = CogVideoXExport::load(dir, &options.check)?;
        Self::new(export, options)
    }

    /// Opens the graphs of a loaded export (the runtime is loaded on first use).
    pub fn new(export: CogVideoXExport, options: VideoSdsOptions) -> Result<Self, VideoSdsError> {
        for (name, v) in [("guidance scale", options.guidance_scale), ("lambda_img", options.lambda_img)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(VideoSdsError::Input(format!("{name} {v}: expected a finite value ≥ 0")));
            }
        }
        let mut text = [export.text_negative.as_slice(), export.text_positive.as_slice()].concat();
        if options.variant == SdsVariant::Nfsd {
            let null = export.text_null.as_ref().ok_or_else(|| {
                VideoSdsError::Input(format!(
                    "{}: NFSD needs the empty-prompt embedding (text_embeddings.null), which this export lacks: re-export it",
                    export.manifest.display()
                ))
            })?;
            text.extend_from_slice(null);
        }
        let runtime = runtime()?;
        let latent_grad = options.variant != SdsVariant::Image;
        let networks = CogVideoXNetworks::open(&export, runtime, &options.runtime, latent_grad, !latent_grad)?;
        Ok(Self { export, options, networks, runtime, text })
    }

    /// The export.
    pub fn export(&self) -> &CogVideoXExport {
        &self.export
    }

    /// The settings.
    pub fn options(&self) -> &VideoSdsOptions {
        &self.options
    }

    /// The loaded runtime.
    pub fn runtime(&self) -> &'static OrtRuntime {
        self.runtime
    }

    /// The sessions (for graph-level checks).
    pub fn networks_mut(&mut self) -> &mut CogVideoXNetworks {
        &mut self.networks
    }

    /// Where the transformer runs.
    pub fn provider(&self) -> ExecutionProvider {
        self.networks.transformer.provider()
    }

    /// Why graphs do not run on CUDA (one line each, without repeats).
    pub fn notes(&self) -> Vec<String> {
        let mut notes: Vec<String> = Vec::new();
        for n in self.networks.sessions().filter_map(|s| s.note()) {
            if !notes.iter().any(|m| m == n) {
                notes.push(n.to_owned());
            }
        }
        notes
    }

    /// One step's noise from `rng` (ε, then ε_post for the posterior sample).
    pub fn draw_noise(&self, rng: &mut SplitMix64) -> Noise {
        let n = self.export.latent_len();
        let eps = (0..n).map(|_| rng.normal_f32()).collect();
        let eps_post =
            (self.options.sample == LatentSample::Posterior).then(|| (0..n).map(|_| rng.normal_f32()).collect());
        Noise { eps, eps_post }
    }

    /// The guidance of the clip `x` ([1, 3, F, H, W], values in [0, 1]) at timestep `t` with
    /// the given noise.
    pub fn evaluate(&mut self, x: &[f32], t: u32, noise: &Noise) -> Result<Evaluation, VideoSdsError> {
        let e = &self.export;
        let (n_lat, frames, k) = (e.latent_len(), e.frames, e.latent_scaling);
        if x.len() != e.frames_len() {
            return Err(VideoSdsError::Input(format!(
                "clip tensor of {} values; the export takes {:?} = {}",
                x.len(),
                e.frames_shape(),
                e.frames_len()
            )));
        }
        let alpha_bar = e.schedule.alpha_bar(t).ok_or_else(|| {
            VideoSdsError::Input(format!("timestep {t}: the schedule has {} steps", e.schedule.len()))
        })?;
        let posterior_noise = match (self.options.sample, &noise.eps_post) {
            (LatentSample::Posterior, Some(p)) if p.len() == n_lat => Some(p.as_slice()),
            (LatentSample::Mean, _) => None,
            _ => return Err(VideoSdsError::Input(format!("the posterior sample needs ε_post of {n_lat} values"))),
        };
        if noise.eps.len() != n_lat {
            return Err(VideoSdsError::Input(format!("ε has {} values, the latent {n_lat}", noise.eps.len())));
        }
        let dims = [e.latent_channels, e.latent_frames, e.latent_height, e.latent_width].map(|v| v as usize);
        let mut timings = Vec::new();
        let mut algebra_secs = 0.0;

        let clock = Instant::now();
        let frames_in = algebra::encoder_input(x);
        let encoded = self.networks.encode(&frames_in)?;
        timings.push(("encode", clock.elapsed().as_secs_f64()));

        let clock = Instant::now();
        let posterior = posterior_noise.map(|p| (encoded.logvar.as_slice(), p));
        let z = algebra::latent(&encoded.mean, posterior, k);
        let zt = algebra::noisy_latent(&z, &noise.eps, alpha_bar);
        let rows = if self.options.variant == SdsVariant::Nfsd { 3 } else { 2 };
        let zt_dit = algebra::vae_to_dit(&zt, dims);
        let latents: Vec<f32> = (0..rows).flat_map(|_| zt_dit.iter().copied()).collect();
        let text_len = (e.text_length * e.text_dim) as usize;
        algebra_secs += clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let out = self.networks.transformer(&latents, &vec![i64::from(t); rows], &self.text[..rows * text_len])?;
        timings.push(("transformer", clock.elapsed().as_secs_f64()));

        let clock = Instant::now();
        let v: Vec<Vec<f32>> = (0..rows).map(|r| algebra::dit_to_vae(&out, r, dims)).collect();
        let s = self.options.guidance_scale;
        let z0_hat = algebra::predicted_x0(&zt, &v[1], &v[0], alpha_bar, s);
        let g_sds = algebra::sds_residual(&z, &z0_hat, alpha_bar);
        let g = match self.options.variant {
            SdsVariant::Nfsd => {
                algebra::nfsd_residual(&zt, [&v[1], &v[0], &v[2]], t, alpha_bar, s).ok_or_else(|| {
                    VideoSdsError::Input(format!("NFSD is undefined at t = {t} (ᾱ = 0: √((1−ᾱ)/ᾱ) is infinite)"))
                })?
            }
            _ => g_sds,
        };
        let loss = algebra::half_squared_norm(&g, frames);
        algebra_secs += clock.elapsed().as_secs_f64();

        let (grad, x0_hat, image_loss) = if self.options.variant == SdsVariant::Image {
            let clock = Instant::now();
            let decoded = self.networks.decode(&algebra::decoder_input(&z0_hat, k))?;
            timings.push(("decode", clock.elapsed().as_secs_f64()));
            let clock = Instant::now();
            let img = algebra::image_space(x, &decoded, alpha_bar, self.options.lambda_img, frames);
            algebra_secs += clock.elapsed().as_secs_f64();
            (img.grad, Some(img.x0_hat), Some(img.loss))
        } else {
            let clock = Instant::now();
            let (cot_mean, cot_logvar) = algebra::encoder_cotangents(&g, k, frames, posterior);
            algebra_secs += clock.elapsed().as_secs_f64();
            let clock = Instant::now();
            let vjp = self.networks.encoder_vjp(&frames_in, &cot_mean, &cot_logvar)?;
            timings.push(("vjp", clock.elapsed().as_secs_f64()));
            // x ↦ 2x − 1: ∂L/∂x = 2·∂L/∂(2x − 1).
            (vjp.grad_frames.iter().map(|v| 2.0 * v).collect(), None, None)
        };
        timings.push(("algebra", algebra_secs));
        Ok(Evaluation { t, alpha_bar, v, z0_hat, g, loss, grad, x0_hat, image_loss, timings })
    }
}

impl Guidance for VideoSds {
    fn describe(&self) -> String {
        format!("cogvideox:{}", self.export.dir.display())
    }

    fn clip_shape(&self) -> Option<(u32, u32, u32)> {
        Some(self.export.clip_shape())
    }

    fn guide(&mut self, clip: &RenderedClip<'_>, step: &mut GuidanceStep<'_>) -> Result<GuidanceOutput, BakeError> {
        let (frames, width, height) = self.export.clip_shape();
        let pixels = (width * height) as usize;
        if clip.frames.len() != frames as usize
            || (clip.width, clip.height) != (width, height)
            || clip.frames.iter().any(|f| f.len() != pixels)
        {
            return Err(BakeError::Guidance(format!(
                "{} takes clips of {frames} frames at {width}×{height}; got {} frames at {}×{}",
                self.describe(),
                clip.frames.len(),
                clip.width,
                clip.height
            )));
        }
        let t = self.options.sampler.sample(step.progress, step.rng);
        let noise = self.draw_noise(step.rng);
        let x = algebra::clip_tensor(clip.frames);
        let eval = self.evaluate(&x, t, &noise)?;
        Ok(GuidanceOutput {
            grad: algebra::tensor_clip(&eval.grad, frames as usize, pixels, 1.0),
            loss: eval.loss,
            timings: eval.timings,
        })
    }
}
