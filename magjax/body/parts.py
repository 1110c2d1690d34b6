"""Split full-body poses into EMAGE's per-part vectors and merge them back.

Dimension legend: ``[...]`` any leading dims (e.g. ``[B, T]``).

Part vectors (ascending joint order inside each part, 6 values per joint, rot6d = first two rows):

=======  =====================================================  =====
part     content                                                dims
=======  =====================================================  =====
upper    13 joints (3, 6, 9, 12-21)                             78
hands    30 joints (25-54)                                      180
lower    9 joints (0, 1, 2, 4, 5, 7, 8, 10, 11) + trans 3       61
         + foot contact 4 (joints 7, 8, 10, 11)
=======  =====================================================  =====
"""

from __future__ import annotations

import functools
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body import skeleton
from magjax.body.contact import foot_contact
from magjax.body.geometry import IDENTITY_ROT6D, axis_angle_to_rot6d
from magjax.body.kinematics import forward_kinematics
from magjax.core.conventions import PART_NAMES

PART_JOINTS: dict[str, tuple[int, ...]] = {
    "upper": skeleton.UPPER_JOINTS,
    "hands": skeleton.HANDS_JOINTS,
    "lower": skeleton.LOWER_JOINTS,
}
#: Width of each part vector.
PART_DIMS: dict[str, int] = {"upper": 78, "hands": 180, "lower": 61}


def split_parts(rot6d, trans, contact) -> dict[str, jnp.ndarray]:
    """Full-body rot6d to part vectors.

    Args:
      rot6d: [..., 55, 6] or [..., 330] per-joint 6D rotations.
      trans: [..., 3] root translation (metres).
      contact: [..., 4] foot contact of joints 7, 8, 10, 11 (0 or 1).
    Returns:
      ``{"upper": [..., 78], "hands": [..., 180], "lower": [..., 61]}``.
    """
    rot6d = jnp.asarray(rot6d)
    if rot6d.shape[-1] == 330:
        rot6d = rot6d.reshape(*rot6d.shape[:-1], 55, 6)
    if rot6d.shape[-2:] != (55, 6):
        raise ValueError(f"rot6d must be [..., 55, 6] or [..., 330], got {rot6d.shape}")
    lead = rot6d.shape[:-2]
    out = {}
    for name in PART_NAMES:
        idx = np.asarray(PART_JOINTS[name])
        out[name] = rot6d[..., idx, :].reshape(*lead, 6 * len(idx))
    out["lower"] = jnp.concatenate(
        [out["lower"], jnp.broadcast_to(trans, lead + (3,)), jnp.broadcast_to(contact, lead + (4,))], axis=-1
    )
    return out


def merge_parts(parts: Mapping[str, jnp.ndarray], jaw=None, eyes=None):
    """Part vectors back to full-body rot6d.

    Args:
      parts: ``{"upper": [..., 78], "hands": [..., 180], "lower": [..., 61]}``.
      jaw: optional [..., 6] jaw rot6d; identity when omitted (the gesture model does not model it).
      eyes: optional [..., 2, 6] eye rot6d; identity when omitted (EMAGE leaves eyes at zero).
    Returns:
      ``(rot6d [..., 55, 6], trans [..., 3], contact [..., 4])``.
    """
    missing = [n for n in PART_NAMES if n not in parts]
    if missing:
        raise ValueError(f"merge_parts needs parts {PART_NAMES}; missing {missing}")
    for name in PART_NAMES:
        if parts[name].shape[-1] != PART_DIMS[name]:
            raise ValueError(f"part {name!r} must have {PART_DIMS[name]} dims, got {parts[name].shape}")
    lead = jnp.broadcast_shapes(*(parts[n].shape[:-1] for n in PART_NAMES))
    dtype = parts["upper"].dtype
    ident = jnp.asarray(IDENTITY_ROT6D, dtype)
    full = jnp.broadcast_to(ident, lead + (55, 6))
    for name in PART_NAMES:
        idx = np.asarray(PART_JOINTS[name])
        vec = jnp.broadcast_to(parts[name], lead + (PART_DIMS[name],))
        full = full.at[..., idx, :].set(vec[..., : 6 * len(idx)].reshape(*lead, len(idx), 6))
    if jaw is not None:
        full = full.at[..., skeleton.JAW_JOINT, :].set(jnp.broadcast_to(jaw, lead + (6,)))
    if eyes is not None:
        full = full.at[..., np.asarray(skeleton.EYE_JOINTS), :].set(jnp.broadcast_to(eyes, lead + (2, 6)))
    lower = jnp.broadcast_to(parts["lower"], lead + (61,))
    return full, lower[..., 54:57], lower[..., 57:61]


#: Frames per compiled call of ``motion_to_parts``: sequences of any length run as chunks of this size,
#: so preparing a corpus compiles one program, not one per sequence length.
MOTION_CHUNK = 1024


def motion_to_parts(body, poses, trans, betas=None, expressions=None, *, flat_hand_mean: bool = False):
    """BEAT2 motion -> part vectors: rot6d of the axis-angle poses, translation, and foot contact by
    forward kinematics (EMAGE's rule).

    Runs as jitted chunks of ``MOTION_CHUNK`` frames (each with the next frame attached, for contact; the
    last chunk edge-padded), so every length shares one compiled program.

    Args:
      body: a ``BodyModel``; poses [T, 165]; trans [T, 3]; betas [B'] and expressions [T, E'] optional.
    Returns:
      ``{"upper": [T, 78], "hands": [T, 180], "lower": [T, 61]}`` as float32 numpy arrays.
    """

    poses = np.asarray(poses, np.float32).reshape(-1, 165)
    t = poses.shape[0]
    trans = np.asarray(trans, np.float32).reshape(t, 3)
    n_chunks = max(1, -(-t // MOTION_CHUNK))
    pad = lambda x: np.pad(x, [(0, n_chunks * MOTION_CHUNK + 1 - t)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    seqs = [pad(poses), pad(trans)]
    if expressions is not None:
        seqs.append(pad(np.asarray(expressions, np.float32).reshape(t, -1)))
    betas = None if betas is None else np.asarray(betas, np.float32)
    chunks = []
    for c in range(n_chunks):
        window = [x[c * MOTION_CHUNK : (c + 1) * MOTION_CHUNK + 1] for x in seqs]
        chunks.append(_chunk_to_parts(body, betas, *window, flat_hand_mean=flat_hand_mean))
    return {k: np.concatenate([np.asarray(ch[k]) for ch in chunks])[:t] for k in PART_NAMES}


@functools.partial(jax.jit, static_argnames=("flat_hand_mean",))
def _chunk_to_parts(body, betas, poses, trans, expressions=None, *, flat_hand_mean):
    """``MOTION_CHUNK + 1`` frames in, the part vectors of the first ``MOTION_CHUNK`` out (the extra frame
    gives the last one its contact)."""
    joints = forward_kinematics(body, poses, betas, expressions, trans, flat_hand_mean=flat_hand_mean)
    parts = split_parts(axis_angle_to_rot6d(poses.reshape(-1, 55, 3)), trans, foot_contact(joints))
    return {k: v[:-1].astype(jnp.float32) for k, v in parts.items()}
