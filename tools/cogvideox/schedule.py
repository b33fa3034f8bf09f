"""The noise schedule the bake uses: configuration, alphas_cumprod and DDIM timesteps.

For a --model folder the values are read from its scheduler/scheduler_config.json; the tiny
export uses the CogVideoX-2B values (THUDM/CogVideoX-2b scheduler_config.json). In both cases
alphas_cumprod comes from a diffusers CogVideoXDDIMScheduler instance (float64): scaled-linear
betas, SNR shift a/(s + (1-s)a) with s = snr_shift_scale, then the zero-terminal-SNR rescale, so
alphas_cumprod[999] == 0 exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from diffusers import CogVideoXDDIMScheduler

# THUDM/CogVideoX-2b scheduler/scheduler_config.json.
COGVIDEOX_2B_SCHEDULER = {
    "class": "CogVideoXDDIMScheduler",
    "num_train_timesteps": 1000,
    "beta_start": 0.00085,
    "beta_end": 0.012,
    "beta_schedule": "scaled_linear",
    "snr_shift_scale": 3.0,
    "rescale_betas_zero_snr": True,
    "prediction_type": "v_prediction",
    "timestep_spacing": "trailing",
    "clip_sample": False,
    "set_alpha_to_one": True,
    "steps_offset": 0,
}

# Keys copied from a folder's scheduler_config.json, in manifest order.
SCHEDULER_KEYS = ["num_train_timesteps", "beta_start", "beta_end", "beta_schedule", "snr_shift_scale",
                  "rescale_betas_zero_snr", "prediction_type", "timestep_spacing", "clip_sample",
                  "set_alpha_to_one", "steps_offset"]


def scheduler_config(model_dir: Path | None) -> dict:
    """The manifest's "scheduler" object."""
    if model_dir is None:
        return dict(COGVIDEOX_2B_SCHEDULER)
    raw = json.loads((model_dir / "scheduler" / "scheduler_config.json").read_text())
    cfg = {"class": raw["_class_name"]}
    # Values missing from the json take the class defaults, as diffusers' from_pretrained does.
    defaults = CogVideoXDDIMScheduler().config
    for key in SCHEDULER_KEYS:
        cfg[key] = raw.get(key, defaults[key])
    return cfg


def make_scheduler(cfg: dict) -> CogVideoXDDIMScheduler:
    """A CogVideoXDDIMScheduler built from the manifest's values.

    CogVideoXDPMScheduler builds a bit-identical alphas_cumprod from the same values, so the DDIM
    class stands in for both.
    """
    return CogVideoXDDIMScheduler(**{k: cfg[k] for k in SCHEDULER_KEYS})


def alphas_cumprod(cfg: dict) -> np.ndarray:
    values = make_scheduler(cfg).alphas_cumprod
    return values.double().numpy()


def ddim_timesteps(cfg: dict, steps: int) -> list[int]:
    sched = make_scheduler(cfg)
    sched.set_timesteps(steps)
    return [int(t) for t in sched.timesteps]
