"""Metrics as JSON lines in the workdir (process 0 only); values are plain floats."""

from __future__ import annotations

import json
import math
import os
import time

import jax
import numpy as np


def to_floats(metrics: dict) -> dict:
    return {k: float(np.asarray(v)) for k, v in jax.device_get(metrics).items()}


class MetricsWriter:
    def __init__(self, path: str):
        self.path = path
        self.enabled = jax.process_index() == 0
        if self.enabled:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)

    def write(self, step: int, metrics: dict, **extra) -> None:
        if not self.enabled:
            return
        row = {"step": int(step), "time": round(time.time(), 3), **extra}
        row.update({k: (v if math.isfinite(v) else str(v)) for k, v in metrics.items()})
        with open(self.path, "a") as fh:
            fh.write(json.dumps(row) + "\n")


def read_metrics(path: str) -> list[dict]:
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]
