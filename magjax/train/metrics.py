"""Metrics as JSON lines in the workdir (process 0 only); values are plain floats."""

from __future__ import annotations

import json
import math
import os
import time

import jax
import numpy as np

from magjax.core.errors import MagjaxError


def to_floats(metrics: dict) -> dict:
    """Device scalars to Python floats, one transfer."""
    return {k: float(np.asarray(v)) for k, v in jax.device_get(metrics).items()}


class MetricsWriter:
    """JSONL always; TensorBoard event files too when ``tensorboard_dir`` is given (``tb`` extra: tensorboardX)."""

    def __init__(self, path: str, tensorboard_dir: str | None = None):
        self.path = path
        self.enabled = jax.process_index() == 0
        self.tb = None
        if self.enabled:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            if tensorboard_dir:
                try:
                    from tensorboardX import SummaryWriter
                except ImportError:
                    raise MagjaxError("--tensorboard needs tensorboardX: pip install 'magjax[tb]'") from None
                self.tb = SummaryWriter(tensorboard_dir)

    def write(self, step: int, metrics: dict, **extra) -> None:
        """Append a row for ``step`` (``metrics`` and ``extra``) to metrics.jsonl, and its finite numbers to TensorBoard
        when enabled."""
        if not self.enabled:
            return
        if self.tb is not None:
            for k, v in {**metrics, **extra}.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)
            self.tb.flush()
        row = {"step": int(step), "time": round(time.time(), 3), **extra}
        row.update({k: (v if math.isfinite(v) else str(v)) for k, v in metrics.items()})
        with open(self.path, "a") as fh:
            fh.write(json.dumps(row) + "\n")


def read_metrics(path: str) -> list[dict]:
    """The rows of a metrics.jsonl."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]
