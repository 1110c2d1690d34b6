"""FGD features of whole sequences: magjax's own evaluator (a ``magjax train evaluator`` run) or EMAGE's
released ``AESKConv_240_100.bin``, behind one callable."""

from __future__ import annotations

import functools
import os

import jax
import numpy as np

from magjax.core.buckets import map_sequences
from magjax.core.errors import ModelFileError
from magjax.core.weights import read_state_dict
from magjax.models.configs import FGDConfig
from magjax.models.fgd_encoder import FGDAutoencoder, emage_fgd_state
from magjax.trained.load import load_fgd


@functools.lru_cache(maxsize=8)
def _encoder(cfg: FGDConfig):
    """The jitted FGD encoder ``(params, x [B, T, 330], mask [B, T]) -> [B, T / 16, 240]`` of config ``cfg``, shared in
    this process by every evaluator of that config (the params are an argument)."""
    model = FGDAutoencoder(cfg)
    return jax.jit(lambda p, x, m: model.apply({"params": p}, x, m, method=FGDAutoencoder.encode))


class Evaluator:
    """FGD features of whole sequences: ``Evaluator(rot6d [T, 330]) -> [T' / 16, 240]`` rows, T' = T cut to a
    multiple of ``multiple`` frames (EMAGE: 32), each sequence encoded on its own as EMAGE does.

    ``features`` does a list of sequences in padded batches (``magjax.core.buckets``): ``batch`` sequences per
    call, lengths padded to a multiple of ``step`` frames, so a split of any lengths compiles at most
    (longest / step) shapes; the results equal the one-at-a-time ones.
    ``source`` says which weights: a magjax ``train evaluator`` workdir or EMAGE's released state_dict.
    """

    def __init__(self, params, cfg: FGDConfig, source: str, multiple: int = 32, batch: int = 8, step: int = 512):
        self.params, self.cfg, self.source, self.multiple = params, cfg, source, multiple
        self.batch, self.step = batch, step
        self._apply = _encoder(cfg)

    def _cut(self, rot6d) -> np.ndarray:
        rot6d = np.asarray(rot6d, np.float32).reshape(len(rot6d), -1)
        n = len(rot6d) // self.multiple * self.multiple
        if n == 0:
            raise ValueError(f"a sequence of {len(rot6d)} frames is shorter than the evaluator's {self.multiple}")
        return rot6d[:n]

    def features(self, sequences) -> list[np.ndarray]:
        """[T_i, 330] rot6d sequences -> their feature rows [T_i' / 16, 240], in order."""
        return map_sequences(lambda x, m: self._apply(self.params, x, m), [self._cut(r) for r in sequences],
                             batch=self.batch, step=self.step, out_per_frame=1 / 16)

    def __call__(self, rot6d: np.ndarray) -> np.ndarray:
        """One sequence's rot6d poses [T, 330] -> its FGD features [T' / 16, 240] (T cut to a multiple of ``multiple``)."""
        return self.features([rot6d])[0]


def load_evaluator(path: str) -> Evaluator:
    """A ``magjax train evaluator`` workdir, or EMAGE's ``AESKConv_240_100.bin`` (a torch state_dict; needs the
    ``torch`` extra to read the file)."""
    if os.path.isdir(path):
        cfg, params, step = load_fgd(path, needs="--evaluator needs a magjax train evaluator workdir or EMAGE's AESKConv_240_100.bin")
        return Evaluator(params, cfg, f"magjax evaluator {os.path.abspath(path)} (step {step})")
    if not os.path.exists(path):
        raise ModelFileError(f"evaluator not found: {path} (train one: magjax train evaluator --data CACHE --workdir W)")
    params, cfg = emage_fgd_state(read_state_dict(path))  # weights_only loading; unwraps EMAGE's {"model_state": ...}
    return Evaluator(params, cfg, f"EMAGE state_dict {os.path.abspath(path)}")
