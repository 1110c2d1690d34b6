"""Stage-1 and stage-2 tasks at the shipped configs' sizes with random weights, for benchmarks.

``size`` is ``"paper"`` (configs/mtavae_beat2.py:mta_vae and configs/mag_beat2.py:mag: VAE width 256,
MMAG width 512 with 6 + 6 blocks, head 1024 x 3, HuBERT-base features, fastText 300-d words) or
``"tiny"`` (the ``,tiny`` variants). Timings do not depend on the weights' values; a benchmark builds
these instead of training so that its figures need no data, and fills them from numpy (``random_params``)
so that it compiles no init program.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from magjax.core.config import load_config, to_dataclass
from magjax.models.configs import FusionConfig, LossWeights, MMAGConfig, MTAVAEConfig
from magjax.testing.random_params import normal_like
from magjax.train.configs import MMAGTrainConfig, OptimConfig
from magjax.train.mmag_task import MMAGTask
from magjax.train.vae_task import MTAVAETask

WINDOW = 64  # frames per training window and per generated window (BEAT2 / EMAGE)
FEATURES = {"paper": dict(low_dim=42, hubert_dim=768, vocab_size=8000, text_dim=300, speakers=25),
            "tiny": dict(low_dim=42, hubert_dim=32, vocab_size=200, text_dim=16, speakers=25)}


def _variant(size: str) -> str:
    if size not in FEATURES:
        raise ValueError(f"size must be paper or tiny, got {size!r}")
    return ",tiny" if size == "tiny" else ""


def random_params(init, batch: dict, seed: int, scale: float = 0.05):
    """Params shaped as ``init(key, batch)`` makes them (``jax.eval_shape``: nothing compiles), each entry
    drawn from N(0, scale^2) by numpy."""
    return normal_like(jax.eval_shape(init, jax.random.key(seed), batch), seed, scale)


def stage1(size: str, seed: int = 0, face: bool = False, causal: bool = False):
    """(MTA-VAE task with both alignments, random params, optim config); ``face``: the ``face`` variant (four parts);
    ``causal``: the ``causal`` variant (causal decoders: no look-ahead)."""
    c = load_config(f"configs/mtavae_beat2.py:mta_vae{_variant(size)}{',face' if face else ''}{',causal' if causal else ''}")
    task = MTAVAETask(to_dataclass(MTAVAEConfig, c.model), to_dataclass(LossWeights, c.loss))
    params = random_params(task.init_params, vae_batch(task, 1, 16), seed)
    return task, params, to_dataclass(OptimConfig, c.optim)


def vae_batch(task: MTAVAETask, batch: int, frames: int = WINDOW, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    out = {p.name: rng.normal(size=(batch, frames, p.dim)).astype(np.float32) for p in task.cfg.specs}
    e = task.cfg.embed_dim
    out["clap_audio"] = rng.normal(size=(batch, e)).astype(np.float32)
    out["clap_text"] = rng.normal(size=(batch, e)).astype(np.float32)
    return out


def stage2(size: str, vae_task: MTAVAETask, vae_params, seed: int = 0, use_hubert: bool = True, window: int = WINDOW,
           process: str = "ddpm"):
    """(MMAG task on the frozen stage-1 params, random params, optim config), full HGAT with text; over a stage 1
    with the face, the ``face`` variant (its four parts); ``process``: the per-token head's (ddpm, or the ``flow`` /
    ``meanflow`` variant's)."""
    face = "face" in vae_task.cfg.parts
    c = load_config(f"configs/mag_beat2.py:mag{_variant(size)}{',face' if face else ''}{'' if process == 'ddpm' else ',' + process}")
    f = FEATURES[size]
    fusion = dataclasses.replace(to_dataclass(FusionConfig, c.model.fusion), low_dim=f["low_dim"],
                                 hubert_dim=f["hubert_dim"] if use_hubert else 0, vocab_size=f["vocab_size"], text_dim=f["text_dim"])
    mcfg = dataclasses.replace(to_dataclass(MMAGConfig, c.model), token_dim=len(vae_task.cfg.parts) * vae_task.cfg.vae.code_dim,
                               n_parts=len(vae_task.cfg.parts), length=window // vae_task.cfg.vae.stride, num_speakers=f["speakers"],
                               fusion=fusion)
    task = MMAGTask(mcfg, to_dataclass(MMAGTrainConfig, c.stage2), vae_task, vae_params, latent_scale=1.0)
    params = random_params(task.init_params, mmag_batch(task, 1), seed + 1)
    return task, params, to_dataclass(OptimConfig, c.optim)


def mmag_batch(task: MMAGTask, batch: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    f = task.cfg.fusion
    WINDOW = task.cfg.length * task.vae.cfg.vae.stride  # noqa: N806 (frames of this task's windows)
    out = {p.name: rng.normal(size=(batch, WINDOW, p.dim)).astype(np.float32) for p in task.vae.cfg.specs}
    out["mfcc"] = rng.normal(size=(batch, WINDOW, f.low_dim - 2)).astype(np.float32)
    out["onset_amp"] = rng.normal(size=(batch, WINDOW, 2)).astype(np.float32)
    if f.hubert_dim:
        out["hubert"] = rng.normal(size=(batch, WINDOW, f.hubert_dim)).astype(np.float32)
    if f.text:
        out["word_ids"] = rng.integers(0, f.vocab_size, size=(batch, WINDOW)).astype(np.int32)
    out["speaker"] = rng.integers(0, task.cfg.num_speakers, size=batch).astype(np.int32)
    return out


def param_count(params) -> int:
    return int(sum(np.prod(p.shape) for p in jax.tree.leaves(params)))
