"""Stage 1 as a training task: the three part VAEs (MTA-VAE and its Table 3 variants) on cache windows."""

from __future__ import annotations

import copy
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body.parts import PART_DIMS
from magjax.core.buckets import map_sequences
from magjax.data.cache import FeatureCache
from magjax.data.loader import sequences
from magjax.models.configs import LossWeights, MTAVAEConfig
from magjax.models.motion_vae import MTAVAE
from magjax.models.vae_losses import mtavae_loss, reconstruction_per_frame


class MTAVAETask:
    """``loss(params, batch, key)``: reparameterisation noise is drawn from ``key`` and passed in."""

    name = "mtavae"
    frozen = None

    def __init__(self, cfg: MTAVAEConfig, weights: LossWeights = LossWeights()):
        self.cfg, self.weights = cfg, weights
        self.model = MTAVAE(cfg)
        self.fields = tuple(cfg.parts) + (("clap_audio",) if cfg.align_audio else ()) + (("clap_text",) if cfg.align_text else ())

    @classmethod
    def for_cache(cls, cfg: MTAVAEConfig, weights: LossWeights, cache: FeatureCache) -> "MTAVAETask":
        """Checks the cache has what the variant needs; the embedding width follows the cache's embedder."""
        task = cls(cfg, weights)
        cache.require(task.fields, "train")
        if cfg.aligned:
            dim = cache.features["clap_audio" if cfg.align_audio else "clap_text"]["shape"][0]
            task = cls(dataclasses.replace(cfg, embed_dim=int(dim)), weights)
        return task

    def with_compute_dtype(self, dtype) -> "MTAVAETask":
        """This task with the part VAEs' convolutions computing in ``dtype`` (params stay float32)."""
        task = copy.copy(self)
        task.model = self.model.clone(dtype=dtype)
        return task

    def draws(self, key, batch):
        """The step's reparameterisation noise ``{part: [B, T/stride, Z]}`` (None for a deterministic or quantised
        VAE); leaves lead with the batch rows."""
        if not self.cfg.vae.variational or self.cfg.vae.quantize:
            return None
        out = {}
        for i, p in enumerate(self.cfg.parts):
            b, t = batch[p].shape[:2]
            out[p] = jax.random.normal(jax.random.fold_in(key, i), (b, t // self.cfg.vae.stride, self.cfg.vae.latent_dim))
        return out

    def example_batch(self) -> dict:
        """Zeros shaped like one training batch ``{part: [1, 16, P]}``: what ``init_params`` needs for shapes."""
        return {p: np.zeros((1, 16, PART_DIMS[p]), np.float32) for p in self.cfg.parts}

    def init_params(self, key, batch):
        parts = {p: jnp.asarray(batch[p]) for p in self.cfg.parts}
        return self.model.init(key, parts, self.draws(key, parts))["params"]

    def loss(self, params, frozen, batch, key):
        return self.loss_given(params, frozen, batch, self.draws(key, batch))

    @functools.cached_property
    def reconstruct_batch(self):
        """Jitted ``(params, {part: [B, T, P]}, mask [B, T]) -> {part: {recon, geodesic [B, T], rec_mse [B, T]}}``."""

        def run(p, parts, mask):
            rec = self.model.apply({"params": p}, parts, mask, method=MTAVAE.reconstruct)
            return {k: {"recon": rec[k], **reconstruction_per_frame(parts[k], rec[k], k)} for k in self.cfg.parts}

        return jax.jit(run)

    def loss_given(self, params, frozen, batch, draws):
        """The loss with the reparameterisation noise given (``draws``: ``{part: [B, T/stride, Z]}`` or None)."""
        parts = {p: batch[p] for p in self.cfg.parts}
        out = self.model.apply({"params": params}, parts, draws)
        return mtavae_loss(out, batch, parts=self.cfg.parts, weights=self.weights,
                           align_audio=self.cfg.align_audio, align_text=self.cfg.align_text)


RECON_BATCH, RECON_STEP = 8, 512  # whole sequences per call, and the length multiple they are padded to


def reconstruct_sequences(task: MTAVAETask, params, sequences) -> list[dict]:
    """Encode-decode whole sequences with the latent mean, in padded batches (``magjax.core.buckets``: one
    compiled shape per multiple of ``RECON_STEP`` frames, whatever the lengths).

    Args:
      sequences: per sequence ``{part: [T_i, P]}``; each is cut to a multiple of the VAE's stride.
    Returns per sequence ``{part: {"recon": [T_i', P], "geodesic": [T_i'], "rec_mse": [T_i']}}`` (the per-frame
    numbers of ``reconstruction_per_frame``).
    """
    stride = task.cfg.vae.stride
    cut = [{p: np.asarray(s[p])[: len(s[p]) // stride * stride] for p in task.cfg.parts} for s in sequences]
    return map_sequences(lambda x, m: task.reconstruct_batch(params, x, m), cut, batch=RECON_BATCH, step=RECON_STEP)


def reconstruction_report(task: MTAVAETask, params, cache: FeatureCache, split: str = "test") -> dict:
    """Encode-decode every whole sequence of ``split`` with the latent mean; per part and overall:
    mean geodesic angle per joint (degrees) and EMAGE's Rec (MSE of rot6d), frame-weighted."""

    seqs = [{p: arrays[p][0] for p in task.cfg.parts} for _, arrays in sequences(cache, split, tuple(task.cfg.parts))]
    out = reconstruct_sequences(task, params, seqs)
    report = {}
    for p in task.cfg.parts:
        geo = np.concatenate([o[p]["geodesic"] for o in out]).astype(np.float64)
        mse = np.concatenate([o[p]["rec_mse"] for o in out]).astype(np.float64)
        report.update({f"{p}/angle_deg": float(np.degrees(geo.mean())), f"{p}/geodesic": float(geo.mean()),
                       f"{p}/rec_mse": float(mse.mean())})
    for k in ("angle_deg", "geodesic", "rec_mse"):
        report[k] = float(np.mean([report[f"{p}/{k}"] for p in task.cfg.parts]))
    return report
