"""Reference outputs for the Rust side: closed-form inputs, the guidance algebra, graph checks.

Inputs are closed-form so a test can rebuild them without storage:
``x.flat[i] = offset + scale*sin(a*i + b)``, computed in float64, cast to float32, C order.

Conventions (what the Rust tests must reproduce):

- Every network (the torch models, not the ONNX graphs) runs in float32; its inputs are the
  float64 quantities below rounded to float32 (frames 2x-1, zt, z0_hat/k, cotangents).
- All other algebra is float64 numpy on those float32 network outputs; arrays are stored as
  float32 and scalars (losses, alpha-bars) as float64 JSON numbers.
- Latents are in the VAE layout [1,16,F',h,w]; they are permuted to the transformer layout
  [B,F',16,h,w] for the DiT and back.

Per timestep t, with k the VAE scaling factor, s the guidance scale, F the pixel frame count and
ab = alphas_cumprod[t]:

    mean, logvar = E(2x - 1)
    z_mean = k mean ;  z_post = k (mean + exp(0.5 logvar) eps_post)
    zt     = f32(sqrt(ab) z + sqrt(1-ab) eps)            (rounded: it is a network input)
    v_neg, v_pos, v_null = DiT(zt, t, e_neg / e_pos / e_null)
    v_hat  = v_pos + s (v_pos - v_neg)
    z0_hat = sqrt(ab) zt - sqrt(1-ab) v_hat
    g      = (1-ab) (z - z0_hat) ;  loss = 0.5 sum(g^2) / F ;  dL/dz = g / F
    cot_mean = k dL/dz ;  cot_logvar = k dL/dz * eps_post * 0.5 exp(0.5 logvar)  (posterior; 0 for mean)
    grad_x = 2 VJP_E(2x-1; cot_mean, cot_logvar)                                   (torch.autograd.grad)
    image space (mean mode): x0_hat = clamp((D(f32(z0_hat / k)) + 1) / 2, 0, 1)
        grad_x_img = lam sqrt(ab (1-ab)) (x - x0_hat) / F ;  loss_img = 0.5 lam sqrt(ab (1-ab)) sum((x - x0_hat)^2) / F
    NFSD (mean mode): eps_hat(v) = sqrt(ab) v + sqrt(1-ab) zt
        d_C = eps_hat(v_pos) - eps_hat(v_null)
        d_D = eps_hat(v_null) if t < 200 else eps_hat(v_null) - eps_hat(v_neg)
        g_nfsd = (1-ab) sqrt((1-ab)/ab) (d_D + s d_C) ;  loss_nfsd = 0.5 sum(g_nfsd^2) / F
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from . import components as C
from . import onnx_io
from .vjp import autograd_vjp

GUIDANCE_SCALE = 100.0
LAMBDA_IMG = 1.0
NFSD_SMALL_T = 200
TIMESTEPS = (500, 900)
DDIM_STEPS = 50

# Closed-form input parameters (offset, scale, a, b).
CLIP_X = dict(offset=0.5, scale=0.4, a=0.37, b=0.1)
EPS = dict(offset=0.0, scale=1.3, a=0.71, b=0.3)
EPS_POST = dict(offset=0.0, scale=1.1, a=0.53, b=0.7)
VJP_COT_MEAN = dict(offset=0.0, scale=0.9, a=0.29, b=0.2)
VJP_COT_LOGVAR = dict(offset=0.0, scale=0.9, a=0.41, b=0.2)
DECODER_LATENT = dict(offset=0.0, scale=1.0, a=0.61, b=0.4)
TRANSFORMER_LATENT = dict(offset=0.0, scale=1.0, a=0.43, b=0.5)
TRANSFORMER_TIMESTEPS = [500, 900]


def closed_form(shape, offset, scale, a, b) -> np.ndarray:
    n = math.prod(shape)
    i = np.arange(n, dtype=np.float64)
    return (offset + scale * np.sin(a * i + b)).astype(np.float32).reshape(shape)


def spec(params: dict, shape) -> dict:
    return {**params, "shape": list(shape)}


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(_f32(a)))


def to_dit(z: np.ndarray) -> np.ndarray:
    """[B,C,F,H,W] -> [B,F,C,H,W]."""
    return np.ascontiguousarray(np.transpose(z, (0, 2, 1, 3, 4)))


def from_dit(v: np.ndarray) -> np.ndarray:
    """[B,F,C,H,W] -> [B,C,F,H,W]."""
    return np.ascontiguousarray(np.transpose(v, (0, 2, 1, 3, 4)))


def max_abs(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


class TorchNets:
    """The float32 torch models behind the references."""

    def __init__(self, comps: C.Components):
        self.comps = comps
        self.encoder = C.Encoder(comps.vae).eval()
        self.decoder = C.Decoder(comps.vae).eval()
        self.transformer = C.Transformer(comps.transformer).eval()

    def encode(self, frames):
        with torch.no_grad():
            mean, logvar = self.encoder(_t(frames))
        return mean.numpy(), logvar.numpy()

    def decode(self, latents):
        with torch.no_grad():
            return self.decoder(_t(latents)).numpy()

    def dit(self, zt_vae_layout, t: list[int], text: np.ndarray):
        """zt [1,C,F,H,W] (repeated over the batch of texts) -> v [B,C,F,H,W]."""
        batch = text.shape[0]
        lat = np.repeat(to_dit(_f32(zt_vae_layout)), batch, axis=0)
        with torch.no_grad():
            v = self.transformer(_t(lat), torch.tensor(t, dtype=torch.int64), _t(text)).numpy()
        return from_dit(v)

    def dit_raw(self, lat, t, text):
        with torch.no_grad():
            return self.transformer(_t(lat), torch.tensor(t, dtype=torch.int64), _t(text)).numpy()

    def vjp(self, frames, cot_mean, cot_logvar):
        _, _, grad = autograd_vjp(self.encoder, _t(frames), _t(cot_mean), _t(cot_logvar))
        return grad.numpy()


class OrtNets:
    """The same interface on the exported ONNX graphs (used to verify and to size tolerances)."""

    def __init__(self, folder: Path):
        self.enc = onnx_io.session(folder / "vae_encoder.onnx")
        self.vjp_sess = onnx_io.session(folder / "vae_encoder_vjp.onnx")
        self.tr = onnx_io.session(folder / "transformer.onnx")
        self.dec = onnx_io.session(folder / "vae_decoder.onnx")

    def encode(self, frames):
        out = onnx_io.run(self.enc, {"frames": _f32(frames)})
        return out["mean"], out["logvar"]

    def decode(self, latents):
        return onnx_io.run(self.dec, {"latents": _f32(latents)})["frames"]

    def dit(self, zt_vae_layout, t, text):
        batch = text.shape[0]
        lat = np.repeat(to_dit(_f32(zt_vae_layout)), batch, axis=0)
        return from_dit(self.dit_raw(lat, t, text))

    def dit_raw(self, lat, t, text):
        return onnx_io.run(self.tr, {"latents": _f32(lat), "timestep": np.asarray(t, np.int64),
                                     "text_embeds": _f32(text)})["v_pred"]

    def vjp_full(self, frames, cot_mean, cot_logvar):
        return onnx_io.run(self.vjp_sess, {"frames": _f32(frames), "cot_mean": _f32(cot_mean),
                                           "cot_logvar": _f32(cot_logvar)})

    def vjp(self, frames, cot_mean, cot_logvar):
        return self.vjp_full(frames, cot_mean, cot_logvar)["grad_frames"]


def guidance_case(nets, t: int, ab: float, x, mean, logvar, eps, eps_post, text: dict, k: float,
                  frames: int) -> tuple[dict, dict]:
    """The algebra of the module docstring for one timestep. Returns (arrays, scalars)."""
    x64 = x.astype(np.float64)
    mean64, logvar64 = mean.astype(np.float64), logvar.astype(np.float64)
    eps64, eps_post64 = eps.astype(np.float64), eps_post.astype(np.float64)
    std64 = np.exp(0.5 * logvar64)
    sa, sb = math.sqrt(ab), math.sqrt(1.0 - ab)
    texts = np.stack([text["negative"], text["positive"], text["null"]])
    frames_in = _f32(2.0 * x64 - 1.0)
    arrays, scalars = {}, {"t": t, "ab_t": ab}
    for mode in ("mean", "post"):
        z = k * mean64 if mode == "mean" else k * (mean64 + std64 * eps_post64)
        zt = _f32(sa * z + sb * eps64).astype(np.float64)
        v = nets.dit(zt, [t] * (3 if mode == "mean" else 2), texts if mode == "mean" else texts[:2])
        v_neg, v_pos = v[0:1].astype(np.float64), v[1:2].astype(np.float64)
        v_hat = v_pos + GUIDANCE_SCALE * (v_pos - v_neg)
        z0_hat = sa * zt - sb * v_hat
        g = (1.0 - ab) * (z - z0_hat)
        scalars[f"loss_{mode}"] = float(0.5 * np.sum(g * g) / frames)
        dl_dz = g / frames
        cot_mean = k * dl_dz
        cot_logvar = k * dl_dz * eps_post64 * 0.5 * std64 if mode == "post" else np.zeros_like(dl_dz)
        grad_x = 2.0 * nets.vjp(frames_in, _f32(cot_mean), _f32(cot_logvar)).astype(np.float64)
        arrays[f"g_{mode}"] = g
        arrays[f"grad_x_{mode}"] = grad_x
        if mode == "post":
            arrays["v_pos_post"], arrays["v_neg_post"] = v_pos, v_neg
            continue
        v_null = v[2:3].astype(np.float64)
        arrays["v_pos"], arrays["v_neg"], arrays["v_null"] = v_pos, v_neg, v_null
        # Image space: decode the one-step estimate and compare frames.
        decoded = nets.decode(_f32(z0_hat / k)).astype(np.float64)
        x0_hat = np.clip((decoded + 1.0) / 2.0, 0.0, 1.0)
        w_img = LAMBDA_IMG * math.sqrt(ab * (1.0 - ab))
        arrays["x0_hat"] = x0_hat
        arrays["grad_x_img"] = w_img * (x64 - x0_hat) / frames
        scalars["loss_img"] = float(0.5 * w_img * np.sum((x64 - x0_hat) ** 2) / frames)
        # NFSD from epsilon-predictions.

        def eps_hat(vv):
            return sa * vv + sb * zt

        d_c = eps_hat(v_pos) - eps_hat(v_null)
        d_d = eps_hat(v_null) if t < NFSD_SMALL_T else eps_hat(v_null) - eps_hat(v_neg)
        g_nfsd = (1.0 - ab) * math.sqrt((1.0 - ab) / ab) * (d_d + GUIDANCE_SCALE * d_c)
        arrays["g_nfsd"] = g_nfsd
        scalars["loss_nfsd"] = float(0.5 * np.sum(g_nfsd * g_nfsd) / frames)
        scalars["nfsd_branch"] = "t < 200: d_D = eps_hat(v_null)" if t < NFSD_SMALL_T else \
            "t >= 200: d_D = eps_hat(v_null) - eps_hat(v_neg)"
    return arrays, scalars


# Arrays shaped like the clip (stored subsampled when a stride is given).
FRAME_SHAPED = ("grad_x_mean", "grad_x_post", "x0_hat", "grad_x_img")
CASE_ARRAYS = ("v_pos", "v_neg", "v_null", "v_pos_post", "v_neg_post", "g_mean", "g_post", "g_nfsd",
               "grad_x_mean", "grad_x_post", "x0_hat", "grad_x_img")


class Writer:
    def __init__(self, folder: Path):
        self.folder = folder
        self.arrays = {}

    def save(self, name: str, array: np.ndarray, stride: int = 1, note: str | None = None) -> str:
        arr = _f32(array)
        entry = {"file": f"{name}.npy", "shape": list(arr.shape), "dtype": "float32",
                 "max_abs": float(np.abs(arr).max())}
        if stride > 1:
            stored = arr.reshape(-1)[::stride]
            entry["subsample"] = {"of_shape": list(arr.shape), "flat_start": 0, "flat_stride": stride,
                                  "count": int(stored.size),
                                  "meaning": "stored[j] = full.flat[j*flat_stride] (C order)"}
            entry["shape"] = [int(stored.size)]
            arr = stored
        if note:
            entry["note"] = note
        onnx_io.save_npy(self.folder / entry["file"], arr)
        self.arrays[name] = entry
        return entry["file"]


def verify_graphs(torch_nets: TorchNets, ort_nets: OrtNets, comps: C.Components, text: dict, tolerance: float,
                  log=print) -> tuple[dict, dict]:
    """ORT vs torch on each graph, VJP graph vs torch.autograd.grad; raise if any error >= tolerance.

    Returns (errors, graph-level outputs computed by torch).
    """
    x = closed_form(comps.frames_shape(), **CLIP_X)
    frames_in = _f32(2.0 * x.astype(np.float64) - 1.0)
    lat_shape = comps.latent_shape()
    errors, outputs = {}, {}

    mean, logvar = torch_nets.encode(frames_in)
    o_mean, o_logvar = ort_nets.encode(frames_in)
    errors["vae_encoder"] = {"mean": max_abs(mean, o_mean), "logvar": max_abs(logvar, o_logvar)}
    outputs["mean"], outputs["logvar"] = mean, logvar

    cot_mean = closed_form(lat_shape, **VJP_COT_MEAN)
    cot_logvar = closed_form(lat_shape, **VJP_COT_LOGVAR)
    a_mean, a_logvar, a_grad = autograd_vjp(torch_nets.encoder, _t(frames_in), _t(cot_mean), _t(cot_logvar))
    o = ort_nets.vjp_full(frames_in, cot_mean, cot_logvar)
    errors["vae_encoder_vjp"] = {"mean": max_abs(a_mean.numpy(), o["mean"]),
                                 "logvar": max_abs(a_logvar.numpy(), o["logvar"]),
                                 "grad_frames": max_abs(a_grad.numpy(), o["grad_frames"]),
                                 "grad_frames_max_abs": float(np.abs(a_grad.numpy()).max())}
    outputs["vjp_grad_frames"] = a_grad.numpy()
    # The mean-only cotangent (the recipe's case) separately: cot_logvar = 0.
    zeros = np.zeros(lat_shape, np.float32)
    _, _, a_grad0 = autograd_vjp(torch_nets.encoder, _t(frames_in), _t(cot_mean), _t(zeros))
    errors["vae_encoder_vjp"]["grad_frames_cot_logvar_zero"] = max_abs(
        a_grad0.numpy(), ort_nets.vjp(frames_in, cot_mean, zeros))

    dec_in = closed_form(lat_shape, **DECODER_LATENT)
    dec = torch_nets.decode(dec_in)
    errors["vae_decoder"] = {"frames": max_abs(dec, ort_nets.decode(dec_in))}
    outputs["decoder_frames"] = dec

    errors["transformer"] = {}
    for batch in (1, 2, 3):
        lat = closed_form(comps.transformer_latent_shape(batch), **TRANSFORMER_LATENT)
        ts = (TRANSFORMER_TIMESTEPS * 2)[:batch]
        rows = [text["negative"], text["positive"], text["null"]][:batch]
        txt = np.stack(rows)
        v = torch_nets.dit_raw(lat, ts, txt)
        errors["transformer"][f"v_pred_batch{batch}"] = max_abs(v, ort_nets.dit_raw(lat, ts, txt))
        if batch == 2:
            outputs["transformer_v_pred"] = v

    worst = []
    for graph, errs in errors.items():
        for name, err in errs.items():
            if name.endswith("_max_abs"):
                continue
            log(f"  ORT vs torch  {graph:16s} {name:28s} max abs err {err:.3e}")
            if not err < tolerance:
                worst.append(f"{graph}.{name} = {err:.3e}")
    if worst:
        raise RuntimeError(f"exported graphs disagree with torch (tolerance {tolerance:g}): " + ", ".join(worst))
    return errors, outputs


def write_reference(folder: Path, comps: C.Components, torch_nets: TorchNets, ort_nets: OrtNets, text: dict,
                    text_files: dict, alphas: np.ndarray, ddim_50: list[int], graph_outputs: dict,
                    graph_errors: dict, stride: int, tolerance: float, log=print) -> dict:
    """Compute every reference of the module docstring and write folder/ (npy + manifest.json)."""
    folder.mkdir(parents=True, exist_ok=True)
    k = comps.scaling_factor
    frames = comps.frames
    lat_shape = comps.latent_shape()
    x = closed_form(comps.frames_shape(), **CLIP_X)
    eps = closed_form(lat_shape, **EPS)
    eps_post = closed_form(lat_shape, **EPS_POST)
    w = Writer(folder)

    mean, logvar = graph_outputs["mean"], graph_outputs["logvar"]
    w.save("mean", mean)
    w.save("logvar", logvar)

    cases, ort_diffs = [], {}
    for t in TIMESTEPS:
        ab = float(alphas[t])
        arrays, scalars = guidance_case(torch_nets, t, ab, x, mean, logvar, eps, eps_post, text, k, frames)
        # The same algebra on the ONNX graphs: how far a faithful ORT implementation lands.
        o_mean, o_logvar = ort_nets.encode(_f32(2.0 * x.astype(np.float64) - 1.0))
        o_arrays, o_scalars = guidance_case(ort_nets, t, ab, x, o_mean, o_logvar, eps, eps_post, text, k, frames)
        diffs = {name: max_abs(arrays[name], o_arrays[name]) for name in CASE_ARRAYS}
        for key in ("loss_mean", "loss_post", "loss_img", "loss_nfsd"):
            diffs[key + "_rel"] = abs(scalars[key] - o_scalars[key]) / max(abs(scalars[key]), 1e-30)
        ort_diffs[f"t{t}"] = diffs
        files = {}
        for name in CASE_ARRAYS:
            files[name] = w.save(f"{name}_t{t}", arrays[name], stride=stride if name in FRAME_SHAPED else 1)
        scalars["arrays"] = {name: f"{name}_t{t}" for name in CASE_ARRAYS}
        cases.append(scalars)
        log(f"  reference t={t}: ab={ab:.6g} loss_mean={scalars['loss_mean']:.6g} "
            f"loss_post={scalars['loss_post']:.6g} loss_img={scalars['loss_img']:.6g} "
            f"loss_nfsd={scalars['loss_nfsd']:.6g}")
        log("    ORT-pipeline vs torch-pipeline max abs diff: " +
            ", ".join(f"{n} {d:.2e}" for n, d in diffs.items()))

    w.save("vjp_grad_frames", graph_outputs["vjp_grad_frames"])
    w.save("decoder_frames", graph_outputs["decoder_frames"])
    w.save("transformer_v_pred", graph_outputs["transformer_v_pred"])

    (folder / "alphas_cumprod.json").write_text(json.dumps([float(a) for a in alphas]) + "\n")

    frames_input = "2*x - 1 (float64, rounded to float32), x = inputs.x"
    manifest = {
        "format": "bevy_splat_weather.cogvideox.reference",
        "format_version": 1,
        "conventions": {
            "closed_form": "v.flat[i] = offset + scale*sin(a*i + b), i = 0..n-1, computed in float64, "
                           "cast to float32, C order",
            "networks": "float32 torch models (not the ONNX graphs); their inputs are the float64 "
                        "quantities rounded to float32 (frames 2x-1, zt, z0_hat/k, cot_mean, cot_logvar)",
            "algebra": "float64 numpy on the float32 network outputs; arrays stored as float32 "
                       "little-endian .npy (format 1.0, C order), scalars as float64 JSON numbers",
            "zt": "zt = float32(sqrt(ab)*z + sqrt(1-ab)*eps); z0_hat, eps_hat use this rounded zt",
            "latent_layout": "latents [1,C,F',h,w] (VAE layout); permuted to [B,F',C,h,w] for the DiT and back",
            "v_rows": "v_* are DiT outputs for zt of z_mean (v_pos_post/v_neg_post: for zt of z_post), "
                      "stored in the VAE layout [1,16,F',h,w]",
            "grad_x": "dL/dx of the clip x in [0,1]: 2 * VJP of the encoder at 2x-1 "
                      "(torch.autograd.grad), cot_mean = k*g/F, cot_logvar = k*g/F*eps_post*0.5*exp(0.5*logvar) "
                      "in posterior mode, 0 in mean mode",
            "sds": "v_hat = v_pos + s*(v_pos - v_neg); z0_hat = sqrt(ab)*zt - sqrt(1-ab)*v_hat; "
                   "g = (1-ab)*(z - z0_hat); loss = 0.5*sum(g^2)/F",
            "image_space": "x0_hat = clamp((D(float32(z0_hat/k)) + 1)/2, 0, 1) (mean mode); "
                           "grad_x_img = lambda_img*sqrt(ab*(1-ab))*(x - x0_hat)/F; "
                           "loss_img = 0.5*lambda_img*sqrt(ab*(1-ab))*sum((x - x0_hat)^2)/F",
            "nfsd": "eps_hat(v) = sqrt(ab)*v + sqrt(1-ab)*zt; d_C = eps_hat(v_pos) - eps_hat(v_null); "
                    "d_D = eps_hat(v_null) if t < 200 else eps_hat(v_null) - eps_hat(v_neg); "
                    "g_nfsd = (1-ab)*sqrt((1-ab)/ab)*(d_D + s*d_C); loss_nfsd = 0.5*sum(g_nfsd^2)/F (mean mode)",
            "subsample": f"frame-shaped per-case arrays ({', '.join(FRAME_SHAPED)}) are stored as "
                         f"full.flat[::{stride}] to keep the fixture small (entry 'subsample' in arrays); "
                         "the graph-level references are stored in full",
        },
        "guidance_scale": GUIDANCE_SCALE,
        "lambda_img": LAMBDA_IMG,
        "nfsd_small_t_threshold": NFSD_SMALL_T,
        "frames": frames,
        "latent_scaling": k,
        "timesteps": list(TIMESTEPS),
        "inputs": {
            "x": spec(CLIP_X, comps.frames_shape()),
            "eps": spec(EPS, lat_shape),
            "eps_post": spec(EPS_POST, lat_shape),
        },
        "text_embeddings": {kind: "../" + f for kind, f in text_files.items()},
        "alphas_cumprod_file": "alphas_cumprod.json",
        "alphas_cumprod_source": "diffusers CogVideoXDDIMScheduler(...).alphas_cumprod, float64, 1000 values",
        "ddim_trailing_timesteps_50": ddim_50,
        "cases": cases,
        "graph_references": {
            "vae_encoder": {"inputs": {"frames": frames_input},
                            "outputs": {"mean": "mean", "logvar": "logvar"}},
            "vae_encoder_vjp": {"inputs": {"frames": frames_input,
                                           "cot_mean": spec(VJP_COT_MEAN, lat_shape),
                                           "cot_logvar": spec(VJP_COT_LOGVAR, lat_shape)},
                                "outputs": {"mean": "mean", "logvar": "logvar", "grad_frames": "vjp_grad_frames"},
                                "note": "grad_frames from torch.autograd.grad of the torch encoder"},
            "vae_decoder": {"inputs": {"latents": spec(DECODER_LATENT, lat_shape)},
                            "outputs": {"frames": "decoder_frames"}},
            "transformer": {"inputs": {"latents": spec(TRANSFORMER_LATENT, comps.transformer_latent_shape(2)),
                                       "timestep": TRANSFORMER_TIMESTEPS,
                                       "text_embeds": "rows [negative, positive] of the text embeddings"},
                            "outputs": {"v_pred": "transformer_v_pred"}},
        },
        "arrays": w.arrays,
        "verification": {
            "tolerance": tolerance,
            "ort_vs_torch_max_abs_err": graph_errors,
            "ort_pipeline_vs_reference_max_abs_diff": ort_diffs,
            "ort_pipeline_note": "the same algebra with every network replaced by its ONNX graph "
                                 "(onnxruntime CPU, default options). s = 100 amplifies the ~4e-6 DiT "
                                 "differences about 100x in g, g_nfsd, grad_x and x0_hat, so an end-to-end "
                                 "comparison needs ~1e-3 absolute (or ~5e-4 of max_abs); a staged test that "
                                 "feeds the stored v_*, g_* and mean/logvar into the next step sees only the "
                                 "graph-level errors (~1e-5)",
        },
    }
    files = {}
    for path in sorted(folder.iterdir()):
        if path.name == "manifest.json":
            continue
        files[path.name] = {"bytes": path.stat().st_size, "sha256": onnx_io.sha256(path)}
    manifest["files"] = files
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest
