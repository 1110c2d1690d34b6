"""Split full-body poses into part vectors and merge them back, for any split of the body
(``magjax.core.parts``: ``PartSpec``, the named parts, EMAGE's three by default).

Dimension legend: ``[...]`` any leading dims (e.g. ``[B, T]``). A part vector is the rot6d (first two rows)
of its joints in ascending order, then the root translation (3), the foot contact of joints 7, 8, 10, 11 (4)
and its first N expression coefficients when the part holds them (EMAGE's lower part holds translation and
contact: 9 x 6 + 3 + 4 = 61; the face the jaw and 100 coefficients: 6 + 100).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body import skeleton
from magjax.body.contact import foot_contact
from magjax.body.geometry import IDENTITY_ROT6D, axis_angle_to_rot6d
from magjax.body.kinematics import forward_kinematics
from magjax.core.parts import (
    CONTACT_COLUMNS,
    EMAGE_PARTS,
    EXPRESSION_COLUMNS,
    EXPRESSION_DIM,
    FULL_DIM,
    ROT6D_DIM,
    TRANS_COLUMNS,
    PartSpec,
)


class BodyArrays(NamedTuple):
    """What ``merge_parts`` gives back: rot6d [..., 55, 6], trans [..., 3], contact [..., 4], expressions [..., 100]."""

    rot6d: jnp.ndarray
    trans: jnp.ndarray
    contact: jnp.ndarray
    expressions: jnp.ndarray


def _expressions(expressions, lead, dtype):
    """[..., E] coefficients (E <= 100; None: none) as [..., 100], zero-padded."""
    if expressions is None:
        return jnp.zeros(lead + (EXPRESSION_DIM,), dtype)
    e = jnp.broadcast_to(jnp.asarray(expressions, dtype), lead + (jnp.shape(expressions)[-1],))[..., :EXPRESSION_DIM]
    return jnp.pad(e, [(0, 0)] * len(lead) + [(0, EXPRESSION_DIM - e.shape[-1])])


def split_parts(rot6d, trans, contact, parts: Sequence[PartSpec] = EMAGE_PARTS, expressions=None) -> dict[str, jnp.ndarray]:
    """Full-body rot6d to part vectors.

    Args:
      rot6d: [..., 55, 6] or [..., 330] per-joint 6D rotations.
      trans: [..., 3] root translation (metres).
      contact: [..., 4] foot contact of joints 7, 8, 10, 11 (0 or 1).
      parts: the split (default EMAGE's).
      expressions: [..., E] FLAME expression coefficients (BEAT2: E = 100; None: zeros), for a part holding them.
    Returns:
      ``{part.name: [..., part.dim]}`` (EMAGE's: upper [..., 78], hands [..., 180], lower [..., 61]).
    """
    rot6d = jnp.asarray(rot6d)
    if rot6d.shape[-1] == ROT6D_DIM:
        rot6d = rot6d.reshape(*rot6d.shape[:-1], 55, 6)
    if rot6d.shape[-2:] != (55, 6):
        raise ValueError(f"rot6d must be [..., 55, 6] or [..., 330], got {rot6d.shape}")
    lead = rot6d.shape[:-2]
    full = jnp.concatenate([rot6d.reshape(*lead, ROT6D_DIM), jnp.broadcast_to(trans, lead + (3,)).astype(rot6d.dtype),
                            jnp.broadcast_to(contact, lead + (4,)).astype(rot6d.dtype), _expressions(expressions, lead, rot6d.dtype)],
                           axis=-1)
    return {p.name: full[..., p.columns] for p in parts}


def merge_parts(parts: Mapping[str, jnp.ndarray], specs: Sequence[PartSpec] = EMAGE_PARTS, jaw=None, eyes=None) -> BodyArrays:
    """Part vectors back to full-body rot6d.

    Args:
      parts: ``{part.name: [..., part.dim]}`` for each part of ``specs`` (default EMAGE's split).
      jaw: optional [..., 6] jaw rot6d; identity when omitted (the gesture model does not model it).
      eyes: optional [..., 2, 6] eye rot6d; identity when omitted (EMAGE leaves eyes at zero).
    Returns:
      ``BodyArrays(rot6d [..., 55, 6], trans [..., 3], contact [..., 4], expressions [..., 100])``: joints no
      part holds at identity, the translation, contact and expression coefficients zero where no part holds them.
    """
    missing = [p.name for p in specs if p.name not in parts]
    if missing:
        raise ValueError(f"merge_parts needs parts {[p.name for p in specs]}; missing {missing}")
    for p in specs:
        if parts[p.name].shape[-1] != p.dim:
            raise ValueError(f"part {p.name!r} must have {p.dim} dims, got {parts[p.name].shape}")
    lead = jnp.broadcast_shapes(*(parts[p.name].shape[:-1] for p in specs))
    dtype = parts[specs[0].name].dtype
    full = jnp.concatenate([jnp.tile(jnp.asarray(IDENTITY_ROT6D, dtype).reshape(6), 55), jnp.zeros((FULL_DIM - ROT6D_DIM,), dtype)])
    full = jnp.broadcast_to(full, lead + (FULL_DIM,))
    for p in specs:
        full = full.at[..., p.columns].set(jnp.broadcast_to(parts[p.name], lead + (p.dim,)))
    rot6d = full[..., :ROT6D_DIM].reshape(*lead, 55, 6)
    if jaw is not None:
        rot6d = rot6d.at[..., skeleton.JAW_JOINT, :].set(jnp.broadcast_to(jaw, lead + (6,)))
    if eyes is not None:
        rot6d = rot6d.at[..., np.asarray(skeleton.EYE_JOINTS), :].set(jnp.broadcast_to(eyes, lead + (2, 6)))
    return BodyArrays(rot6d, full[..., np.asarray(TRANS_COLUMNS)], full[..., np.asarray(CONTACT_COLUMNS)],
                      full[..., np.asarray(EXPRESSION_COLUMNS)])


#: Frames per compiled call of ``motion_to_parts``: sequences of any length run as chunks of this size,
#: so preparing a corpus compiles one program, not one per sequence length.
MOTION_CHUNK = 1024


def motion_to_parts(body, poses, trans, betas=None, expressions=None, *, flat_hand_mean: bool = False,
                    parts: Sequence[PartSpec] = EMAGE_PARTS):
    """BEAT2 motion -> part vectors: rot6d of the axis-angle poses, translation, and foot contact by
    forward kinematics (EMAGE's rule).

    Runs as jitted chunks of ``MOTION_CHUNK`` frames (each with the next frame attached, for contact; the
    last chunk edge-padded), so every length shares one compiled program.

    Args:
      body: a ``BodyModel``; poses [T, 165]; trans [T, 3]; betas [B'] and expressions [T, E'] optional (the
        expressions also fill a part that holds them);
      parts: the split (default EMAGE's).
    Returns:
      ``{part.name: [T, part.dim]}`` (EMAGE's: upper [T, 78], hands [T, 180], lower [T, 61]), float32 numpy.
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
        chunks.append(_chunk_to_parts(body, betas, *window, flat_hand_mean=flat_hand_mean, parts=tuple(parts)))
    return {p.name: np.concatenate([np.asarray(ch[p.name]) for ch in chunks])[:t] for p in parts}


@functools.partial(jax.jit, static_argnames=("flat_hand_mean", "parts"))
def _chunk_to_parts(body, betas, poses, trans, expressions=None, *, flat_hand_mean, parts):
    """``MOTION_CHUNK + 1`` frames in, the part vectors of the first ``MOTION_CHUNK`` out (the extra frame
    gives the last one its contact)."""
    joints = forward_kinematics(body, poses, betas, expressions, trans, flat_hand_mean=flat_hand_mean)
    parts = split_parts(axis_angle_to_rot6d(poses.reshape(-1, 55, 3)), trans, foot_contact(joints), parts, expressions)
    return {k: v[:-1].astype(jnp.float32) for k, v in parts.items()}
