"""The SMPL-X mesh of a model file, for skinning elsewhere (glTF export): the template shaped by betas, the
triangles, the linear-blend weights and the expression blend shapes. Pose-corrective blend shapes (``posedirs``)
are not carried: a glTF skin is linear blending only."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from magjax.body.kinematics import _EXPRESSION_SPACE_DIM, _SHAPE_SPACE_DIM, load_smplx_model
from magjax.core.errors import ModelFileError


@dataclasses.dataclass(frozen=True)
class SmplxMesh:
    """``template`` [V, 3], ``triangles`` [F, 3], ``weights`` [V, 55] (rows sum to 1), ``shape_dirs`` [V, 3, S],
    ``expr_dirs`` [V, 3, E]; metres, SMPL-X's axes."""

    template: np.ndarray
    triangles: np.ndarray
    weights: np.ndarray
    shape_dirs: np.ndarray
    expr_dirs: np.ndarray
    source: str

    def shaped(self, betas=None) -> np.ndarray:
        """Vertices [V, 3] at rest for ``betas`` [S'] (extra coefficients ignored, missing ones 0)."""
        v = self.template.copy()
        if betas is not None and self.shape_dirs.shape[-1]:
            b = np.asarray(betas, np.float64).reshape(-1)
            n = min(len(b), self.shape_dirs.shape[-1])
            v += np.einsum("vcs,s->vc", self.shape_dirs[..., :n], b[:n])
        return v


def load_smplx_mesh(path: str | os.PathLike) -> SmplxMesh:
    """The mesh of the SMPL-X ``.npz`` at ``path``; a file without one (no ``f`` or ``weights``) is one line."""
    path = os.fspath(path)
    load_smplx_model(path)  # a missing, unreadable or non-SMPL-X file: one line naming it
    with np.load(path, allow_pickle=False) as d:
        missing = [k for k in ("f", "weights") if k not in d.files]
        if missing:
            raise ModelFileError(f"{path}: no mesh in the model file (missing {missing}); pass the SMPLX_*.npz of the SMPL-X download")
        v = np.asarray(d["v_template"], np.float64)
        faces, weights = np.asarray(d["f"], np.int64), np.asarray(d["weights"], np.float64)
        dirs = np.asarray(d["shapedirs"], np.float64)
    if dirs.ndim == 2:
        dirs = dirs[:, :, None]
    if weights.shape != (len(v), 55):
        raise ModelFileError(f"{path}: weights must be [{len(v)}, 55] for SMPL-X, got {weights.shape}")
    if dirs.shape[-1] >= _SHAPE_SPACE_DIM + _EXPRESSION_SPACE_DIM:
        shape, expr = dirs[..., :_SHAPE_SPACE_DIM], dirs[..., _SHAPE_SPACE_DIM:_SHAPE_SPACE_DIM + _EXPRESSION_SPACE_DIM]
    else:
        shape, expr = dirs[..., :10], dirs[..., 10:20]
    weights = weights / np.maximum(weights.sum(1, keepdims=True), 1e-12)
    return SmplxMesh(v, faces, weights, shape, expr, path)
