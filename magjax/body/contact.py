"""Foot contact by EMAGE's rule (``datasets/foot_contact.py``, ``beat_sep_lower.py``)."""

from __future__ import annotations

import jax.numpy as jnp

from magjax.body import skeleton


def foot_contact(joints, threshold: float = 0.01):
    """Per-frame contact of the ankles and feet.

    A joint is in contact at frame t when it moves less than ``threshold`` metres between frames t and
    t+1 (no division by dt); the last frame counts as in contact (its displacement is set to 0).

    Args:
      joints: [..., T, 55, 3] joint positions in metres, translation included.
      threshold: displacement limit in metres per frame (EMAGE: 0.01).
    Returns:
      [..., T, 4] float32 in {0, 1} for joints 7, 8, 10, 11 (left/right ankle, left/right foot).
    """
    feet = jnp.asarray(joints)[..., list(skeleton.FOOT_JOINTS), :]
    disp = jnp.linalg.norm(feet[..., 1:, :, :] - feet[..., :-1, :, :], axis=-1)
    disp = jnp.concatenate([disp, jnp.zeros_like(disp[..., :1, :])], axis=-2)
    return (disp < threshold).astype(jnp.float32)
