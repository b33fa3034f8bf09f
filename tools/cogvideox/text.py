"""Text embeddings for the three prompts the bake needs: positive, negative and null ("").

- Real model: the folder's T5 encoder (text_encoder/ + tokenizer/) runs once here, exactly as
  diffusers' CogVideoXPipeline._get_t5_prompt_embeds does: pad to max_length = the transformer's
  max_text_seq_length (226), truncate, special tokens on, no attention mask; the last hidden
  state [L, 4096] is stored in float32. The Rust side never runs T5.
- Tiny model: there is no T5 for a 32-d text space, so each embedding is a seeded N(0,1) tensor
  [L, D] standing in for it (seeds in TINY_TEXT_SEEDS).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

TINY_TEXT_SEEDS = {"positive": 2, "negative": 3, "null": 4}


def tiny_text_embeddings(length: int, dim: int) -> dict[str, np.ndarray]:
    out = {}
    for kind, seed in TINY_TEXT_SEEDS.items():
        gen = torch.Generator().manual_seed(seed)
        out[kind] = torch.randn((length, dim), generator=gen, dtype=torch.float32).numpy()
    return out


def t5_text_embeddings(model_dir: Path, prompts: dict[str, str], length: int, device: str,
                       log=print) -> dict[str, np.ndarray]:
    """Run the folder's T5 encoder on each prompt; returns {kind: float32 [length, 4096]}."""
    try:
        from transformers import AutoTokenizer, T5EncoderModel
    except ImportError as e:
        raise RuntimeError("--model needs the T5 encoder from `transformers`: "
                           "pip install transformers sentencepiece protobuf") from e
    tokenizer = AutoTokenizer.from_pretrained(model_dir / "tokenizer")
    encoder = T5EncoderModel.from_pretrained(model_dir / "text_encoder", torch_dtype=torch.float32)
    encoder.to(device).eval().requires_grad_(False)
    out = {}
    for kind, prompt in prompts.items():
        ids = tokenizer([prompt], padding="max_length", max_length=length, truncation=True,
                        add_special_tokens=True, return_tensors="pt").input_ids
        full = tokenizer([prompt], padding="longest", return_tensors="pt").input_ids
        if full.shape[-1] > length:
            log(f"  warning: the {kind} prompt is {full.shape[-1]} tokens; T5 input truncated to {length}")
        with torch.no_grad():
            hidden = encoder(ids.to(device))[0]
        out[kind] = hidden[0].float().cpu().numpy()
        if not np.isfinite(out[kind]).all():
            raise RuntimeError(f"T5 produced non-finite values for the {kind} prompt")
    del encoder
    return out
