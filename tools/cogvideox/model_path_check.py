#!/usr/bin/env python3
"""Exercise the --model path of export_cogvideox.py without downloading CogVideoX-2B.

Builds a stand-in model folder in the diffusers layout from tiny parts: the tiny VAE, a tiny
transformer whose config keeps CogVideoX-2B's sample_frames/height/width (49/60/90, so the
positional-embedding retargeting is exercised), the CogVideoX-2B scheduler config, a random
1-layer T5 encoder with d_model = 32 and a sentencepiece tokenizer trained on a few sentences.
Then it checks:

1. ``--check-only`` accepts the folder and names the missing part of an incomplete copy;
2. the retargeted transformer equals diffusers' own in-forward recomputation of the embedding;
3. a full ``--model`` export at 9x64x96 (weights forced to external data to exercise that path)
   passes the exporter's onnxruntime / autograd verification and writes a consistent manifest.

Usage: python3 tools/cogvideox/model_path_check.py   (needs transformers + sentencepiece)
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

TOOLS = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(TOOLS))
sys.dont_write_bytecode = True

import numpy as np  # noqa: E402
import torch  # noqa: E402
from diffusers import AutoencoderKLCogVideoX, CogVideoXDDIMScheduler, CogVideoXTransformer3DModel  # noqa: E402

from cogvideox import components as C  # noqa: E402
from cogvideox import schedule  # noqa: E402

CORPUS = [
    "Fluffy snowflakes are falling in a garden, accumulating on surfaces.",
    "Photorealistic, high detail. Blurry, low quality, distorted, artifacts.",
    "Rain falling in a street, wettening the surfaces. A sandstorm engulfs the truck.",
    "Fog moving across the playground, a table with a vase on it in a garden.",
]


def build_folder(root: Path) -> None:
    import sentencepiece as spm
    from transformers import T5Config, T5EncoderModel, T5Tokenizer

    torch.manual_seed(0)
    vae = AutoencoderKLCogVideoX(**C.TINY_VAE_CONFIG)
    C.reinit_(vae, C.TINY_VAE_SEED)
    vae.save_pretrained(root / "vae")
    cfg = dict(C.TINY_TRANSFORMER_CONFIG, sample_frames=49, sample_height=60, sample_width=90)
    transformer = CogVideoXTransformer3DModel(**cfg)
    C.reinit_(transformer, C.TINY_TRANSFORMER_SEED)
    transformer.save_pretrained(root / "transformer")
    sched = schedule.COGVIDEOX_2B_SCHEDULER
    CogVideoXDDIMScheduler(**{k: sched[k] for k in schedule.SCHEDULER_KEYS}).save_pretrained(root / "scheduler")

    tok_dir = root / "tokenizer"
    tok_dir.mkdir(parents=True)
    corpus = root / "corpus.txt"
    corpus.write_text("\n".join(CORPUS * 4) + "\n")
    spm.SentencePieceTrainer.train(input=str(corpus), model_prefix=str(tok_dir / "spiece"), vocab_size=60,
                                   pad_id=0, eos_id=1, unk_id=2, bos_id=-1, model_type="unigram",
                                   minloglevel=2)
    (tok_dir / "spiece.vocab").unlink()
    corpus.unlink()
    tokenizer = T5Tokenizer(vocab_file=str(tok_dir / "spiece.model"), extra_ids=0, legacy=True)
    tokenizer.save_pretrained(tok_dir)
    torch.manual_seed(7)
    t5 = T5EncoderModel(T5Config(vocab_size=len(tokenizer), d_model=32, d_kv=8, d_ff=64, num_layers=1,
                                 num_heads=4, feed_forward_proj="gated-gelu"))
    t5.save_pretrained(root / "text_encoder")


def run_exporter(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOLS / "export_cogvideox.py"), *args], capture_output=True,
                          text=True)


def check_retarget(root: Path) -> None:
    comps = C.model_components(root, 9, 64, 96)
    fresh = CogVideoXTransformer3DModel.from_pretrained(root, subfolder="transformer").eval()
    gen = torch.Generator().manual_seed(3)
    lat = torch.randn(comps.transformer_latent_shape(2), generator=gen)
    txt = torch.randn(2, comps.text_length, comps.text_dim, generator=gen)
    ts = torch.tensor([500, 900])
    with torch.no_grad():
        a = C.Transformer(comps.transformer)(lat, ts, txt)
        b = fresh(hidden_states=lat, encoder_hidden_states=txt, timestep=ts, return_dict=False)[0]
    err = (a - b).abs().max().item()
    print(f"retargeted pos-emb vs diffusers' in-forward recomputation: max abs diff {err:.3e}")
    assert err == 0.0, err


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="cogvideox-model-check-") as tmp:
        root = Path(tmp) / "CogVideoX-stand-in"
        build_folder(root)

        ok = run_exporter("--model", str(root), "--check-only")
        print(ok.stdout.strip(), ok.stderr.strip())
        assert ok.returncode == 0, ok.stderr
        broken = Path(tmp) / "broken"
        shutil.copytree(root, broken)
        shutil.rmtree(broken / "tokenizer")
        (broken / "vae" / "diffusion_pytorch_model.safetensors").unlink()
        bad = run_exporter("--model", str(broken), "--check-only")
        print(bad.stderr.strip())
        assert bad.returncode == 2 and "tokenizer" in bad.stderr and "diffusion_pytorch_model" in bad.stderr

        check_retarget(root)

        out = Path(tmp) / "export"
        code = (
            "import sys; sys.path.insert(0, %r); sys.argv = ['export_cogvideox.py'] + %r\n"
            "from cogvideox import onnx_io; onnx_io.EXTERNAL_DATA_THRESHOLD = 100_000\n"
            "import runpy; runpy.run_path(%r, run_name='__main__')\n"
        ) % (str(TOOLS), ["--model", str(root), "--out", str(out), "--height", "64", "--width", "96",
                          "--prompt-template", "Snow falls on a {scene_description}.",
                          "--scene-description", "garden", "--reference"],
             str(TOOLS / "export_cogvideox.py"))
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        print("\n".join(line for line in res.stdout.splitlines()))
        if res.returncode != 0:
            print(res.stderr[-4000:])
            return 1
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["source"] == "model" and manifest["model_dir"] == str(root.resolve())
        assert manifest["prompt"] == "Snow falls on a garden."
        assert manifest["scheduler"]["class"] == "CogVideoXDDIMScheduler"
        for name, g in manifest["graphs"].items():
            assert "external_data" in g, f"{name}: expected external data in this check"
            assert g["external_data"] in manifest["files"], name
        for fname, info in manifest["files"].items():
            assert (out / fname).stat().st_size == info["bytes"], fname
        emb = np.load(out / "text_positive.npy")
        assert emb.shape == (8, 32) and emb.dtype == np.float32
        print("model path check: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
