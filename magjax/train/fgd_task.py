"""Training magjax's own FGD evaluator (EMAGE's AESKConv architecture) on the cache's motion windows.

EMAGE trained ``AESKConv_240_100`` as a plain autoencoder of 55-joint rot6d (not variational). Here the
loss is the L1 reconstruction of rot6d plus the L1 of its frame-to-frame velocity (weight ``vel``), the
reconstruction terms EMAGE's motion autoencoders use. Inputs are the cache windows merged back to
full-body rot6d [B, T, 330] (jaw and eyes at identity, as magjax generates them); T must be a multiple of
16 (the encoder halves time four times).
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body.parts import PART_NAMES, merge_parts
from magjax.errors import ModelFileError
from magjax.models.fgd_encoder import FGDAutoencoder, FGDConfig


def parts_to_rot6d(batch) -> jnp.ndarray:
    """{upper, hands, lower} [B, T, P] -> full-body rot6d [B, T, 330]."""
    rot6d, _, _ = merge_parts({p: batch[p] for p in PART_NAMES})
    return rot6d.reshape(rot6d.shape[:-2] + (-1,))


@dataclasses.dataclass(frozen=True)
class FGDLoss:
    rec: float = 1.0
    vel: float = 1.0


class FGDTask:
    name = "fgd"
    frozen = None
    fields = tuple(PART_NAMES)

    def __init__(self, cfg: FGDConfig = FGDConfig(), weights: FGDLoss = FGDLoss()):
        self.cfg, self.weights = cfg, weights
        self.model = FGDAutoencoder(cfg)

    def init_params(self, key, batch):
        x = parts_to_rot6d({p: jnp.asarray(batch[p]) for p in PART_NAMES})
        if x.shape[1] % 16:
            raise ValueError(f"FGD evaluator windows need a multiple of 16 frames, the cache has {x.shape[1]}")
        return self.model.init(key, x)["params"]

    def loss(self, params, frozen, batch, key):
        x = parts_to_rot6d(batch)
        rec = self.model.apply({"params": params}, x)
        l_rec = jnp.mean(jnp.abs(rec - x))
        l_vel = jnp.mean(jnp.abs(jnp.diff(rec, axis=1) - jnp.diff(x, axis=1)))
        loss = self.weights.rec * l_rec + self.weights.vel * l_vel
        return loss, {"rec_l1": l_rec, "vel_l1": l_vel}


class Evaluator:
    """FGD features of whole sequences: ``Evaluator(rot6d [T, 330]) -> [T // 16 * ... , 240]`` rows.

    ``source`` says which weights: a magjax ``train evaluator`` workdir or EMAGE's released state_dict.
    Sequences are cut to a multiple of ``multiple`` frames (EMAGE: 32) and run one at a time, as EMAGE does.
    """

    def __init__(self, params, cfg: FGDConfig, source: str, multiple: int = 32):
        self.params, self.cfg, self.source, self.multiple = params, cfg, source, multiple
        model = FGDAutoencoder(cfg)
        self._apply = jax.jit(lambda p, x: model.apply({"params": p}, x, method=FGDAutoencoder.encode))

    def __call__(self, rot6d: np.ndarray) -> np.ndarray:
        rot6d = np.asarray(rot6d, np.float32).reshape(len(rot6d), -1)
        n = len(rot6d) // self.multiple * self.multiple
        if n == 0:
            raise ValueError(f"a sequence of {len(rot6d)} frames is shorter than the evaluator's {self.multiple}")
        return np.asarray(self._apply(self.params, rot6d[None, :n]))[0]


def load_evaluator(path: str) -> Evaluator:
    """A ``magjax train evaluator`` workdir, or EMAGE's ``AESKConv_240_100.bin`` (a torch state_dict; needs the
    ``torch`` extra to read the file)."""
    from magjax.convert import emage_fgd_state

    if os.path.isdir(path):
        from magjax.config import to_dataclass
        from magjax.train.checkpoint import find_checkpoints
        from magjax.train.optim import OptimConfig, make_optimizer
        from magjax.train.state import TrainState

        ck = find_checkpoints(path)
        meta = ck.read_meta()
        if meta.get("task") != "fgd":
            ck.close()
            raise ModelFileError(f"{path}: a {meta.get('task')!r} checkpoint; --evaluator needs a magjax train evaluator workdir "
                                 "or EMAGE's AESKConv_240_100.bin")
        conf = meta["config"]
        cfg = FGDConfig(**conf["model"])
        tx = make_optimizer(to_dataclass(OptimConfig, conf["optim"]))
        model = FGDAutoencoder(cfg)
        abstract = jax.eval_shape(lambda k: TrainState.create(model.init(k, jnp.zeros((1, 32, cfg.in_dim)))["params"], tx),
                                  jax.random.key(0))
        state, _ = ck.restore(abstract)
        ck.close()
        return Evaluator(state.ema_params, cfg, f"magjax evaluator {os.path.abspath(path)} (step {meta.get('step')})")
    if not os.path.exists(path):
        raise ModelFileError(f"evaluator not found: {path} (train one: magjax train evaluator --data CACHE --workdir W)")
    from magjax.convert import read_state_dict

    sd = read_state_dict(path)  # weights_only loading; unwraps EMAGE's {"model_state": ...}
    params, cfg = emage_fgd_state(sd)
    return Evaluator(params, cfg, f"EMAGE state_dict {os.path.abspath(path)}")
