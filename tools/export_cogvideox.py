#!/usr/bin/env python3
"""Export CogVideoX-2B to the fixed-shape ONNX graphs that `splat-weather bake` runs.

The bake distils a video model into the weather dynamics by Video Score Distillation (Let it
Snow's CogVideoX guidance). Rust runs the networks with onnxruntime; this script is the only
place that touches PyTorch. It writes one folder:

    vae_encoder.onnx      frames [1,3,F,H,W] in [-1,1] -> mean, logvar [1,16,F',H/8,W/8]
    vae_encoder_vjp.onnx  frames, cot_mean, cot_logvar -> mean, logvar, grad_frames [1,3,F,H,W]
                          (grad_frames = J_mean^T cot_mean + J_logvar^T cot_logvar, exact)
    transformer.onnx      latents [B,F',16,h,w], timestep int64 [B], text_embeds [B,L,D]
                          -> v_pred [B,F',16,h,w]   (B dynamic: 1, 2 or 3 for CFG / NFSD)
    vae_decoder.onnx      latents [1,16,F',h,w] (unscaled, z / scaling_factor) -> frames [1,3,F,H,W]
    text_positive.npy, text_negative.npy, text_null.npy   float32 [L, D]
    manifest.json         shapes, names, versions, scheduler, sha256 of every file
    reference/            (with --reference) PyTorch reference outputs; see cogvideox/reference.py

The path, step by step:

1. Models. ``--tiny`` builds the real diffusers classes (AutoencoderKLCogVideoX,
   CogVideoXTransformer3DModel) from small configs with deterministic random weights (clip
   9x64x96 -> latents 16x3x8x12, text 8x32); ``--model DIR`` loads a CogVideoX-2B download
   (diffusers layout) in float32, after checking that the folder has every part.
2. The transformer's sin-cos positional embedding is recomputed eagerly for the clip shape (the
   in-forward recomputation exports wrongly), so F', h, w and L are fixed; only B is dynamic.
3. Text: T5 runs once here for the positive, negative and empty prompts (--model); the tiny model
   uses seeded random stand-ins.
4. Export with torch.onnx.export(dynamo=True, opset 18). The encoder VJP is traced first with
   make_fx (fake tensors) through torch.func.vjp into a plain aten graph, with three
   decompositions for ops ONNX lacks. Post-passes: constant-folded equal-valued initializers ->
   ConstantOfShape; doc strings, metadata_props and value_info stripped; weights past ~1.8 GB go
   to external data (<file>.data); onnx.checker full check.
5. Verify: onnxruntime on every graph against the torch models (B = 1, 2, 3 for the transformer)
   and the VJP graph against torch.autograd.grad, on closed-form inputs; any max abs error at or
   above --tolerance aborts the export.
6. With --reference: the Video-SDS (mean and posterior latents), image-space and NFSD guidance
   quantities for t = 500 and 900, plus graph-level outputs, as .npy + reference/manifest.json.
7. Everything is written into a temporary folder next to --out, which replaces --out only when
   all of the above succeeded.

Examples:
    python3 tools/export_cogvideox.py --tiny --out tests/fixtures/cogvideox_tiny
    python3 tools/export_cogvideox.py --model ~/models/CogVideoX-2b --out exports/garden \\
        --prompt-template "Fluffy snowflakes are falling in a {scene_description}, accumulating on surfaces. Photorealistic, high detail" \\
        --scene-description "table with a vase on it in a garden"
    python3 tools/export_cogvideox.py --model ~/models/CogVideoX-2b --check-only

Requires (Python 3.11): torch, diffusers, onnx, onnxruntime, onnxscript, numpy; --model also
transformers + sentencepiece (T5). See tools/README.md.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

sys.dont_write_bytecode = True  # keep tools/cogvideox/ free of __pycache__

DEFAULT_NEGATIVE_PROMPT = "blurry, low quality, distorted, artifacts"
SNOW_PROMPT_TEMPLATE = ("Fluffy snowflakes are falling in a {scene_description}, accumulating on surfaces. "
                        "Photorealistic, high detail")
TINY_SCENE_DESCRIPTION = "garden"
MANIFEST_FORMAT = "bevy_splat_weather.cogvideox"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="See the module docstring and tools/README.md for the whole path.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--tiny", action="store_true",
                     help="tiny random-weight CogVideoX components (test fixtures; nothing downloaded)")
    src.add_argument("--model", type=Path, metavar="DIR",
                     help="a CogVideoX-2B folder in the diffusers layout (vae/, transformer/, text_encoder/, "
                          "tokenizer/, scheduler/)")
    p.add_argument("--out", type=Path, help="export folder (replaced atomically on success)")
    p.add_argument("--check-only", action="store_true",
                   help="with --model: check the folder and the Python packages, then stop")
    p.add_argument("--prompt", help="the positive prompt")
    p.add_argument("--prompt-template",
                   help="a prompt with the literal {scene_description}, filled by --scene-description "
                        f"(default with --scene-description alone: {SNOW_PROMPT_TEMPLATE!r})")
    p.add_argument("--scene-description", help="text put in the template's {scene_description}")
    p.add_argument("--negative-prompt", default=DEFAULT_NEGATIVE_PROMPT)
    p.add_argument("--frames", type=int, default=9, help="clip length, 1 + 4k (default 9)")
    p.add_argument("--height", type=int, help="clip height (default 480 for --model, 64 for --tiny)")
    p.add_argument("--width", type=int, help="clip width (default 720 for --model, 96 for --tiny)")
    p.add_argument("--opset", type=int, default=18,
                   help="ONNX opset; only 18 works with the dynamo exporter (default 18)")
    ref = p.add_mutually_exclusive_group()
    ref.add_argument("--reference", dest="reference", action="store_true", default=None,
                     help="also write PyTorch reference outputs to OUT/reference/ (default on for --tiny)")
    ref.add_argument("--no-reference", dest="reference", action="store_false")
    p.add_argument("--reference-stride", type=int, default=7,
                   help="store the frame-shaped per-case references as flat[::N] (default 7; 1 = full)")
    p.add_argument("--tolerance", type=float, default=1e-4,
                   help="max abs error allowed between onnxruntime and torch (default 1e-4)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for torch and onnxruntime while computing checks and references "
                        "(default 1 for --tiny, so the recorded numbers do not depend on the core count; "
                        "0 = all cores, the default for --model)")
    p.add_argument("--text-device", default=None,
                   help="torch device for the T5 encoder with --model (default: cuda if available, else cpu)")
    args = p.parse_args(argv)

    if args.opset != 18:
        p.error("--opset: only 18 is supported (the dynamo exporter down-converts the transformer's Split "
                "to an invalid opset-17 node)")
    if not args.check_only and args.out is None:
        p.error("--out is required")
    if args.check_only and not args.model:
        p.error("--check-only goes with --model")
    if args.prompt is not None and (args.prompt_template is not None or args.scene_description is not None):
        p.error("give either --prompt or --prompt-template/--scene-description, not both")
    if args.prompt_template is not None:
        if "{scene_description}" not in args.prompt_template:
            p.error("--prompt-template must contain the literal {scene_description}")
        if args.scene_description is None:
            p.error("--prompt-template needs --scene-description")
    if args.model and args.prompt is None and args.scene_description is None and not args.check_only:
        p.error("--model needs --prompt, or --scene-description (with an optional --prompt-template)")
    if args.reference_stride < 1:
        p.error("--reference-stride must be >= 1")
    if args.height is None:
        args.height = 64 if args.tiny else 480
    if args.width is None:
        args.width = 96 if args.tiny else 720
    if args.threads is None:
        args.threads = 1 if args.tiny else 0
    if args.threads < 0:
        p.error("--threads must be >= 0")
    if args.reference is None:
        args.reference = bool(args.tiny)
    if args.tiny and (args.frames, args.height, args.width) != (9, 64, 96):
        p.error("--tiny is fixed at 9x64x96 (its transformer's text/pos-emb sizes are built for 3x8x12 latents)")
    return args


def positive_prompt(args) -> tuple[str, str | None, str | None]:
    """(prompt, template, scene description) as used; template and description are None for --prompt."""
    if args.prompt is not None:
        return args.prompt, None, None
    template = args.prompt_template or SNOW_PROMPT_TEMPLATE
    description = args.scene_description if args.scene_description is not None else TINY_SCENE_DESCRIPTION
    return template.replace("{scene_description}", description), template, description


def library_versions() -> dict:
    import diffusers
    import numpy
    import onnx
    import onnx_ir
    import onnxruntime
    import onnxscript
    import torch
    return {"torch": torch.__version__, "diffusers": diffusers.__version__, "onnx": onnx.__version__,
            "onnxruntime": onnxruntime.__version__, "python": platform.python_version(),
            "onnxscript": onnxscript.__version__, "onnx_ir": onnx_ir.__version__, "numpy": numpy.__version__}


def log(msg: str) -> None:
    print(msg, flush=True)


def check_model_dir(args) -> None:
    """--model dry check: folder parts and configs, plus the packages the export imports."""
    from cogvideox.components import check_model_folder
    check_model_folder(args.model.expanduser())
    missing = [name for name in ("transformers", "sentencepiece") if importlib.util.find_spec(name) is None]
    if missing:
        raise SystemExit(f"error: --model needs the T5 tokenizer/encoder packages ({', '.join(missing)} missing): "
                         "pip install transformers sentencepiece protobuf")


def export(args) -> None:
    import torch

    from cogvideox import components as C
    from cogvideox import onnx_io, reference, schedule, text, vjp

    torch.set_grad_enabled(False)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    onnx_io.ORT_THREADS = args.threads
    versions = library_versions()
    model_dir = args.model.expanduser().resolve() if args.model else None
    C.check_clip_shape(args.frames, args.height, args.width)
    prompt, template, description = positive_prompt(args)
    prompts = {"positive": prompt, "negative": args.negative_prompt, "null": ""}

    out = args.out.expanduser().resolve()
    if out.exists() and not _replaceable(out):
        raise SystemExit(f"error: --out {out} exists and is not an export folder of this tool "
                         f"(no manifest.json with format {MANIFEST_FORMAT!r}); refusing to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    started = time.monotonic()
    try:
        # 1. Text first: T5 (~19 GB in float32) is freed before the video models load.
        if model_dir is not None:
            log("checking the model folder")
            C.check_model_folder(model_dir)
            device = args.text_device or ("cuda" if torch.cuda.is_available() else "cpu")
            log(f"T5 text embeddings on {device}")
            tr_cfg = json.loads((model_dir / "transformer" / "config.json").read_text())
            length = int(tr_cfg.get("max_text_seq_length", 226))
            embeds = text.t5_text_embeddings(model_dir, prompts, length, device, log=log)
            log("loading the CogVideoX VAE and transformer (float32)")
            comps = C.model_components(model_dir, args.frames, args.height, args.width)
        else:
            log("building the tiny random-weight CogVideoX components")
            comps = C.tiny_components()
            embeds = text.tiny_text_embeddings(comps.text_length, comps.text_dim)
        for kind, e in embeds.items():
            if list(e.shape) != [comps.text_length, comps.text_dim]:
                raise RuntimeError(f"{kind} text embedding has shape {list(e.shape)}, the transformer wants "
                                   f"[{comps.text_length}, {comps.text_dim}]")
        text_files = {kind: f"text_{kind}.npy" for kind in ("positive", "negative", "null")}
        for kind, fname in text_files.items():
            onnx_io.save_npy(tmp / fname, embeds[kind])

        # 2. Graphs.
        x = reference.closed_form(comps.frames_shape(), **reference.CLIP_X)
        frames_in = torch.from_numpy(2.0 * x - 1.0)
        lat = torch.zeros(comps.latent_shape())
        encoder, decoder, transformer = C.Encoder(comps.vae), C.Decoder(comps.vae), C.Transformer(comps.transformer)
        graph_infos = {}
        log(f"exporting at clip {comps.frames}x{comps.height}x{comps.width}, latents "
            f"{comps.latent_channels}x{comps.latent_frames}x{comps.latent_height}x{comps.latent_width}, "
            f"text {comps.text_length}x{comps.text_dim} (dynamo, opset {args.opset})")
        t0 = time.monotonic()
        graph_infos["vae_encoder"] = onnx_io.export_graph(
            encoder, (frames_in,), tmp / "vae_encoder.onnx", ["frames"], ["mean", "logvar"], log=log)
        log(f"    {time.monotonic() - t0:.0f} s")
        t0 = time.monotonic()
        gm = vjp.trace_encoder_vjp(encoder, frames_in, lat, lat)
        graph_infos["vae_encoder_vjp"] = onnx_io.export_graph(
            gm, (frames_in, lat.clone(), lat.clone()), tmp / "vae_encoder_vjp.onnx", ["frames", "cot_mean", "cot_logvar"],
            ["mean", "logvar", "grad_frames"], log=log)
        del gm
        log(f"    {time.monotonic() - t0:.0f} s")
        t0 = time.monotonic()
        batch = torch.export.Dim("batch", min=1, max=64)
        example_batch = 2
        graph_infos["transformer"] = onnx_io.export_graph(
            transformer,
            (torch.zeros(comps.transformer_latent_shape(example_batch)),
             torch.full((example_batch,), 500, dtype=torch.int64),
             torch.zeros(example_batch, comps.text_length, comps.text_dim)),
            tmp / "transformer.onnx", ["latents", "timestep", "text_embeds"], ["v_pred"],
            dynamic_shapes={"latents": {0: batch}, "timestep": {0: batch}, "text_embeds": {0: batch}}, log=log)
        log(f"    {time.monotonic() - t0:.0f} s")
        t0 = time.monotonic()
        graph_infos["vae_decoder"] = onnx_io.export_graph(
            decoder, (lat,), tmp / "vae_decoder.onnx", ["latents"], ["frames"], log=log)
        log(f"    {time.monotonic() - t0:.0f} s")

        graphs = {}
        expected = _expected_io(comps)
        for name in ("vae_encoder", "vae_encoder_vjp", "transformer", "vae_decoder"):
            inputs, outputs = onnx_io.graph_io(tmp / f"{name}.onnx")
            graphs[name] = {"file": f"{name}.onnx", "inputs": inputs, "outputs": outputs}
            if len(graph_infos[name]["files"]) > 1:
                graphs[name]["external_data"] = graph_infos[name]["files"][1]
            if (inputs, outputs) != expected[name]:
                raise RuntimeError(f"{name}.onnx has I/O {inputs} -> {outputs}, expected {expected[name]}")

        # 3. Verification (always), then the references.
        log("verifying the graphs with onnxruntime")
        torch_nets = reference.TorchNets(comps)
        ort_nets = reference.OrtNets(tmp)
        errors, graph_outputs = reference.verify_graphs(torch_nets, ort_nets, comps, embeds, args.tolerance,
                                                        log=log)
        sched_cfg = schedule.scheduler_config(model_dir)
        alphas = schedule.alphas_cumprod(sched_cfg)
        if args.reference:
            log("writing the reference outputs")
            reference.write_reference(tmp / "reference", comps, torch_nets, ort_nets, embeds, text_files, alphas,
                                      schedule.ddim_timesteps(sched_cfg, reference.DDIM_STEPS), graph_outputs,
                                      errors, args.reference_stride, args.tolerance, log=log)
        del ort_nets

        # 4. Manifest.
        manifest = {
            "format": MANIFEST_FORMAT,
            "format_version": 1,
            "source": "model" if model_dir is not None else "tiny",
            "model_dir": str(model_dir) if model_dir is not None else None,
            "versions": versions,
            "frames": comps.frames, "height": comps.height, "width": comps.width,
            "latent_channels": comps.latent_channels, "latent_frames": comps.latent_frames,
            "latent_height": comps.latent_height, "latent_width": comps.latent_width,
            "text_length": comps.text_length, "text_dim": comps.text_dim,
            "latent_scaling": comps.scaling_factor,
            "prompt": prompts["positive"], "negative_prompt": prompts["negative"], "null_prompt": "",
            "prompt_template": template,
            "scene_description": description,
            "text_embeddings_source": ("T5 encoder of model_dir (float32, padded to text_length)"
                                       if model_dir is not None else
                                       "seeded N(0,1) stand-ins for T5 (torch.Generator seeds in text_embedding_seeds)"),
            "scheduler": sched_cfg,
            "opset": args.opset,
            "graphs": graphs,
            "text_embeddings": text_files,
            "verification": {"tolerance": args.tolerance, "ort_vs_torch_max_abs_err": errors},
            "reference": "reference/manifest.json" if args.reference else None,
        }
        if model_dir is None:
            manifest["text_embedding_seeds"] = dict(text.TINY_TEXT_SEEDS)
            manifest["tiny"] = {"vae_config": _jsonable(C.TINY_VAE_CONFIG), "vae_seed": C.TINY_VAE_SEED,
                                "transformer_config": _jsonable(C.TINY_TRANSFORMER_CONFIG),
                                "transformer_seed": C.TINY_TRANSFORMER_SEED,
                                "reinit": "N(0,1)/sqrt(fan_in) for matrices and kernels, 1+0.1*N(0,1) for "
                                          "1-D norm scales, 0.05*N(0,1) for biases"}
        manifest["files"] = _file_table(tmp)
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")

        # 5. Swap the finished folder in.
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    total = sum(f["bytes"] for f in manifest["files"].values())
    log(f"wrote {out} ({len(manifest['files'])} files, {total:,} bytes) in {time.monotonic() - started:.0f} s")


def _replaceable(out: Path) -> bool:
    if out.is_dir() and not any(out.iterdir()):
        return True
    try:
        return json.loads((out / "manifest.json").read_text()).get("format") == MANIFEST_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _jsonable(cfg: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()}


def _file_table(folder: Path) -> dict:
    from cogvideox import onnx_io
    table = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path != folder / "manifest.json":
            rel = path.relative_to(folder).as_posix()
            table[rel] = {"bytes": path.stat().st_size, "sha256": onnx_io.sha256(path)}
    return table


def _expected_io(comps) -> dict:
    def io(name, shape, dtype="float32"):
        return {"name": name, "shape": list(shape), "dtype": dtype}

    frames = comps.frames_shape()
    lat = comps.latent_shape()
    tr_lat = comps.transformer_latent_shape(-1)
    return {
        "vae_encoder": ([io("frames", frames)], [io("mean", lat), io("logvar", lat)]),
        "vae_encoder_vjp": ([io("frames", frames), io("cot_mean", lat), io("cot_logvar", lat)],
                            [io("mean", lat), io("logvar", lat), io("grad_frames", frames)]),
        "transformer": ([io("latents", tr_lat), io("timestep", [-1], "int64"),
                         io("text_embeds", [-1, comps.text_length, comps.text_dim])],
                        [io("v_pred", tr_lat)]),
        "vae_decoder": ([io("latents", lat)], [io("frames", frames)]),
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    if args.model:
        from cogvideox.components import ModelFolderError
        try:
            check_model_dir(args)
        except ModelFolderError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        if args.check_only:
            print(f"{args.model}: all parts present (vae, transformer, text_encoder, tokenizer, scheduler)")
            return 0
    export(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
