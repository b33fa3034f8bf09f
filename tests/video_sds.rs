//! Video-SDS with CogVideoX, checked against the committed tiny export and its PyTorch
//! references (`tests/fixtures/cogvideox_tiny`, conventions in `reference/manifest.json`).
//!
//! Tolerances, and why:
//! - **Scheduler**: the ᾱ table equals diffusers' float64 one to 1e-6 (it matches to ~1e-16).
//! - **Staged** tests feed the stored torch outputs (mean, logvar, v_*, g_*) into the next step,
//!   so only one stage's error is seen: 1e-4 absolute. The pure algebra reproduces the float64
//!   references to ~1e-6 (their float32 storage); a graph stage adds the ONNX-vs-torch graph
//!   error the exporter measured (≤ 1.5e-5 on outputs of magnitude ≤ 5).
//! - **End to end** (every network the ONNX graph, the rest as the bake runs it): ≤ 5e-4 of
//!   each array's max_abs, and 1e-5 relative on the losses. Guidance scale 100 multiplies the
//!   ~4e-6 transformer difference about 100×: the exporter measured up to 2.2e-4 absolute on
//!   g (1.9e-5 of its max) and 3e-4 on x0_hat, whose max is 1.
//! - **Finite differences** of the encoder graph along a random direction (all pixels, and an
//!   8×8 patch): Richardson-extrapolated central differences, relative 5e-4 (global, h = 1e-2)
//!   and 5e-3 (patch, h = 0.2: its derivative is ~60× smaller against the same f32 rounding;
//!   measured 5e-5 and 1.5e-3).

mod common;

use bevy_splat_weather::bake::sds::algebra::{self, NFSD_SMALL_T};
use bevy_splat_weather::bake::sds::schedule::{NoiseSchedule, TimestepSampler};
use bevy_splat_weather::bake::sds::{CogVideoXExport, ExportCheck, VideoSdsError};
use bevy_splat_weather::rng::SplitMix64;
use common::cogvideox::{Reference, fixture, max_diff, scratch_copy};
use serde_json::Value;

const K: f64 = 1.15258426;
const FRAMES: u32 = 9;
const SCALE: f64 = 100.0;
const STAGED_TOL: f64 = 1e-4;
#[cfg(feature = "onnx")]
const END_TO_END_OF_MAX: f64 = 5e-4;
#[cfg(feature = "onnx")]
const LOSS_REL: f64 = 1e-5;

#[cfg(feature = "onnx")]
fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

#[test]
fn schedule_matches_diffusers_alphas_cumprod_and_trailing_timesteps() {
    let r = Reference::load();
    let text = std::fs::read_to_string(r.dir.join("alphas_cumprod.json")).expect("alphas");
    let want: Vec<f64> = serde_json::from_str(&text).expect("json");
    let s = NoiseSchedule::cogvideox_2b();
    assert_eq!(s.alphas_cumprod().len(), want.len());
    let err = s.alphas_cumprod().iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(err <= 1e-6, "max |ᾱ − diffusers| = {err:e}");
    eprintln!("ᾱ vs diffusers: max abs diff {err:e}");
    assert_eq!(s.alpha_bar(999), Some(0.0), "zero terminal SNR");
    for t in [500, 900] {
        assert!((s.alpha_bar(t).unwrap_or(-1.0) - r.scalar(t, "ab_t")).abs() <= 1e-15);
    }
    let trailing: Vec<u32> = r.json["ddim_trailing_timesteps_50"]
        .as_array()
        .expect("list")
        .iter()
        .map(|v| v.as_u64().unwrap_or(0) as u32)
        .collect();
    assert_eq!(s.ddim_trailing_timesteps(50), trailing);
}

#[test]
fn timestep_sampler_anneals_980_to_740_and_stays_in_bounds() {
    let s = TimestepSampler::default();
    assert_eq!((s.t_max(0.0), s.t_max(1.0)), (980, 740));
    let mut rng = SplitMix64::new(5);
    for (p, hi) in [(0.0f32, 980u32), (0.5, 860), (1.0, 740)] {
        let draws: Vec<u32> = (0..20_000).map(|_| s.sample(p, &mut rng)).collect();
        let (lo_seen, hi_seen) = (draws.iter().min().copied(), draws.iter().max().copied());
        assert_eq!((lo_seen, hi_seen), (Some(20), Some(hi)), "progress {p}: both ends inclusive");
    }
    let mut a = SplitMix64::new(1);
    let mut b = SplitMix64::new(1);
    assert!((0..100).all(|_| s.sample(0.3, &mut a) == s.sample(0.3, &mut b)));
}

#[test]
fn fixture_export_loads_with_its_shapes_and_prompts() {
    let e = CogVideoXExport::load(&fixture(), &ExportCheck { verify_hashes: true }).expect("fixture");
    assert_eq!(e.clip_shape(), (9, 96, 64));
    assert_eq!(e.latent_shape(), [1, 16, 3, 8, 12]);
    assert_eq!((e.text_length, e.text_dim, e.text_positive.len()), (8, 32, 256));
    assert!(e.text_null.is_some());
    assert_eq!(
        e.prompt_template.as_deref().map(|t| t.replace("{scene_description}", "garden")),
        Some(e.prompt.clone())
    );
    assert_eq!(e.transformer.inputs[0].shape, vec![-1, 3, 16, 8, 12]);
}

/// (z, zt, v_pos, v_neg) of the reference case at `t`, from the stored torch outputs.
fn stored_latents(r: &Reference, t: u32, posterior: bool) -> (Vec<f64>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let (mean, ..) = r.array("mean");
    let (logvar, ..) = r.array("logvar");
    let eps_post = r.input("eps_post");
    let post = posterior.then_some((logvar.as_slice(), eps_post.as_slice()));
    let z = algebra::latent(&mean, post, K);
    let zt = algebra::noisy_latent(&z, &r.input("eps"), r.scalar(t, "ab_t"));
    let suffix = if posterior { "_post" } else { "" };
    let (v_pos, ..) = r.case_array(t, &format!("v_pos{suffix}"));
    let (v_neg, ..) = r.case_array(t, &format!("v_neg{suffix}"));
    (z, zt, v_pos, v_neg)
}

#[test]
fn staged_latent_sds_matches_the_reference_in_both_latent_modes() {
    let r = Reference::load();
    for t in [500, 900] {
        let ab = r.scalar(t, "ab_t");
        for (posterior, g_key, loss_key) in [(false, "g_mean", "loss_mean"), (true, "g_post", "loss_post")] {
            let (z, zt, v_pos, v_neg) = stored_latents(&r, t, posterior);
            let z0 = algebra::predicted_x0(&zt, &v_pos, &v_neg, ab, SCALE);
            let g = algebra::sds_residual(&z, &z0, ab);
            let (want, ..) = r.case_array(t, g_key);
            let err = max_diff(&g, &want, 1);
            assert!(err <= STAGED_TOL, "t={t} {g_key}: max abs err {err:e}");
            let loss = algebra::half_squared_norm(&g, FRAMES);
            let rel = (loss / r.scalar(t, loss_key) - 1.0).abs();
            assert!(rel <= 1e-6, "t={t} {loss_key}: {loss} vs {} (rel {rel:e})", r.scalar(t, loss_key));
        }
    }
}

#[test]
fn staged_nfsd_matches_the_reference() {
    let r = Reference::load();
    for t in [500, 900] {
        assert!(t >= NFSD_SMALL_T, "the fixture's cases take the t ≥ 200 branch");
        let ab = r.scalar(t, "ab_t");
        let (_, zt, v_pos, v_neg) = stored_latents(&r, t, false);
        let (v_null, ..) = r.case_array(t, "v_null");
        let g = algebra::nfsd_residual(&zt, [&v_pos, &v_neg, &v_null], t, ab, SCALE).expect("ᾱ > 0");
        let (want, ..) = r.case_array(t, "g_nfsd");
        let err = max_diff(&g, &want, 1);
        assert!(err <= STAGED_TOL, "t={t} g_nfsd: max abs err {err:e}");
        let rel = (algebra::half_squared_norm(&g, FRAMES) / r.scalar(t, "loss_nfsd") - 1.0).abs();
        assert!(rel <= 1e-6, "t={t} loss_nfsd rel {rel:e}");
    }
    // Below t = 200, δ_D is the null prediction alone (the reference has no such case, so the
    // formula is checked directly on one element).
    let (zt, vp, vn, vz) = ([0.3f32], [0.2f32], [-0.1f32], [0.05f32]);
    let (ab, t) = (0.7f64, 150);
    let eps = |v: f32| ab.sqrt() * f64::from(v) + (1.0 - ab).sqrt() * f64::from(zt[0]);
    let want = (1.0 - ab) * ((1.0 - ab) / ab).sqrt() * (eps(vz[0]) + SCALE * (eps(vp[0]) - eps(vz[0])));
    let g = algebra::nfsd_residual(&zt, [&vp, &vn, &vz], t, ab, SCALE).expect("ᾱ > 0");
    assert!((g[0] - want).abs() <= 1e-12 * want.abs());
}

#[test]
fn staged_image_space_gradient_matches_the_reference() {
    let r = Reference::load();
    let x = r.input("x");
    for t in [500, 900] {
        let ab = r.scalar(t, "ab_t");
        let (x0, _, stride) = r.case_array(t, "x0_hat");
        let (want, max_abs, _) = r.case_array(t, "grad_x_img");
        let w = (ab * (1.0 - ab)).sqrt() / f64::from(FRAMES);
        let got: Vec<f64> =
            x0.iter().enumerate().map(|(j, &x0)| w * (f64::from(x[j * stride]) - f64::from(x0))).collect();
        // x0_hat is stored as f32: 6e-8 of rounding times w ≤ 0.06 is far below 1e-6.
        let err = max_diff(&got, &want, 1);
        assert!(err <= 1e-6, "t={t} grad_x_img: max abs err {err:e} (max {max_abs})");
        // The library function: decoded = 2·x0_hat − 1 reproduces x0_hat, and the gradient.
        let sub_x: Vec<f32> = (0..x0.len()).map(|j| x[j * stride]).collect();
        let decoded: Vec<f32> = x0.iter().map(|&v| 2.0 * v - 1.0).collect();
        let img = algebra::image_space(&sub_x, &decoded, ab, 1.0, FRAMES);
        assert!(max_diff(&img.grad, &want, 1) <= 1e-6 && max_diff(&img.x0_hat, &x0, 1) <= 1e-7);
    }
}

fn edit_manifest(dir: &std::path::Path, edit: impl FnOnce(&mut Value)) {
    let path = dir.join("manifest.json");
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).expect("json")).expect("write");
}

fn listing(dir: &std::path::Path) -> Vec<(String, u64)> {
    let mut v: Vec<(String, u64)> = std::fs::read_dir(dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.metadata().map(|m| m.len()).unwrap_or(0)))
        .collect();
    v.sort();
    v
}

fn refused(dir: &std::path::Path) -> String {
    let before = listing(dir);
    let err = CogVideoXExport::load(dir, &ExportCheck::default()).expect_err("a broken export must be refused");
    assert_eq!(listing(dir), before, "loading wrote nothing");
    err.to_string()
}

#[test]
fn broken_export_folders_are_refused_with_named_errors() {
    // Missing graph file.
    let (_g, dir) = scratch_copy();
    std::fs::remove_file(dir.join("transformer.onnx")).expect("rm");
    let e = refused(&dir);
    assert!(e.contains("transformer.onnx") && e.contains("missing") && e.contains("graph transformer"), "{e}");

    // A declared shape that does not follow from the clip size.
    let (_g, dir) = scratch_copy();
    edit_manifest(&dir, |m| m["graphs"]["vae_encoder"]["outputs"][0]["shape"] = serde_json::json!([1, 16, 3, 8, 11]));
    let e = refused(&dir);
    assert!(e.contains("manifest.json") && e.contains("graphs.vae_encoder.outputs.mean.shape"), "{e}");
    assert!(e.contains("expected [1, 16, 3, 8, 12]") && e.contains("found [1, 16, 3, 8, 11]"), "{e}");

    // Latent sizes inconsistent with the clip.
    let (_g, dir) = scratch_copy();
    edit_manifest(&dir, |m| m["latent_frames"] = serde_json::json!(4));
    let e = refused(&dir);
    assert!(e.contains("latent_frames: expected 3 (1 + (frames − 1)/4), found 4"), "{e}");

    // Wrong format.
    let (_g, dir) = scratch_copy();
    edit_manifest(&dir, |m| m["format_version"] = serde_json::json!(2));
    assert!(refused(&dir).contains("format_version: expected 1, found 2"));

    // A truncated graph.
    let (_g, dir) = scratch_copy();
    let path = dir.join("vae_decoder.onnx");
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
    let e = refused(&dir);
    assert!(
        e.contains("vae_decoder.onnx") && e.contains("size is 316883 bytes, the manifest lists 633767 bytes"),
        "{e}"
    );

    // Same size, other content: the sha256 catches it.
    let (_g, dir) = scratch_copy();
    let path = dir.join("text_positive.npy");
    let mut bytes = std::fs::read(&path).expect("read");
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&path, &bytes).expect("write");
    let e = refused(&dir);
    assert!(e.contains("text_positive.npy") && e.contains("sha256 is"), "{e}");

    // Not an export at all.
    let tmp = tempfile::tempdir().expect("tmp");
    assert!(refused(tmp.path()).contains("manifest.json"));
    let e = CogVideoXExport::load(&tmp.path().join("nope"), &ExportCheck::default()).expect_err("no folder");
    assert!(matches!(e, VideoSdsError::Input(_)) && e.to_string().contains("no such folder"), "{e}");
}

#[cfg(feature = "onnx")]
mod onnx {
    //! The same references through onnxruntime (skipped without the library, failed under CI).

    use super::*;
    use bevy_splat_weather::bake::sds::{
        CogVideoXNetworks, LatentSample, Noise, RuntimeOptions, SdsVariant, VideoSds, VideoSdsOptions, runtime,
    };
    use bevy_splat_weather::bake::{Guidance, GuidanceStep, RenderedClip};
    use common::cogvideox::onnxruntime;

    fn networks() -> (CogVideoXExport, CogVideoXNetworks) {
        let e = CogVideoXExport::load(&fixture(), &ExportCheck::default()).expect("fixture");
        let rt = runtime().expect("runtime");
        let n = CogVideoXNetworks::open(&e, rt, &RuntimeOptions::default(), true, true).expect("sessions");
        (e, n)
    }

    #[test]
    fn each_graph_through_onnxruntime_matches_its_reference() {
        if !onnxruntime() {
            return;
        }
        let r = Reference::load();
        let (e, mut n) = networks();
        let frames_in = algebra::encoder_input(&r.input("x"));
        let enc = n.encode(&frames_in).expect("encode");
        for (got, key) in [(&enc.mean, "mean"), (&enc.logvar, "logvar")] {
            let err = max_diff(got, &r.array(key).0, 1);
            assert!(err <= STAGED_TOL, "encoder {key}: {err:e}");
        }
        let g = &r.json["graph_references"];
        let cot_mean = Reference::closed(&g["vae_encoder_vjp"]["inputs"]["cot_mean"]);
        let cot_logvar = Reference::closed(&g["vae_encoder_vjp"]["inputs"]["cot_logvar"]);
        let vjp = n.encoder_vjp(&frames_in, &cot_mean, &cot_logvar).expect("vjp");
        let err = max_diff(&vjp.grad_frames, &r.array("vjp_grad_frames").0, 1);
        assert!(err <= STAGED_TOL, "VJP grad_frames: {err:e}");
        assert!(max_diff(&vjp.encoded.mean, &enc.mean, 1) <= 1e-5, "the VJP's forward is the encoder's");
        let dec = n.decode(&Reference::closed(&g["vae_decoder"]["inputs"]["latents"])).expect("decode");
        let err = max_diff(&dec, &r.array("decoder_frames").0, 1);
        assert!(err <= STAGED_TOL, "decoder frames: {err:e}");
        let latents = Reference::closed(&g["transformer"]["inputs"]["latents"]);
        let text = [e.text_negative.as_slice(), e.text_positive.as_slice()].concat();
        let v = n.transformer(&latents, &[500, 900], &text).expect("transformer");
        let err = max_diff(&v, &r.array("transformer_v_pred").0, 1);
        assert!(err <= STAGED_TOL, "transformer v_pred (B=2): {err:e}");
    }

    #[test]
    fn staged_vjp_and_decoder_stages_match_the_reference() {
        if !onnxruntime() {
            return;
        }
        let r = Reference::load();
        let (_, mut n) = networks();
        let x = r.input("x");
        let frames_in = algebra::encoder_input(&x);
        let (logvar, ..) = r.array("logvar");
        let eps_post = r.input("eps_post");
        for t in [500, 900] {
            for (g_key, grad_key, post) in
                [("g_mean", "grad_x_mean", None), ("g_post", "grad_x_post", Some((&logvar[..], &eps_post[..])))]
            {
                let g = f64s(&r.case_array(t, g_key).0);
                let (cm, cl) = algebra::encoder_cotangents(&g, K, FRAMES, post);
                let vjp = n.encoder_vjp(&frames_in, &cm, &cl).expect("vjp");
                let grad: Vec<f32> = vjp.grad_frames.iter().map(|v| 2.0 * v).collect();
                let (want, _, stride) = r.case_array(t, grad_key);
                let err = max_diff(&grad, &want, stride);
                assert!(err <= STAGED_TOL, "t={t} {grad_key}: {err:e}");
            }
            let ab = r.scalar(t, "ab_t");
            let (_, zt, v_pos, v_neg) = stored_latents(&r, t, false);
            let z0 = algebra::predicted_x0(&zt, &v_pos, &v_neg, ab, SCALE);
            let decoded = n.decode(&algebra::decoder_input(&z0, K)).expect("decode");
            let img = algebra::image_space(&x, &decoded, ab, 1.0, FRAMES);
            let (want, _, stride) = r.case_array(t, "x0_hat");
            let err = max_diff(&img.x0_hat, &want, stride);
            assert!(err <= STAGED_TOL, "t={t} x0_hat: {err:e}");
            let rel = (img.loss / r.scalar(t, "loss_img") - 1.0).abs();
            assert!(rel <= LOSS_REL, "t={t} loss_img rel {rel:e}");
        }
    }

    fn check_of_max(name: &str, got: &[f32], want: &(Vec<f32>, f64, usize)) {
        let err = max_diff(got, &want.0, want.2);
        eprintln!("end to end {name}: max abs err {err:.2e} = {:.2e} of max {:.3}", err / want.1, want.1);
        assert!(err <= END_TO_END_OF_MAX * want.1, "{name}: {err:e} > {END_TO_END_OF_MAX} × max {}", want.1);
    }

    #[test]
    fn end_to_end_matches_the_reference_relative_to_each_arrays_max() {
        if !onnxruntime() {
            return;
        }
        let r = Reference::load();
        let x = r.input("x");
        let cases = [
            (SdsVariant::Latent, LatentSample::Mean, "g_mean", "loss_mean"),
            (SdsVariant::Latent, LatentSample::Posterior, "g_post", "loss_post"),
            (SdsVariant::Nfsd, LatentSample::Mean, "g_nfsd", "loss_nfsd"),
            (SdsVariant::Image, LatentSample::Mean, "g_mean", "loss_mean"),
        ];
        for (variant, sample, g_key, loss_key) in cases {
            let options = VideoSdsOptions { variant, sample, ..VideoSdsOptions::default() };
            let mut sds = VideoSds::open(&fixture(), options).expect("guidance");
            let eps_post = (sample == LatentSample::Posterior).then(|| r.input("eps_post"));
            let noise = Noise { eps: r.input("eps"), eps_post };
            for t in [500, 900] {
                let ev = sds.evaluate(&x, t, &noise).expect("evaluate");
                let tag = format!("{variant}/{sample} t={t}");
                let g: Vec<f32> = ev.g.iter().map(|&v| v as f32).collect();
                check_of_max(&format!("{tag} {g_key}"), &g, &r.case_array(t, g_key));
                let suffix = if sample == LatentSample::Posterior { "_post" } else { "" };
                for (row, role) in [(0, "v_neg"), (1, "v_pos")] {
                    let err = max_diff(&ev.v[row], &r.case_array(t, &format!("{role}{suffix}")).0, 1);
                    assert!(err <= STAGED_TOL, "{tag} {role}: {err:e}");
                }
                let rel = (ev.loss / r.scalar(t, loss_key) - 1.0).abs();
                assert!(rel <= LOSS_REL, "{tag} {loss_key} rel {rel:e}");
                match variant {
                    SdsVariant::Image => {
                        check_of_max(
                            &format!("{tag} x0_hat"),
                            ev.x0_hat.as_deref().unwrap_or(&[]),
                            &r.case_array(t, "x0_hat"),
                        );
                        check_of_max(&format!("{tag} grad_x_img"), &ev.grad, &r.case_array(t, "grad_x_img"));
                        let rel = (ev.image_loss.unwrap_or(0.0) / r.scalar(t, "loss_img") - 1.0).abs();
                        assert!(rel <= LOSS_REL, "{tag} loss_img rel {rel:e}");
                    }
                    SdsVariant::Latent => {
                        let key = if sample == LatentSample::Posterior { "grad_x_post" } else { "grad_x_mean" };
                        check_of_max(&format!("{tag} {key}"), &ev.grad, &r.case_array(t, key));
                    }
                    SdsVariant::Nfsd => {
                        let err = max_diff(&ev.v[2], &r.case_array(t, "v_null").0, 1);
                        assert!(err <= STAGED_TOL, "{tag} v_null: {err:e}");
                    }
                }
                let stages: Vec<&str> = ev.timings.iter().map(|(n, _)| *n).collect();
                let last = if variant == SdsVariant::Image { "decode" } else { "vjp" };
                assert_eq!(stages, ["encode", "transformer", last, "algebra"]);
            }
            assert!(sds.evaluate(&x, 1000, &noise).is_err(), "t past the schedule is refused");
        }
    }

    #[test]
    fn encoder_vjp_equals_central_differences_of_the_encoder() {
        if !onnxruntime() {
            return;
        }
        let (e, mut n) = networks();
        let x = algebra::encoder_input(&Reference::load().input("x"));
        let mut rng = SplitMix64::new(17);
        let cot_mean: Vec<f32> = (0..e.latent_len()).map(|_| rng.normal_f32()).collect();
        let cot_logvar: Vec<f32> = (0..e.latent_len()).map(|_| rng.normal_f32()).collect();
        let grad = n.encoder_vjp(&x, &cot_mean, &cot_logvar).expect("vjp").grad_frames;
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(&p, &q)| f64::from(p) * f64::from(q)).sum::<f64>();
        // A random direction over every pixel, and one on an 8×8 patch of frame 4.
        let global: Vec<f32> = (0..x.len()).map(|_| rng.normal_f32()).collect();
        let (w, h, f) = (e.width as usize, e.height as usize, e.frames as usize);
        let mut patch = vec![0.0f32; x.len()];
        for c in 0..3 {
            for yy in 20..28 {
                for xx in 40..48 {
                    patch[((c * f + 4) * h + yy) * w + xx] = rng.normal_f32();
                }
            }
        }
        // Central differences D(h) have an O(h²) error (~1e-2 of the derivative at h = 1e-2
        // along the global direction, ‖h·u‖ ≈ 4); Richardson's (4·D(h/2) − D(h))/3 cancels it,
        // leaving O(h⁴). What remains is the f32 rounding of the encoder's outputs, ~1e-4 in
        // the dot products, i.e. ~1e-4/(2h) on the derivative: negligible against the global
        // derivative (~60), but the patch's is ~1, so it takes a larger step (its 192 pixels
        // move the encoder far less than the whole clip does).
        for (name, u, h, tol) in [("global", &global, 1e-2f32, 5e-4), ("8×8 patch", &patch, 0.2, 5e-3)] {
            let mut central = |h: f32| -> f64 {
                let shifted = |s: f32| -> Vec<f32> { x.iter().zip(u.iter()).map(|(&a, &d)| a + s * h * d).collect() };
                let plus = n.encode(&shifted(1.0)).expect("encode +");
                let minus = n.encode(&shifted(-1.0)).expect("encode −");
                (dot(&cot_mean, &plus.mean) - dot(&cot_mean, &minus.mean) + dot(&cot_logvar, &plus.logvar)
                    - dot(&cot_logvar, &minus.logvar))
                    / (2.0 * f64::from(h))
            };
            let (coarse, fine) = (central(h), central(h / 2.0));
            let fd = (4.0 * fine - coarse) / 3.0;
            let vjp = dot(&grad, u);
            let rel = (vjp - fd).abs() / fd.abs().max(1e-12);
            eprintln!(
                "VJP vs finite differences, {name}: ⟨Jᵀc, u⟩ = {vjp:.6e}, Richardson {fd:.6e} (rel {rel:.2e}; central at h/2: {:.2e})",
                (vjp - fine).abs() / fd.abs()
            );
            assert!(rel <= tol, "{name}: relative error {rel:e} > {tol}");
        }
    }

    #[test]
    fn a_graph_whose_io_differs_from_the_manifest_is_refused_by_name() {
        if !onnxruntime() {
            return;
        }
        let (_g, dir) = scratch_copy();
        std::fs::copy(dir.join("vae_decoder.onnx"), dir.join("vae_encoder.onnx")).expect("swap");
        let sha = bevy_splat_weather::bake::sds::manifest::sha256_file(&dir.join("vae_encoder.onnx")).expect("sha");
        let bytes = std::fs::metadata(dir.join("vae_encoder.onnx")).expect("meta").len();
        edit_manifest(&dir, |m| m["files"]["vae_encoder.onnx"] = serde_json::json!({"bytes": bytes, "sha256": sha}));
        let err = VideoSds::open(&dir, VideoSdsOptions::default()).expect_err("swapped graph");
        let msg = err.to_string();
        assert!(matches!(err, VideoSdsError::GraphIo { .. }), "{msg}");
        assert!(msg.contains("graph vae_encoder") && msg.contains("inputs") && msg.contains("[\"frames\"]"), "{msg}");
        assert!(msg.contains("[\"latents\"]"), "{msg}");
    }

    #[test]
    fn guide_is_deterministic_for_a_seed_and_shapes_the_gradient_like_the_clip() {
        if !onnxruntime() {
            return;
        }
        let mut sds = VideoSds::open(&fixture(), VideoSdsOptions::default()).expect("guidance");
        assert_eq!(sds.clip_shape(), Some((9, 96, 64)));
        assert!(sds.describe().starts_with("cogvideox:") && sds.describe().ends_with("cogvideox_tiny"));
        let x = Reference::load().input("x");
        let frames = algebra::tensor_clip(&x, 9, 96 * 64, 1.0);
        let clip = RenderedClip { width: 96, height: 64, first_frame: 1, view: 0, frames: &frames };
        let mut run = |seed: u64| {
            let mut rng = SplitMix64::new(seed);
            let out = sds.guide(&clip, &mut GuidanceStep { progress: 0.25, rng: &mut rng }).expect("guide");
            (out, rng.state())
        };
        let (a, sa) = run(3);
        let (b, sb) = run(3);
        assert_eq!((a.loss.to_bits(), sa), (b.loss.to_bits(), sb));
        assert!(
            a.grad
                .iter()
                .flatten()
                .zip(b.grad.iter().flatten())
                .all(|(p, q)| p.to_array().map(f32::to_bits) == q.to_array().map(f32::to_bits))
        );
        assert_eq!((a.grad.len(), a.grad[0].len()), (9, 96 * 64));
        assert!(a.loss > 0.0 && a.grad.iter().flatten().any(|g| g.length() > 0.0));
        let (c, _) = run(4);
        assert_ne!(a.loss.to_bits(), c.loss.to_bits(), "another seed draws another t and ε");
        let short = RenderedClip { frames: &frames[..5], ..clip };
        let e =
            sds.guide(&short, &mut GuidanceStep { progress: 0.0, rng: &mut SplitMix64::new(0) }).expect_err("short");
        assert!(e.to_string().contains("takes clips of 9 frames at 96×64"), "{e}");
    }
}
