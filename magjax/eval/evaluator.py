"""FGD features of whole sequences: magjax's own evaluator (a ``magjax train evaluator`` run) or EMAGE's
released ``AESKConv_240_100.bin``, behind one callable."""

from __future__ import annotations

import os

import jax
import numpy as np

from magjax.convert import emage_fgd_state, read_state_dict
from magjax.errors import ModelFileError
from magjax.models.configs import FGDConfig
from magjax.models.fgd_encoder import FGDAutoencoder
from magjax.train.runs import load_run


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
    if os.path.isdir(path):
        run = load_run(path, "fgd", needs="--evaluator needs a magjax train evaluator workdir or EMAGE's AESKConv_240_100.bin")
        return Evaluator(run.params, run.task.cfg, f"magjax evaluator {os.path.abspath(path)} (step {run.step})")
    if not os.path.exists(path):
        raise ModelFileError(f"evaluator not found: {path} (train one: magjax train evaluator --data CACHE --workdir W)")
    params, cfg = emage_fgd_state(read_state_dict(path))  # weights_only loading; unwraps EMAGE's {"model_state": ...}
    return Evaluator(params, cfg, f"EMAGE state_dict {os.path.abspath(path)}")
