//! `bake --guidance cogvideox:DIR`: the options of the Video-SDS guidance and its set-up,
//! which checks everything before the bake loads the scene: the export folder and its
//! manifest, the prompt against the preset's template, the clip shape against --size and
//! --clip-frames, then the onnxruntime library and every graph's inputs and outputs.

use std::path::Path;

use anyhow::{Result, bail};
use clap::Args;

use bevy_splat_weather::bake::{BakeOptions, Guidance};
use bevy_splat_weather::effects::EffectPreset;

/// Defaults of the flags (also what [`CogVideoXArgs::given_flag`] compares against).
const DEFAULT_SDS: &str = "latent";
const DEFAULT_LATENT_SAMPLE: &str = "posterior";
const DEFAULT_GUIDANCE_SCALE: f64 = 100.0;
const DEFAULT_LAMBDA_IMG: f64 = 1.0;

/// Options of `--guidance cogvideox:DIR`.
#[derive(Args, Debug, Clone)]
pub struct CogVideoXArgs {
    /// CogVideoX: the scene in words, put into the preset's `bake.prompt_template`; the result
    /// must be the prompt the export's text embeddings were made for (default: the export's).
    #[arg(long)]
    pub scene_description: Option<String>,
    /// CogVideoX: `latent` (SDS through the exact encoder VJP, the authors'), `image` (the
    /// decoded one-step estimate as a pixel target, HiFA) or `nfsd` (noise-free SDS).
    #[arg(long, default_value = DEFAULT_SDS)]
    pub sds: String,
    /// CogVideoX: classifier-free guidance scale s, v̂ = v_pos + s·(v_pos − v_neg).
    #[arg(long, default_value_t = DEFAULT_GUIDANCE_SCALE)]
    pub guidance_scale: f64,
    /// CogVideoX: the clip's latent, `posterior` (a sample, the authors' `.sample()`) or `mean`.
    #[arg(long, default_value = DEFAULT_LATENT_SAMPLE)]
    pub latent_sample: String,
    /// CogVideoX, `--sds image`: the weight λ of the image-space loss.
    #[arg(long, default_value_t = DEFAULT_LAMBDA_IMG)]
    pub lambda_img: f64,
    /// CogVideoX: onnxruntime threads per graph (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub ort_threads: usize,
    /// CogVideoX: stay on the CPU even when the onnxruntime build has CUDA.
    #[arg(long)]
    pub ort_cpu: bool,
    /// CogVideoX: sha256-check every file of the export, also the large ones (sizes are always
    /// checked, and files under 64 MiB always hashed).
    #[arg(long)]
    pub verify_hashes: bool,
}

impl CogVideoXArgs {
    /// The first of these flags given with a non-default value, if any.
    pub fn given_flag(&self) -> Option<&'static str> {
        [
            (self.scene_description.is_some(), "--scene-description"),
            (self.sds != DEFAULT_SDS, "--sds"),
            (self.guidance_scale != DEFAULT_GUIDANCE_SCALE, "--guidance-scale"),
            (self.latent_sample != DEFAULT_LATENT_SAMPLE, "--latent-sample"),
            (self.lambda_img != DEFAULT_LAMBDA_IMG, "--lambda-img"),
            (self.ort_threads != 0, "--ort-threads"),
            (self.ort_cpu, "--ort-cpu"),
            (self.verify_hashes, "--verify-hashes"),
        ]
        .into_iter()
        .find_map(|(given, flag)| given.then_some(flag))
    }
}

/// The guidance and its fingerprinted settings (feature `onnx`).
#[cfg(feature = "onnx")]
pub fn guidance(
    dir: &Path,
    args: &CogVideoXArgs,
    preset: &EffectPreset,
    options: &BakeOptions,
) -> Result<(Box<dyn Guidance>, String)> {
    use bevy_splat_weather::bake::sds::{
        CogVideoXExport, ExportCheck, LatentSample, RuntimeOptions, SdsVariant, VideoSds, VideoSdsOptions,
    };

    let variant: SdsVariant = args.sds.parse().map_err(|e| anyhow::anyhow!("--sds {e}"))?;
    let sample = match args.latent_sample.as_str() {
        "posterior" => LatentSample::Posterior,
        "mean" => LatentSample::Mean,
        other => bail!("--latent-sample {other}: expected posterior or mean"),
    };
    for (flag, v) in [("--guidance-scale", args.guidance_scale), ("--lambda-img", args.lambda_img)] {
        if !(v.is_finite() && v >= 0.0) {
            bail!("{flag} {v}: expected a finite value ≥ 0");
        }
    }
    let export = CogVideoXExport::load(dir, &ExportCheck { verify_hashes: args.verify_hashes })?;
    let prompt_line = match &args.scene_description {
        Some(description) => {
            let prompt = preset.bake.prompt(description);
            if prompt != export.prompt {
                bail!(
                    "--scene-description {description:?} gives the prompt {prompt:?} (the preset's bake.prompt_template), but \
                     {} was exported for {:?}: re-export the folder for this prompt with `tools/export_cogvideox.py --model \
                     MODEL_DIR --out {} --prompt-template {:?} --scene-description {description:?}`",
                    dir.display(),
                    export.prompt,
                    dir.display(),
                    preset.bake.prompt_template
                );
            }
            format!("prompt:    {prompt:?}")
        }
        None => {
            format!("prompt:    {:?} (the export's; --scene-description checks it against the preset)", export.prompt)
        }
    };
    let (frames, width, height) = export.clip_shape();
    if (frames, width, height) != (options.clip_frames, options.width, options.height) {
        bail!(
            "{} takes clips of {frames} frames at {width}×{height} (its graphs have fixed shapes); this bake renders {} \
             frames at {}×{}: pass --clip-frames {frames} --size {width}x{height}, or re-export with --frames {} --width {} \
             --height {}",
            dir.display(),
            options.clip_frames,
            options.width,
            options.height,
            options.clip_frames,
            options.width,
            options.height
        );
    }
    let sds_options = VideoSdsOptions {
        variant,
        sample,
        guidance_scale: args.guidance_scale,
        lambda_img: args.lambda_img,
        runtime: RuntimeOptions { threads: args.ort_threads, cuda: !args.ort_cpu },
        check: ExportCheck { verify_hashes: args.verify_hashes },
        ..VideoSdsOptions::default()
    };
    let summary = sds_options.summary();
    let sds = VideoSds::new(export, sds_options)?;
    let rt = sds.runtime();
    println!("{prompt_line}");
    println!(
        "guidance:  CogVideoX ({} export) {}: {summary}; onnxruntime {} ({}) on {}, {} threads",
        sds.export().source,
        dir.display(),
        rt.version,
        rt.library.display(),
        sds.provider(),
        sds.options().runtime.resolved_threads()
    );
    for note in sds.notes() {
        println!("note:      {note}");
    }
    Ok((Box::new(sds), summary))
}

/// Without the feature `onnx` there is no CogVideoX guidance.
#[cfg(not(feature = "onnx"))]
pub fn guidance(
    dir: &Path,
    _args: &CogVideoXArgs,
    _preset: &EffectPreset,
    _options: &BakeOptions,
) -> Result<(Box<dyn Guidance>, String)> {
    bail!(
        "--guidance cogvideox:{}: this build has no ONNX Runtime guidance (build with the feature onnx)",
        dir.display()
    )
}
