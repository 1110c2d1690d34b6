"""VRM expressions (``aa ih ou ee oh blink``) from a generated face, for avatars.

``aa`` follows the jaw: its rotation's angle over ``JAW_OPEN`` (0.35 rad, a wide-open mouth, is 1). The rest need the
face's shape, so they come with an SMPL-X model's head mesh (``magjax.web.face_mesh.HeadMesh``: the rest head, the
expression directions) and are read from the expressed mesh, frame by frame:

* the mouth's width, between its corners (of the vertices riding the jaw, the front half's highest tenth: the lower
  lip's upper edge, its two furthest apart sideways), against
  its rest width: a mouth spread by more than ``SPREAD`` (15%) is ``ee`` when closed and ``ih`` when open, one rounded
  (narrowed) by as much ``ou`` closed and ``oh`` open (weights scale linearly up to that change, times how open the jaw
  is);
* each eye's opening, the mean height of the vertices just above it in front against those just below (within
  ``EYE_RADIUS`` of the eye joint): closed by ``BLINK`` (60%) of its rest opening is a full ``blink``.

A heuristic of the visible geometry (no viseme labels exist for the generated face); without a head mesh only ``aa``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from magjax.body.skeleton import JAW_JOINT

VRM_EXPRESSIONS = ("aa", "ih", "ou", "ee", "oh", "blink")
JAW_OPEN = 0.35  # radians of jaw rotation that open "aa" fully
SPREAD = 0.15  # the mouth's width change (of its rest width) that gives a full ee / ih / ou / oh
BLINK = 0.6  # the eyes' closing (of their rest opening) that gives a full blink
EYE_RADIUS = 0.025  # metres around an eye joint whose vertices are its lids


@dataclasses.dataclass(frozen=True)
class FaceGeometry:
    """The head-mesh vertices the expressions are read from: the mouth's corners [2], each eye's upper and lower lid
    vertices, and their rest measures."""

    corners: np.ndarray
    lids: tuple  # ((upper, lower) index arrays) per eye with both
    rest_width: float
    rest_open: float

    @classmethod
    def of(cls, head) -> FaceGeometry | None:
        """The geometry of ``head`` (a ``HeadMesh``), or None when its mouth corners cannot be found."""
        rest = np.asarray(head.rest, np.float64)
        jaw = np.flatnonzero(head.jaw_weight > 0.5)  # the lower lip and chin ride the jaw
        if len(jaw) < 2:
            return None
        front = jaw[rest[jaw, 2] >= np.median(rest[jaw, 2])]
        top = front[np.argsort(-rest[front, 1])[: max(2, len(front) // 10)]]  # the lower lip's upper edge: the highest tenth
        if len(top) < 2:
            return None
        corners = np.asarray([top[np.argmax(rest[top, 0])], top[np.argmin(rest[top, 0])]])
        width = float(np.linalg.norm(rest[corners[0]] - rest[corners[1]]))
        lids = []
        for eye in head.eye_offsets:
            eye = np.asarray(eye)
            near = np.flatnonzero((np.linalg.norm(rest - eye, axis=1) < EYE_RADIUS) & (rest[:, 2] > eye[2]))
            upper, lower = near[rest[near, 1] > eye[1] + 0.003], near[rest[near, 1] < eye[1] - 0.003]
            if len(upper) and len(lower):
                lids.append((upper, lower))
        opening = float(np.mean([rest[u, 1].mean() - rest[lo, 1].mean() for u, lo in lids])) if lids else 0.0
        return cls(corners, tuple(lids), width, opening) if width > 1e-6 else None


def vrm_expressions(poses, expressions, head=None) -> tuple[tuple[str, ...], np.ndarray]:
    """(names, weights [T, X] in 0..1) of the VRM expressions for poses [T, 165] and expression coefficients [T, E']:
    ``("aa",)`` alone without a head mesh (or one whose mouth is not found), all of ``VRM_EXPRESSIONS`` with one."""
    poses = np.asarray(poses, np.float64).reshape(len(poses), -1, 3)
    aa = np.clip(np.linalg.norm(poses[:, JAW_JOINT], axis=-1) / JAW_OPEN, 0.0, 1.0)
    geo = None if head is None else FaceGeometry.of(head)
    if geo is None:
        return ("aa",), aa[:, None].astype(np.float32)
    e = np.zeros((len(poses), head.num_expressions))
    x = np.asarray(expressions, np.float64).reshape(len(poses), -1)[:, : head.num_expressions]
    e[:, : x.shape[1]] = x
    rest, morphs = np.asarray(head.rest, np.float64), np.asarray(head.morphs, np.float64)

    def at(idx):  # [T, len(idx), 3]: those vertices expressed
        return rest[idx] + np.einsum("te,evc->tvc", e, morphs[:, idx])

    c = at(geo.corners)
    change = np.linalg.norm(c[:, 0] - c[:, 1], axis=-1) / geo.rest_width - 1.0
    spread, rounded = np.clip(change / SPREAD, 0, 1), np.clip(-change / SPREAD, 0, 1)
    blink = np.zeros(len(poses))
    if geo.lids and geo.rest_open > 1e-6:
        opening = np.mean([at(u)[..., 1].mean(1) - at(lo)[..., 1].mean(1) for u, lo in geo.lids], axis=0)
        blink = np.clip((1.0 - opening / geo.rest_open) / BLINK, 0, 1)
    out = np.stack([aa, spread * aa, rounded * (1 - aa), spread * (1 - aa), rounded * aa, blink], 1)
    return VRM_EXPRESSIONS, out.astype(np.float32)
