//! Video-SDS guidance per step, stage by stage: the tiny CogVideoX export of the tests
//! (9 frames at 96×64) through onnxruntime on this machine, median of `VIDEO_SDS_RUNS` (20)
//! `guide` calls per variant after two warm-ups, and an estimate for the real CogVideoX-2B at
//! the authors' 9×480×720 from FLOPs.
//!
//! The real model's FLOPs are counted, not guessed: `torch.utils.flop_counter.FlopCounterMode`
//! over the diffusers classes built with the 2B configs (the class defaults) on the meta
//! device, at 1×3×9×480×720 frames / 1×16×3×60×90 latents / 226×4096 text:
//!
//! | graph | TFLOP | note |
//! |---|---|---|
//! | VAE encoder | 28.8 | 3-D convs; 57 % of it in the 128-channel full-resolution level |
//! | encoder VJP | 57.6 | forward recomputed + ∂/∂input of every conv (weights frozen) |
//! | transformer, per batch row | 15.6 | 2·1.33e9 token-wise weights·4276 tokens + 4·4276²·1920·30 attention (the rule of thumb 2·1.7e9·4276 = 14.5) |
//! | VAE decoder | 58.8 | 4 resnets per level, 128 channels at full resolution |
//!
//! The CPU estimate divides by the f32 GEMM rate measured here (`matrixmultiply` on every core,
//! 512³ blocks: what MLAS's conv and matmul kernels reach at best); the H100 one assumes the
//! CUDA provider's TF32 convolutions and GEMMs at 40 % of the 494 TFLOP/s dense TF32 peak (the
//! ORT default `use_tf32 = 1`), and at 60 % of the 67 TFLOP/s plain-f32 peak without TF32.
//! Attention at 4276 tokens is 30 heads × 4276² floats = 2.2 GB per row per layer (ORT's
//! MatMul + Softmax), and the VJP's full-resolution activations need tens of GB: the CPU
//! figure assumes the memory exists.
//!
//! Run with `cargo bench --bench video_sds` (ORT_DYLIB_PATH or a python3 with onnxruntime).

use std::path::Path;
use std::time::Instant;

use bevy_splat_weather::bake::sds::algebra::tensor_clip;
use bevy_splat_weather::bake::sds::{LatentSample, SdsVariant, VideoSds, VideoSdsOptions, find_onnxruntime};
use bevy_splat_weather::bake::{Guidance, GuidanceStep, RenderedClip};
use bevy_splat_weather::rng::SplitMix64;
use rayon::prelude::*;

/// TFLOP of each graph of CogVideoX-2B at 9×480×720 (see the module notes).
const ENCODER_TFLOP: f64 = 28.81;
const VJP_TFLOP: f64 = 57.62;
const TRANSFORMER_ROW_TFLOP: f64 = 15.57;
const DECODER_TFLOP: f64 = 58.75;
/// H100 SXM dense peaks, TFLOP/s, and the fractions assumed reachable.
const H100_TF32_PEAK: f64 = 494.0;
const H100_TF32_EFFICIENCY: f64 = 0.4;
const H100_FP32_PEAK: f64 = 67.0;
const H100_FP32_EFFICIENCY: f64 = 0.6;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() { 0.0 } else { v[v.len() / 2] }
}

/// f32 GEMM GFLOP/s over all cores (one 512³ product per task, repeated).
fn gemm_gflops() -> f64 {
    const N: usize = 512;
    let threads = rayon::current_num_threads();
    let reps = 8;
    let run = || {
        let a = vec![1.0f32; N * N];
        let b = vec![0.5f32; N * N];
        let mut c = vec![0.0f32; N * N];
        for _ in 0..reps {
            // SAFETY: a, b, c are N×N row-major with the strides given.
            unsafe {
                matrixmultiply::sgemm(
                    N,
                    N,
                    N,
                    1.0,
                    a.as_ptr(),
                    N as isize,
                    1,
                    b.as_ptr(),
                    N as isize,
                    1,
                    0.0,
                    c.as_mut_ptr(),
                    N as isize,
                    1,
                );
            }
        }
        c[0]
    };
    run();
    let start = Instant::now();
    let _: f32 = (0..threads).into_par_iter().map(|_| run()).sum();
    let secs = start.elapsed().as_secs_f64();
    (threads * reps) as f64 * 2.0 * (N * N * N) as f64 / secs / 1e9
}

fn main() {
    let runs: usize = std::env::var("VIDEO_SDS_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(20);
    if let Err(e) = find_onnxruntime() {
        println!("video_sds: skipped: {e}");
        return;
    }
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cogvideox_tiny");
    // A smooth closed-form clip in [0.1, 0.9].
    let n = 3 * 9 * 64 * 96;
    let x: Vec<f32> = (0..n).map(|i| (0.5 + 0.4 * (0.37 * i as f64 + 0.1).sin()) as f32).collect();
    let frames = tensor_clip(&x, 9, 96 * 64, 1.0);
    let clip = RenderedClip { width: 96, height: 64, first_frame: 1, view: 0, frames: &frames };
    println!("Video-SDS guidance, tiny CogVideoX export (9×96×64, latents 16×3×8×12), median of {runs} steps");
    let mut threads = 0;
    for (variant, sample) in [
        (SdsVariant::Latent, LatentSample::Posterior),
        (SdsVariant::Image, LatentSample::Mean),
        (SdsVariant::Nfsd, LatentSample::Mean),
    ] {
        let options = VideoSdsOptions { variant, sample, ..VideoSdsOptions::default() };
        threads = options.runtime.resolved_threads();
        let mut sds = match VideoSds::open(&fixture, options) {
            Ok(s) => s,
            Err(e) => {
                println!("video_sds: cannot open the fixture: {e}");
                return;
            }
        };
        let mut rng = SplitMix64::new(1);
        let mut stages: Vec<(&'static str, Vec<f64>)> = Vec::new();
        let mut totals = Vec::new();
        for k in 0..runs + 2 {
            let start = Instant::now();
            let out = match sds.guide(&clip, &mut GuidanceStep { progress: k as f32 / runs as f32, rng: &mut rng }) {
                Ok(o) => o,
                Err(e) => {
                    println!("video_sds: guide failed: {e}");
                    return;
                }
            };
            if k < 2 {
                continue;
            }
            totals.push(start.elapsed().as_secs_f64());
            for (name, secs) in out.timings {
                match stages.iter_mut().find(|(n, _)| *n == name) {
                    Some((_, v)) => v.push(secs),
                    None => stages.push((name, vec![secs])),
                }
            }
        }
        let parts: Vec<String> =
            stages.into_iter().map(|(name, v)| format!("{name} {:.2} ms", 1e3 * median(v))).collect();
        println!(
            "  {:<22} total {:>6.2} ms: {}",
            format!("{variant} ({sample})"),
            1e3 * median(totals),
            parts.join(", ")
        );
    }
    println!("  (onnxruntime CPU provider, {threads} intra-op threads, {} cores)", rayon::current_num_threads());

    let gflops = gemm_gflops();
    let cfg2 = 2.0 * TRANSFORMER_ROW_TFLOP;
    let steps = [
        ("latent", ENCODER_TFLOP + cfg2 + VJP_TFLOP, [ENCODER_TFLOP, cfg2, VJP_TFLOP]),
        ("image", ENCODER_TFLOP + cfg2 + DECODER_TFLOP, [ENCODER_TFLOP, cfg2, DECODER_TFLOP]),
        ("nfsd", ENCODER_TFLOP + 1.5 * cfg2 + VJP_TFLOP, [ENCODER_TFLOP, 1.5 * cfg2, VJP_TFLOP]),
    ];
    println!();
    println!("CogVideoX-2B at 9×480×720, per guidance step (FLOPs counted with torch FlopCounterMode, see the notes):");
    println!(
        "  encoder {ENCODER_TFLOP:.1} TFLOP, transformer {TRANSFORMER_ROW_TFLOP:.1} TFLOP per row ({cfg2:.1} for the CFG pair), \
         VJP {VJP_TFLOP:.1} TFLOP, decoder {DECODER_TFLOP:.1} TFLOP"
    );
    let tf32 = H100_TF32_PEAK * H100_TF32_EFFICIENCY;
    let fp32 = H100_FP32_PEAK * H100_FP32_EFFICIENCY;
    println!("  measured f32 GEMM rate here: {gflops:.0} GFLOP/s on {} cores", rayon::current_num_threads());
    for (name, total, [a, b, c]) in steps {
        println!(
            "  {name:<6} {total:>6.1} TFLOP (encode {a:.1} + transformer {b:.1} + {} {c:.1}): this CPU ≈ {:.0} s; \
             one H100 ≈ {:.2} s (TF32 at {tf32:.0} TFLOP/s) … {:.1} s (f32 at {fp32:.0} TFLOP/s)",
            if name == "image" { "decode" } else { "VJP" },
            total * 1e3 / gflops,
            total / tf32,
            total / fp32
        );
    }
}
