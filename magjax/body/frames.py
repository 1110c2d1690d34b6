"""Per-frame functions over whole sequences with one compiled program for every length.

A function whose frame t depends on frame t of its inputs only (forward kinematics, rotation conversions)
runs here in fixed chunks of ``FRAME_CHUNK`` frames, the last one edge-padded, under ``jax.jit``: a corpus
of sequences of a thousand different lengths compiles it once, where running it on each whole sequence
compiles every operation again for each new length.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body.geometry import axis_angle_to_rot6d, rot6d_to_axis_angle
from magjax.body.kinematics import BodyModel, forward_kinematics

FRAME_CHUNK = 1024


def map_frames(fn: Callable, *arrays, chunk: int = FRAME_CHUNK):
    """``fn`` over [T, ...] arrays (same T) in chunks of ``chunk`` frames; its outputs (arrays or a pytree
    of them, each [chunk, ...]) are joined and trimmed back to [T, ...] numpy arrays. ``fn`` must be per
    frame and should be jitted (then every T shares one compiled shape)."""
    arrays = [np.asarray(a) for a in arrays]
    n = len(arrays[0])
    if n == 0:
        return jax.tree.map(np.asarray, fn(*arrays))
    pieces = []
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        padded = [np.pad(x[a:b], [(0, chunk - (b - a))] + [(0, 0)] * (x.ndim - 1), mode="edge") for x in arrays]
        pieces.append(jax.tree.map(lambda y, k=b - a: np.asarray(y)[:k], fn(*padded)))
    return jax.tree.map(lambda *ys: np.concatenate(ys), *pieces)


@jax.jit
def _fk(body, poses, betas, trans):
    return forward_kinematics(body, poses, betas, trans=trans)


def joint_positions(body: BodyModel, poses, betas=None, trans=None, *, chunk: int = FRAME_CHUNK) -> np.ndarray:
    """Forward kinematics of a whole sequence: poses [T, 165] (betas [S'] for the sequence, trans [T, 3] or
    None) -> joints [T, 55, 3], in chunks (see the module docstring)."""
    poses = np.asarray(poses, np.float32)
    betas = np.zeros(0, np.float32) if betas is None else np.asarray(betas, np.float32)
    trans = np.zeros((len(poses), 3), np.float32) if trans is None else np.asarray(trans, np.float32)
    return map_frames(lambda p, t: _fk(body, p, betas if betas.size else None, t), poses, trans, chunk=chunk)


#: The chin from the jaw joint at rest (metres, SMPL-X's frame: y up, z forward): a drawn jaw that opens.
CHIN_OFFSET = (0.0, -0.05, 0.08)
#: The points a skeleton is drawn with: SMPL-X's 55 joints and the chin, hung from the jaw (joint 22).
DRAWN_PARENTS_EXTRA = (22,)


@jax.jit
def _drawn(body, poses, betas, trans):
    pos, rot = forward_kinematics(body, poses, betas, trans=trans, return_rotations=True)
    chin = pos[:, 22] + jnp.einsum("tij,j->ti", rot[:, 22], jnp.asarray(CHIN_OFFSET, pos.dtype))
    return jnp.concatenate([pos, chin[:, None]], axis=1)


def drawn_joints(body: BodyModel, poses, betas=None, trans=None, *, chunk: int = FRAME_CHUNK) -> np.ndarray:
    """[T, 56, 3]: ``joint_positions`` and, last, where the jaw's rotation carries the chin (``CHIN_OFFSET`` from
    the jaw at rest), for poses [T, 165]. A skeleton has no joint past the jaw, so the chin is what shows it
    opening (``magjax render`` and the browser page draw it)."""
    poses = np.asarray(poses, np.float32)
    betas = np.zeros(0, np.float32) if betas is None else np.asarray(betas, np.float32)
    trans = np.zeros((len(poses), 3), np.float32) if trans is None else np.asarray(trans, np.float32)
    return map_frames(lambda p, t: _drawn(body, p, betas if betas.size else None, t), poses, trans, chunk=chunk)


_to_rot6d = jax.jit(axis_angle_to_rot6d)
_to_axis_angle = jax.jit(rot6d_to_axis_angle)


def poses_to_rot6d(poses, *, chunk: int = FRAME_CHUNK) -> np.ndarray:
    """[T, 165] axis-angle -> [T, 55, 6] rot6d (rows of R), in chunks."""
    poses = np.asarray(poses, np.float32)
    return map_frames(_to_rot6d, poses.reshape(len(poses), 55, 3), chunk=chunk)


def rot6d_to_poses(rot6d, *, chunk: int = FRAME_CHUNK) -> np.ndarray:
    """[T, 55, 6] rot6d -> [T, 165] axis-angle, in chunks."""
    rot6d = np.asarray(rot6d, np.float32)
    return map_frames(_to_axis_angle, rot6d, chunk=chunk).reshape(len(rot6d), 165)
