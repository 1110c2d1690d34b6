"""Random weights for models of any size without running their initialisers: benchmarks (timings do not
depend on values) and parity checks (the same draws go into the Flax module and its torch twin)."""

from __future__ import annotations

import jax
import numpy as np


def normal_like(shapes, seed: int, scale: float = 0.1):
    """A pytree shaped like ``shapes`` (arrays or ``jax.ShapeDtypeStruct``, e.g. from ``jax.eval_shape`` of an
    ``init``), every entry drawn from N(0, scale^2) by numpy in leaf order, as float32."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: (scale * rng.normal(size=np.shape(s))).astype(np.float32), shapes)
