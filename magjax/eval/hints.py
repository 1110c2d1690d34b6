"""Measures of gesture hints on what they generate: in-filled spans and the free parts of a part hint against
the ground truth, the seams at each hint edge, and the no-model baseline (the edge poses interpolated).

Dimension legend: T frames (30 fps), J = 55 SMPL-X joints.

A hint is judged outside what it keeps: the kept frames and parts are the hint's own poses by construction
(``magjax.generation.hints.keep_exactly``), so what can be good or bad is the motion generated around them.
Positions are the joints of the built-in body at the sequence's betas with the root translation left out
(global orientation kept), in millimetres; rotations are the local joint rotations' geodesic angles, in
degrees. Seams: the fastest joint's speed (m/s) and acceleration (m/s^2) on the frame steps that touch a
hint edge, judged against the ground truth's 99th percentile of the same quantities.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from magjax.core.conventions import FPS
from magjax.core.parts import EMAGE_PARTS


def spans(n_frames: int, length: int, gap: int) -> list[tuple[int, int]]:
    """Half-open spans of ``length`` frames to regenerate in a sequence of ``n_frames``, as many as fit with
    at least ``gap`` kept frames before the first, between two and after the last, spread evenly."""
    count = max(0, (n_frames - gap) // (length + gap))
    if count == 0:
        return []
    free = n_frames - count * length  # kept frames, shared out over the count + 1 gaps
    starts = [round(free * (i + 1) / (count + 1)) + i * length for i in range(count)]
    return [(s, s + length) for s in starts]


def edges(given_whole: np.ndarray) -> list[int]:
    """Frames f where a temporal hint switches between kept and free between f - 1 and f (``given_whole``
    [T] bool: the frames kept whole)."""
    g = np.asarray(given_whole, bool)
    return [int(f) for f in np.flatnonzero(g[1:] != g[:-1]) + 1]


def window_context(kept: np.ndarray, a: int, b: int, length: int, n_seed: int) -> tuple[float, float]:
    """How much of a regenerated span's context the sampler sees: for each frame of ``a .. b - 1``, the kept
    frames (``kept`` [T] bool) inside the window that generates it before the span and after it (window w
    covers frames ``w * hop .. w * hop + length - 1``, hop = ``length - n_seed``, and generates them from
    ``w * hop + n_seed`` on, the first from 0; ``magjax.generation.engine``). Returns the means over the span
    (left, right), in frames."""
    hop, n = length - n_seed, len(kept)
    left, right = [], []
    for f in range(a, b):
        w = 0 if f < length else (f - n_seed) // hop
        lo, hi = w * hop, min(n, w * hop + length)
        left.append(int(np.sum(kept[lo:a])) if a > lo else 0)
        right.append(int(np.sum(kept[b:hi])) if hi > b else 0)
    return float(np.mean(left)), float(np.mean(right))


def position_error_mm(joints_a: np.ndarray, joints_b: np.ndarray, frames=slice(None), specs=EMAGE_PARTS) -> dict[str, float]:
    """Mean joint position error [T, J, 3] vs [T, J, 3] (metres in) over ``frames``, in mm, per part of
    ``specs`` (``PartSpec``: the parts' joints) and over all their joints (``"all"``)."""
    err = 1000.0 * np.linalg.norm(np.asarray(joints_a)[frames] - np.asarray(joints_b)[frames], axis=-1)  # [t, J]
    out = {p.name: float(err[:, list(p.joints)].mean()) for p in specs}
    out["all"] = float(err[:, sorted(j for p in specs for j in p.joints)].mean())
    return out


def rotation_error_deg(poses_a: np.ndarray, poses_b: np.ndarray, parts=None, frames=slice(None), specs=EMAGE_PARTS) -> dict[str, float]:
    """Mean geodesic angle between the local joint rotations of two [T, 165] axis-angle sequences over
    ``frames``, in degrees, per part of ``specs`` named in ``parts`` (default all)."""

    a = np.asarray(poses_a, np.float64)[frames].reshape(-1, 3)
    b = np.asarray(poses_b, np.float64)[frames].reshape(-1, 3)
    angle = np.degrees((Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude()).reshape(-1, 55)
    return {p.name: float(angle[:, list(p.joints)].mean()) for p in specs if parts is None or p.name in parts}


def interpolated(poses: np.ndarray, trans: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """The no-model in-filling of frames ``a .. b - 1``: every joint's rotation slerped from frame ``a - 1``
    to frame ``b`` (the kept poses either side), the translation interpolated linearly. Returns poses
    [b - a, 165] and trans [b - a, 3]; a span at the sequence's start or end holds the one kept pose."""

    n = len(poses)
    lo, hi = (a - 1 if a > 0 else b), (b if b < n else a - 1)
    w = (np.arange(a, b) - (a - 1)) / (b - (a - 1)) if lo != hi else np.zeros(b - a)
    ends = np.asarray(poses, np.float64)[[lo, hi]].reshape(2, 55, 3)
    out = np.empty((b - a, 55, 3))
    for j in range(55):
        out[:, j] = Slerp([0.0, 1.0], Rotation.from_rotvec(ends[:, j]))(w).as_rotvec()
    t = np.asarray(trans, np.float64)
    return out.reshape(b - a, 165).astype(np.float32), ((1 - w)[:, None] * t[lo] + w[:, None] * t[hi]).astype(np.float32)


def speeds(joints: np.ndarray) -> np.ndarray:
    """[T - 1]: the fastest joint's speed (m/s) on each frame step of joints [T, J, 3]."""
    return np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(-1) * FPS


def accelerations(joints: np.ndarray) -> np.ndarray:
    """[T - 2]: the largest joint acceleration (m/s^2) at each inner frame of joints [T, J, 3] (central second
    difference)."""
    return np.linalg.norm(np.diff(joints, n=2, axis=0), axis=-1).max(-1) * FPS ** 2


def seam_dynamics(joints: np.ndarray, edge_frames) -> tuple[np.ndarray, np.ndarray]:
    """(speeds [E], accelerations [E]) at each hint edge f (``edges``): the largest over the frame steps
    f - 1 -> f and f -> f + 1, and over the accelerations at frames f - 1 and f."""
    v, acc = speeds(joints), accelerations(joints)
    sp = [max(v[i] for i in (e - 1, e) if 0 <= i < len(v)) for e in edge_frames]
    ac = [max((acc[i] for i in (e - 2, e - 1) if 0 <= i < len(acc)), default=0.0) for e in edge_frames]
    return np.asarray(sp, np.float64), np.asarray(ac, np.float64)


def mean_se(values) -> tuple[float, float]:
    """(mean, standard error of the mean) of a list of numbers (SE 0 for one)."""
    x = np.asarray(values, np.float64)
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
