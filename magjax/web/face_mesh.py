"""The face the page draws with an SMPL-X model file: the head's mesh, skinned to the head and the jaw, with the
model's expression directions as three.js morph targets, and per frame what moves it.

``HeadMesh`` (``head_mesh(path)``): the vertices the head, the jaw and the eyes hold (more than half of their
skinning weight), at rest in the neutral shape and relative to the head joint; the triangles among them; each
vertex's jaw weight (its weight on the jaw over its weight on the four); the expression directions of those
vertices [E, V, 3] (SMPL-X 2020: 100, the file's first E); the jaw joint's offset from the head joint.
``GET /api/face_mesh`` sends it as little-endian bytes: rest [V, 3] f32, jaw weight [V] f32, morphs [E, V, 3] f32,
triangles [F, 3] u32 (the counts in ``/api/info``'s ``face_mesh``).

Per motion, ``face_track`` [T, 8 + E] float32: the head joint's world rotation and the jaw's local rotation as
quaternions (x, y, z, w: three.js's order), then the expression coefficients. The page puts the mesh at the
head joint's drawn position, turns the head bone and the jaw bone by those, and sets the morph influences to the
coefficients (a ``THREE.SkinnedMesh`` of two bones): the jaw opens and the expressions play on the model's head.

Dimension legend: T frames, V head vertices, F triangles, E expression coefficients.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.body.frames import FRAME_CHUNK, map_frames
from magjax.body.kinematics import BodyModel, forward_kinematics_jit, load_smplx_model
from magjax.body.mesh import load_smplx_mesh
from magjax.core.errors import ModelFileError

HEAD, JAW, EYES = 15, 22, (23, 24)


@dataclasses.dataclass(frozen=True)
class HeadMesh:
    """SMPL-X's head for the page: rest vertices [V, 3] from the head joint, the jaw's skinning weight [V], expression
    morphs [E, V, 3] and triangles [F, 3]."""

    rest: np.ndarray  # [V, 3] float32, metres from the head joint
    jaw_weight: np.ndarray  # [V] float32 in [0, 1]
    morphs: np.ndarray  # [E, V, 3] float32: each coefficient's vertex offsets
    triangles: np.ndarray  # [F, 3] uint32 into the V vertices
    jaw_offset: tuple  # the jaw joint from the head joint at rest (metres)
    source: str
    eye_offsets: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the left and right eye joints from the head joint at rest

    @property
    def num_expressions(self) -> int:
        """Expression coefficients the mesh has morphs for."""
        return int(self.morphs.shape[0])

    def info(self) -> dict:
        """Counts and the jaw's offset, for the page's info request."""
        return {"vertices": int(len(self.rest)), "triangles": int(len(self.triangles)), "expressions": self.num_expressions,
                "jaw_offset": [float(v) for v in self.jaw_offset]}

    def to_bytes(self) -> bytes:
        """The arrays as the page reads them: rest, jaw weight, morphs (float32 LE), triangles (uint32 LE),
        concatenated."""
        return b"".join(np.ascontiguousarray(a).astype(t).tobytes() for a, t in
                        ((self.rest, "<f4"), (self.jaw_weight, "<f4"), (self.morphs, "<f4"), (self.triangles, "<u4")))


def head_mesh(path: str | os.PathLike) -> HeadMesh:
    """The head of the SMPL-X model file at ``path`` (module docstring); a file without a mesh is one line."""
    mesh = load_smplx_mesh(path)  # a missing, unreadable, non-SMPL-X or mesh-less file: one line naming it
    v, faces, weights = mesh.template, mesh.triangles, mesh.weights
    joints = np.asarray(load_smplx_model(path).rest_joints, np.float64)
    held = weights[:, [HEAD, JAW, *EYES]].sum(1)
    keep = np.flatnonzero(held > 0.5)
    if len(keep) == 0:
        raise ModelFileError(f"{path}: no vertex follows the head; is it an SMPL-X model file?")
    index = np.full(len(v), -1, np.int64)
    index[keep] = np.arange(len(keep))
    tri = index[faces]
    tri = tri[(tri >= 0).all(1)]
    expr = mesh.expr_dirs
    return HeadMesh(
        rest=(v[keep] - joints[HEAD]).astype(np.float32),
        jaw_weight=(weights[keep, JAW] / held[keep]).astype(np.float32),
        morphs=np.ascontiguousarray(expr[keep].transpose(2, 0, 1)).astype(np.float32),
        triangles=tri.astype(np.uint32),
        jaw_offset=tuple(float(x) for x in joints[JAW] - joints[HEAD]),
        source=os.fspath(path),
        eye_offsets=tuple(tuple(float(x) for x in joints[e] - joints[HEAD]) for e in EYES),
    )


def face_track(body: BodyModel, poses, betas, expressions, num_expressions: int, *, chunk: int = FRAME_CHUNK) -> np.ndarray:
    """[T, 8 + E] float32 for poses [T, 165], betas, expressions [T, 100]: the head's world rotation and the jaw's
    local rotation (quaternions x, y, z, w), then the first E coefficients (module docstring); the forward
    kinematics in ``chunk``-frame pieces (one compiled shape whatever T)."""
    poses = np.asarray(poses, np.float32)
    b = None if betas is None else np.asarray(betas, np.float32)
    rot = map_frames(lambda p: forward_kinematics_jit(body, p, b, return_rotations=True)[1][:, HEAD], poses, chunk=chunk)
    head = Rotation.from_matrix(np.asarray(rot, np.float64)).as_quat()
    jaw = Rotation.from_rotvec(poses.reshape(len(poses), -1)[:, 66:69].astype(np.float64)).as_quat()
    e = np.zeros((len(poses), num_expressions), np.float32)
    x = np.asarray(expressions, np.float32).reshape(len(poses), -1)[:, :num_expressions]
    e[:, : x.shape[1]] = x
    return np.concatenate([head, jaw, e], 1).astype(np.float32)
