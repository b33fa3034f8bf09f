"""The CogVideoX components and the wrappers that the ONNX graphs compute.

Both sources go through the same diffusers classes, ``AutoencoderKLCogVideoX`` and
``CogVideoXTransformer3DModel``:

- ``tiny``: small configs that keep the CogVideoX-2B architecture (same block types, causal
  conv3d, SpatialNorm3D, 8x spatial / 4x temporal compression, 16 latent channels, patch 2,
  sin-cos 3D positional embedding, adaLN-zero blocks with qk LayerNorm) with deterministic
  random weights, so that every op is exercised and nothing is downloaded.
- ``model``: a CogVideoX-2B folder in the diffusers layout, loaded in float32.

The wrappers fix the calling conventions of the graphs:

- ``Encoder``: frames [1,3,F,H,W] in [-1,1] -> (mean, logvar) [1,16,F',H/8,W/8], logvar clamped
  to [-30, 20] exactly as ``DiagonalGaussianDistribution`` does.
- ``Decoder``: unscaled latents (z / scaling_factor) [1,16,F',h,w] -> frames [1,3,F,H,W].
- ``Transformer``: latents [B,F',16,h,w] (diffusers' B,F,C,H,W layout), timestep int64 [B],
  text_embeds [B,L,D] -> v_pred [B,F',16,h,w].
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from diffusers import AutoencoderKLCogVideoX, CogVideoXTransformer3DModel

# Tiny configs (cogvideox_onnx.md section 2). A 9x64x96 clip gives latents 16x3x8x12.
TINY_VAE_CONFIG = dict(
    in_channels=3,
    out_channels=3,
    down_block_types=("CogVideoXDownBlock3D",) * 4,
    up_block_types=("CogVideoXUpBlock3D",) * 4,
    block_out_channels=(8, 16, 16, 16),
    latent_channels=16,
    layers_per_block=1,
    act_fn="silu",
    norm_eps=1e-6,
    norm_num_groups=4,
    temporal_compression_ratio=4,
    sample_height=64,
    sample_width=96,
    scaling_factor=1.15258426,
    use_quant_conv=False,
    use_post_quant_conv=False,
)
TINY_TRANSFORMER_CONFIG = dict(
    num_attention_heads=2,
    attention_head_dim=16,
    in_channels=16,
    out_channels=16,
    flip_sin_to_cos=True,
    freq_shift=0,
    time_embed_dim=32,
    text_embed_dim=32,
    num_layers=1,
    dropout=0.0,
    attention_bias=True,
    sample_width=12,
    sample_height=8,
    sample_frames=9,
    patch_size=2,
    patch_size_t=None,
    temporal_compression_ratio=4,
    max_text_seq_length=8,
    activation_fn="gelu-approximate",
    timestep_activation_fn="silu",
    norm_elementwise_affine=True,
    norm_eps=1e-5,
    spatial_interpolation_scale=1.875,
    temporal_interpolation_scale=1.0,
    use_rotary_positional_embeddings=False,
    use_learned_positional_embeddings=False,
)
TINY_VAE_SEED = 0
TINY_TRANSFORMER_SEED = 1

# Spatial compression of the VAE: 2 ** (len(block_out_channels) - 1) = 8 for every CogVideoX.
SPATIAL_COMPRESSION = 8


@dataclass
class Components:
    """The loaded models plus the shapes every graph is exported at."""

    vae: AutoencoderKLCogVideoX
    transformer: CogVideoXTransformer3DModel
    frames: int
    height: int
    width: int

    @property
    def latent_channels(self) -> int:
        return int(self.vae.config.latent_channels)

    @property
    def temporal_compression(self) -> int:
        return int(self.vae.config.temporal_compression_ratio)

    @property
    def latent_frames(self) -> int:
        return (self.frames - 1) // self.temporal_compression + 1

    @property
    def latent_height(self) -> int:
        return self.height // SPATIAL_COMPRESSION

    @property
    def latent_width(self) -> int:
        return self.width // SPATIAL_COMPRESSION

    @property
    def text_length(self) -> int:
        return int(self.transformer.config.max_text_seq_length)

    @property
    def text_dim(self) -> int:
        return int(self.transformer.config.text_embed_dim)

    @property
    def scaling_factor(self) -> float:
        return float(self.vae.config.scaling_factor)

    def frames_shape(self) -> list[int]:
        return [1, 3, self.frames, self.height, self.width]

    def latent_shape(self) -> list[int]:
        """VAE layout B,C,F,H,W."""
        return [1, self.latent_channels, self.latent_frames, self.latent_height, self.latent_width]

    def transformer_latent_shape(self, batch: int) -> list[int]:
        """Transformer layout B,F,C,H,W."""
        return [batch, self.latent_frames, self.latent_channels, self.latent_height, self.latent_width]


def check_clip_shape(frames: int, height: int, width: int, temporal_compression: int = 4) -> None:
    """Reject clip shapes the CogVideoX VAE cannot round-trip exactly."""
    if frames < 1 or (frames - 1) % temporal_compression != 0:
        raise ValueError(f"--frames {frames}: must be 1 + {temporal_compression}*k (9, 13, 17, ..., 49)")
    # The transformer patchifies the latent in 2x2 patches: H and W must be multiples of 16.
    for name, value in (("height", height), ("width", width)):
        if value < 16 or value % (2 * SPATIAL_COMPRESSION) != 0:
            raise ValueError(f"--{name} {value}: must be a positive multiple of 16")
    # _encode processes the clip in batches of 8 frames (+1 first frame), _decode in batches of
    # 2 latent frames; other counts work but were only checked for 9 and 17 frames.


def reinit_(module: torch.nn.Module, seed: int) -> None:
    """Overwrite diffusers' default init so that every op does something.

    Over ``named_parameters()`` in order, one generator: matrices and kernels get
    N(0,1)/sqrt(fan_in), 1-D weights (GroupNorm/LayerNorm scales) 1 + 0.1 N(0,1), biases
    0.05 N(0,1). Zero-initialised layers (adaLN-zero, output projections) then stop being zero.
    """
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            noise = torch.randn(p.shape, generator=gen, dtype=torch.float32)
            if name.endswith("bias"):
                p.copy_(0.05 * noise)
            elif p.ndim == 1:
                p.copy_(1.0 + 0.1 * noise)
            else:
                fan_in = math.prod(p.shape[1:])
                p.copy_(noise / math.sqrt(fan_in))


def _freeze(module: torch.nn.Module) -> torch.nn.Module:
    module.eval()
    module.requires_grad_(False)
    return module


def tiny_components() -> Components:
    """The tiny random-weight models at their native clip shape 9x64x96."""
    torch.manual_seed(0)  # diffusers' own init draws from the global generator first
    vae = AutoencoderKLCogVideoX(**TINY_VAE_CONFIG)
    reinit_(vae, TINY_VAE_SEED)
    transformer = CogVideoXTransformer3DModel(**TINY_TRANSFORMER_CONFIG)
    reinit_(transformer, TINY_TRANSFORMER_SEED)
    comps = Components(_freeze(vae.float()), _freeze(transformer.float()), frames=9, height=64, width=96)
    retarget_positional_embedding(comps)
    return comps


# What a CogVideoX-2B folder must contain. Weight files may be sharded (an index json) or single.
MODEL_FOLDER_PARTS = {
    "vae": ["config.json", ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.safetensors.index.json",
                            "diffusion_pytorch_model.bin")],
    "transformer": ["config.json", ("diffusion_pytorch_model.safetensors",
                                    "diffusion_pytorch_model.safetensors.index.json",
                                    "diffusion_pytorch_model.bin")],
    "text_encoder": ["config.json", ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                                     "pytorch_model.bin.index.json")],
    "tokenizer": [("spiece.model", "tokenizer.json")],
    "scheduler": ["scheduler_config.json"],
}


class ModelFolderError(RuntimeError):
    """A --model folder that is not a usable CogVideoX-2B download."""


def check_model_folder(model_dir: Path, need_text_encoder: bool = True) -> dict:
    """Check that ``model_dir`` holds every part the export reads; return the parsed configs.

    Raises ModelFolderError listing every missing part and every config this exporter cannot
    handle (CogVideoX-5B / 1.5: rotary or learned positional embeddings, patch_size_t, ofs).
    """
    problems = []
    if not model_dir.is_dir():
        raise ModelFolderError(f"--model {model_dir}: not a directory")
    for sub, parts in MODEL_FOLDER_PARTS.items():
        if sub in ("text_encoder", "tokenizer") and not need_text_encoder:
            continue
        folder = model_dir / sub
        if not folder.is_dir():
            problems.append(f"missing folder {folder}/")
            continue
        for part in parts:
            options = part if isinstance(part, tuple) else (part,)
            if not any((folder / o).is_file() for o in options):
                problems.append(f"missing {folder}/{' or '.join(options)}")
    configs = {}
    for sub, fname in (("vae", "config.json"), ("transformer", "config.json"),
                       ("scheduler", "scheduler_config.json")):
        path = model_dir / sub / fname
        if path.is_file():
            try:
                configs[sub] = json.loads(path.read_text())
            except json.JSONDecodeError as e:
                problems.append(f"{path}: not valid JSON ({e})")
    tr = configs.get("transformer")
    if tr is not None:
        if tr.get("_class_name", "CogVideoXTransformer3DModel") != "CogVideoXTransformer3DModel":
            problems.append(f"transformer/config.json: _class_name {tr.get('_class_name')!r}, "
                            "expected CogVideoXTransformer3DModel")
        if tr.get("use_rotary_positional_embeddings", False):
            problems.append("transformer/config.json: use_rotary_positional_embeddings=true (CogVideoX-5B "
                            "style); only the 2B model with sin-cos positional embeddings is supported")
        if tr.get("use_learned_positional_embeddings", False):
            problems.append("transformer/config.json: use_learned_positional_embeddings=true (I2V model) "
                            "is not supported")
        if tr.get("patch_size_t") is not None:
            problems.append("transformer/config.json: patch_size_t is set (CogVideoX 1.5); not supported")
        if tr.get("ofs_embed_dim"):
            problems.append("transformer/config.json: ofs_embed_dim is set (I2V model); not supported")
    vae = configs.get("vae")
    if vae is not None and vae.get("_class_name", "AutoencoderKLCogVideoX") != "AutoencoderKLCogVideoX":
        problems.append(f"vae/config.json: _class_name {vae.get('_class_name')!r}, expected AutoencoderKLCogVideoX")
    sch = configs.get("scheduler")
    if sch is not None and sch.get("_class_name") not in ("CogVideoXDDIMScheduler", "CogVideoXDPMScheduler"):
        problems.append(f"scheduler/scheduler_config.json: _class_name {sch.get('_class_name')!r}, "
                        "expected CogVideoXDDIMScheduler or CogVideoXDPMScheduler")
    if problems:
        raise ModelFolderError(
            f"--model {model_dir} is not a usable CogVideoX-2B folder (diffusers layout: vae/, transformer/, "
            "text_encoder/, tokenizer/, scheduler/):\n  - " + "\n  - ".join(problems))
    return configs


def model_components(model_dir: Path, frames: int, height: int, width: int) -> Components:
    """CogVideoX-2B from a diffusers folder, in float32, retargeted to the clip shape."""
    vae = AutoencoderKLCogVideoX.from_pretrained(model_dir, subfolder="vae", torch_dtype=torch.float32)
    transformer = CogVideoXTransformer3DModel.from_pretrained(
        model_dir, subfolder="transformer", torch_dtype=torch.float32)
    comps = Components(_freeze(vae.float()), _freeze(transformer.float()), frames=frames, height=height, width=width)
    retarget_positional_embedding(comps)
    return comps


def retarget_positional_embedding(comps: Components) -> None:
    """Precompute the joint (text + video) sin-cos positional embedding for the clip shape.

    When the latent shape differs from the config's sample_frames/height/width, diffusers
    recomputes the embedding inside forward with ``joint.data[...].copy_(pe)``; the legacy ONNX
    exporter silently records all-zero embeddings from that and the dynamo exporter refuses.
    Setting the buffer and the sample sizes eagerly makes forward take the cached branch, so the
    embedding becomes a constant of the graph (and F', h, w, L are fixed; only the batch varies).
    """
    pe = comps.transformer.patch_embed
    if not (pe.use_positional_embeddings or pe.use_learned_positional_embeddings):
        return
    pixel_frames = (comps.latent_frames - 1) * pe.temporal_compression_ratio + 1
    pe.sample_frames = pixel_frames
    pe.sample_height = comps.latent_height
    pe.sample_width = comps.latent_width
    with torch.no_grad():
        joint = pe._get_positional_embeddings(comps.latent_height, comps.latent_width, pixel_frames)
    pe.pos_embedding = joint.to(torch.float32)  # replaces the registered (non-persistent) buffer


class Encoder(torch.nn.Module):
    """frames [1,3,F,H,W] in [-1,1] -> (mean, logvar), each [1,16,F',H/8,W/8]."""

    def __init__(self, vae: AutoencoderKLCogVideoX):
        super().__init__()
        self.vae = vae
        self.eval()

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # Same as vae.encode(frames).latent_dist.(mean, logvar) without the unused std/var.
        h = self.vae._encode(frames)
        mean, logvar = torch.chunk(h, 2, dim=1)
        return mean, torch.clamp(logvar, -30.0, 20.0)


class Decoder(torch.nn.Module):
    """Unscaled latents [1,16,F',h,w] -> frames [1,3,F,H,W] (about [-1,1])."""

    def __init__(self, vae: AutoencoderKLCogVideoX):
        super().__init__()
        self.vae = vae
        self.eval()

    def forward(self, latents: torch.Tensor) -> torch.Tensor:
        return self.vae.decode(latents).sample


class Transformer(torch.nn.Module):
    """(latents [B,F',16,h,w], timestep int64 [B], text_embeds [B,L,D]) -> v_pred [B,F',16,h,w]."""

    def __init__(self, transformer: CogVideoXTransformer3DModel):
        super().__init__()
        self.transformer = transformer
        self.eval()

    def forward(self, latents: torch.Tensor, timestep: torch.Tensor, text_embeds: torch.Tensor) -> torch.Tensor:
        return self.transformer(hidden_states=latents, encoder_hidden_states=text_embeds, timestep=timestep,
                                return_dict=False)[0]
