"""Stage 1's reconstruction of whole sequences (what ``magjax evaluate`` and the demo report of a stage-1 run):
encode-decode with the latent mean, in padded batches."""

from __future__ import annotations

import functools

import jax
import numpy as np

from magjax.core.buckets import map_sequences
from magjax.data.cache import FeatureCache
from magjax.data.loader import sequences
from magjax.models.configs import MTAVAEConfig
from magjax.models.motion_vae import MTAVAE
from magjax.models.vae_losses import reconstruction_per_frame

RECON_BATCH, RECON_STEP = 8, 512  # whole sequences per call, and the length multiple they are padded to


@functools.cache
def reconstruct_batch(cfg: MTAVAEConfig):
    """Jitted ``(params, {part: [B, T, P]}, mask [B, T]) -> {part: {recon, geodesic [B, T], rec_mse [B, T]}}``
    of the part VAEs of ``cfg`` (one per config)."""
    model = MTAVAE(cfg)

    def run(p, parts, mask):
        rec = model.apply({"params": p}, parts, mask, method=MTAVAE.reconstruct)
        return {k.name: {"recon": rec[k.name], **reconstruction_per_frame(parts[k.name], rec[k.name], k)} for k in cfg.specs}

    return jax.jit(run)


def reconstruct_sequences(cfg: MTAVAEConfig, params, sequences) -> list[dict]:
    """Encode-decode whole sequences with the latent mean, in padded batches (``magjax.core.buckets``: one
    compiled shape per multiple of ``RECON_STEP`` frames, whatever the lengths).

    Args:
      sequences: per sequence ``{part: [T_i, P]}``; each is cut to a multiple of the VAE's stride.
    Returns per sequence ``{part: {"recon": [T_i', P], "geodesic": [T_i'], "rec_mse": [T_i']}}`` (the per-frame
    numbers of ``reconstruction_per_frame``).
    """
    stride = cfg.vae.stride
    cut = [{p: np.asarray(s[p])[: len(s[p]) // stride * stride] for p in cfg.parts} for s in sequences]
    return map_sequences(lambda x, m: reconstruct_batch(cfg)(params, x, m), cut, batch=RECON_BATCH, step=RECON_STEP)


def reconstruction_report(cfg: MTAVAEConfig, params, cache: FeatureCache, split: str = "test") -> dict:
    """Encode-decode every whole sequence of ``split`` with the latent mean; per part and overall:
    mean geodesic angle per joint (degrees) and EMAGE's Rec (MSE of rot6d), frame-weighted."""

    seqs = [{p: arrays[p][0] for p in cfg.parts} for _, arrays in sequences(cache, split, cfg.specs)]
    out = reconstruct_sequences(cfg, params, seqs)
    report = {}
    for p in cfg.parts:
        geo = np.concatenate([o[p]["geodesic"] for o in out]).astype(np.float64)
        mse = np.concatenate([o[p]["rec_mse"] for o in out]).astype(np.float64)
        report.update({f"{p}/angle_deg": float(np.degrees(geo.mean())), f"{p}/geodesic": float(geo.mean()),
                       f"{p}/rec_mse": float(mse.mean())})
    for k in ("angle_deg", "geodesic", "rec_mse"):
        report[k] = float(np.mean([report[f"{p}/{k}"] for p in cfg.parts]))
    return report
