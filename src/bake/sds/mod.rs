//! Video Score Distillation with CogVideoX-2B run through ONNX Runtime: the guidance the
//! authors bake with (`guidance/cogvideox_guidance.py`), behind the [`Guidance`] trait.
//!
//! One step, with x the rendered clip (F frames, RGB in [0, 1]), E the VAE encoder, k its
//! scaling factor, s the guidance scale and ᾱ the scheduler's `alphas_cumprod`:
//!
//! ```text
//! mean, logvar = E(2x − 1)                           [1, C, F', h, w]
//! z    = k·(mean + exp(½ logvar)·ε_post)             posterior sample (or z = k·mean)
//! zt   = √ᾱ_t z + √(1−ᾱ_t) ε                         t ~ U{20 … t_max(p)},  ε ~ N(0, I)
//! v_neg, v_pos = DiT(zt, t, e_neg), DiT(zt, t, e_pos) one batch-2 call
//! v̂    = v_pos + s·(v_pos − v_neg)                    threestudio's CFG convention, s = 100
//! ẑ0   = √ᾱ_t zt − √(1−ᾱ_t) v̂                         v-prediction → x0
//! g    = (1−ᾱ_t)(z − ẑ0);  |L| = ½‖g‖²/F;  ∂L/∂z = g/F
//! ∂L/∂x = 2·J_Eᵀ(k·∂L/∂z)                             the exported encoder VJP graph
//! ```
//!
//! plus the image-space variant (HiFA, Zhu et al. 2023) and NFSD (Katzir et al. 2024); see
//! [`algebra`]. The pieces, smallest first:
//!
//! | file | what |
//! |---|---|
//! | [`schedule`] | the CogVideoX ᾱ table (f64) and the annealed timestep sampler |
//! | [`npy`] | a checked `.npy` reader (the export's text embeddings) |
//! | [`manifest`] | the export folder of `tools/export_cogvideox.py`, validated ([`CogVideoXExport`]) |
//! | [`algebra`] | the guidance arithmetic on plain slices, f64 scalars |
//! | `runtime` | finding and loading the onnxruntime library once per process (feature `onnx`) |
//! | `networks` | the four ONNX sessions, their IO checked against the manifest (feature `onnx`) |
//! | `video` | [`VideoSds`], the [`Guidance`] (feature `onnx`) |
//!
//! The first four are plain Rust and always built and tested; the ONNX parts need the
//! feature `onnx` (on by default) and, at run time, the onnxruntime library of the PyPI
//! wheel `onnxruntime==1.31.1`.
//!
//! [`Guidance`]: super::Guidance

pub mod algebra;
mod error;
pub mod manifest;
#[cfg(feature = "onnx")]
mod networks;
pub mod npy;
#[cfg(feature = "onnx")]
mod runtime;
pub mod schedule;
#[cfg(feature = "onnx")]
mod video;

pub use error::VideoSdsError;
pub use manifest::{CogVideoXExport, ExportCheck, GraphSpec, TensorDtype, TensorSpec};
#[cfg(feature = "onnx")]
pub use networks::{CogVideoXNetworks, EncoderOutput, GraphInput, GraphSession, VjpOutput};
#[cfg(feature = "onnx")]
pub use runtime::{
    ExecutionProvider, ONNXRUNTIME_VERSION, ORT_DYLIB_ENV, OrtRuntime, RuntimeOptions, find_onnxruntime, runtime,
};
pub use schedule::{NoiseSchedule, SchedulerConfig, TimestepSampler};
#[cfg(feature = "onnx")]
pub use video::{
    DEFAULT_GUIDANCE_SCALE, DEFAULT_LAMBDA_IMG, Evaluation, LatentSample, Noise, SdsVariant, VideoSds, VideoSdsOptions,
};
