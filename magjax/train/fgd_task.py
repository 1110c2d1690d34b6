"""Training magjax's own FGD evaluator (EMAGE's AESKConv architecture) on the cache's motion windows.

EMAGE trained ``AESKConv_240_100`` as a plain autoencoder of 55-joint rot6d (not variational). Here the
loss is the L1 reconstruction of rot6d plus the L1 of its frame-to-frame velocity (weight ``vel``), the
reconstruction terms EMAGE's motion autoencoders use. Inputs are the cache windows merged back to
full-body rot6d [B, T, 330] (jaw and eyes at identity, as magjax generates them); T must be a multiple of
16 (the encoder halves time four times).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from magjax.body.parts import merge_parts
from magjax.core.errors import ConfigError
from magjax.core.parts import EMAGE_PARTS
from magjax.models.configs import FGDConfig
from magjax.models.fgd_encoder import FGDAutoencoder
from magjax.train.configs import FGDLoss


def parts_to_rot6d(batch) -> jnp.ndarray:
    """The cache's parts (EMAGE's: {upper, hands, lower} [B, T, P]) -> full-body rot6d [B, T, 330]."""
    rot6d = merge_parts({p.name: batch[p.name] for p in EMAGE_PARTS}).rot6d
    return rot6d.reshape(rot6d.shape[:-2] + (-1,))




class FGDTask:
    """The FGD evaluator's feature network (EMAGE's ``AESKConv_240_100`` architecture) as a ``Task``: an
    autoencoder of whole-body rot6d windows (frames a multiple of 16), trained to reconstruct them; its encoder's
    features are what FGD compares."""

    name = "fgd"
    frozen = None
    fields = tuple(p.name for p in EMAGE_PARTS)

    def __init__(self, cfg: FGDConfig = FGDConfig(), weights: FGDLoss = FGDLoss()):
        self.cfg, self.weights = cfg, weights
        self.model = FGDAutoencoder(cfg)

    def example_batch(self) -> dict:
        """Zeros shaped like one training batch ``{part: [1, 32, P]}``: what ``init_params`` needs for shapes."""
        return {p.name: np.zeros((1, 32, p.dim), np.float32) for p in EMAGE_PARTS}

    def init_params(self, key, batch):
        """The autoencoder's params from a batch's shapes (windows a multiple of 16 frames)."""
        x = parts_to_rot6d({p.name: jnp.asarray(batch[p.name]) for p in EMAGE_PARTS})
        if x.shape[1] % 16:
            raise ValueError(f"FGD evaluator windows need a multiple of 16 frames, the cache has {x.shape[1]}")
        return self.model.init(key, x)["params"]

    def with_compute_dtype(self, dtype):
        """Refused: the evaluator trains in float32 only (ConfigError)."""
        raise ConfigError("the FGD evaluator trains in float32 only: drop --config.train.compute_dtype for magjax train evaluator")

    def draws(self, key, batch):
        """None: the autoencoder's loss draws nothing."""
        return None  # the autoencoder's loss draws nothing

    def loss(self, params, frozen, batch, key):
        """The loss of ``batch`` (no randomness): ``loss_given`` with no draws."""
        return self.loss_given(params, frozen, batch, None)

    def loss_given(self, params, frozen, batch, draws):
        """Reconstruction and velocity L1 of the 55-joint rot6d poses [B, T, 330]: (loss, {rec_l1, vel_l1})."""
        x = parts_to_rot6d(batch)
        rec = self.model.apply({"params": params}, x)
        l_rec = jnp.mean(jnp.abs(rec - x))
        l_vel = jnp.mean(jnp.abs(jnp.diff(rec, axis=1) - jnp.diff(x, axis=1)))
        loss = self.weights.rec * l_rec + self.weights.vel * l_vel
        return loss, {"rec_l1": l_rec, "vel_l1": l_vel}




