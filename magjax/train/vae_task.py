"""Stage 1 as a training task: the three part VAEs (MTA-VAE and its Table 3 variants) on cache windows."""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from magjax.data.cache import FeatureCache
from magjax.models.configs import LossWeights, MTAVAEConfig
from magjax.models.motion_vae import MTAVAE
from magjax.models.vae_losses import mtavae_loss


class MTAVAETask:
    """``loss(params, batch, key)``: reparameterisation noise is drawn from ``key`` and passed in."""

    name = "mtavae"
    frozen = None

    def __init__(self, cfg: MTAVAEConfig, weights: LossWeights = LossWeights()):
        self.cfg, self.weights = cfg, weights
        self.model = MTAVAE(cfg)
        self.fields = tuple(cfg.specs) + (("clap_audio",) if cfg.align_audio else ()) + (("clap_text",) if cfg.align_text else ())

    @classmethod
    def for_cache(cls, cfg: MTAVAEConfig, weights: LossWeights, cache: FeatureCache) -> MTAVAETask:
        """Checks the cache has what the variant needs; the embedding width follows the cache's embedder."""
        task = cls(cfg, weights)
        cache.require(task.fields, "train")
        if cfg.aligned:
            dim = cache.features["clap_audio" if cfg.align_audio else "clap_text"]["shape"][0]
            task = cls(dataclasses.replace(cfg, embed_dim=int(dim)), weights)
        return task

    def with_compute_dtype(self, dtype) -> MTAVAETask:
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
        return {p.name: np.zeros((1, 16, p.dim), np.float32) for p in self.cfg.specs}

    def init_params(self, key, batch):
        """The MTA-VAE's params from a batch's shapes."""
        parts = {p: jnp.asarray(batch[p]) for p in self.cfg.parts}
        return self.model.init(key, parts, self.draws(key, parts))["params"]

    def loss(self, params, frozen, batch, key):
        """(loss, metrics) of ``batch`` with the reparameterisation noise drawn from ``key``."""
        return self.loss_given(params, frozen, batch, self.draws(key, batch))

    def loss_given(self, params, frozen, batch, draws):
        """The loss with the reparameterisation noise given (``draws``: ``{part: [B, T/stride, Z]}`` or None)."""
        parts = {p: batch[p] for p in self.cfg.parts}
        out = self.model.apply({"params": params}, parts, draws)
        return mtavae_loss(out, batch, parts=self.cfg.specs, weights=self.weights,
                           align_audio=self.cfg.align_audio, align_text=self.cfg.align_text)
