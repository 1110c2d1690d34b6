"""A synthetic SMPL-X model file for tests (the real one is licensed and never shipped).

The file has the key set and shapes smplx.create(..., ext="npz") reads; its skeleton sits near the
built-in skeleton so that poses look human, and its blend shapes are random.
"""

from __future__ import annotations

import pathlib

import numpy as np

from magjax.body import skeleton
from magjax.body.kinematics import default_body_model

N_VERTICES = 10000  # smplx hard-codes landmark vertex ids below 9930
N_SHAPE = 10
N_EXPR = 10


def write_synthetic_smplx(directory: pathlib.Path, seed: int = 0) -> pathlib.Path:
    """Write ``<directory>/smplx/SMPLX_NEUTRAL.npz`` and return its path."""
    rng = np.random.default_rng(seed)
    rest = np.asarray(default_body_model().rest_joints, np.float64)
    owner = rng.integers(0, skeleton.NUM_JOINTS, size=N_VERTICES)
    v_template = rest[owner] + rng.normal(scale=0.02, size=(N_VERTICES, 3))
    regressor = np.zeros((skeleton.NUM_JOINTS, N_VERTICES))
    for j in range(skeleton.NUM_JOINTS):
        members = np.flatnonzero(owner == j)
        regressor[j, members] = rng.dirichlet(np.ones(len(members)))
    weights = np.full((N_VERTICES, skeleton.NUM_JOINTS), 1e-3)
    weights[np.arange(N_VERTICES), owner] = 1.0
    weights /= weights.sum(1, keepdims=True)
    kintree = np.stack([np.asarray(skeleton.PARENTS), np.arange(skeleton.NUM_JOINTS)]).astype(np.int64)
    kintree[0, 0] = 2**32 - 1  # as in the real files (uint32 max), smplx sets it to -1
    data = dict(
        v_template=v_template.astype(np.float32),
        f=rng.integers(0, N_VERTICES, size=(20000, 3)).astype(np.uint32),
        shapedirs=rng.normal(scale=0.01, size=(N_VERTICES, 3, N_SHAPE + N_EXPR)).astype(np.float32),
        posedirs=np.zeros((N_VERTICES, 3, 486), np.float32),  # pose blend shapes do not move joints
        J_regressor=regressor.astype(np.float32),
        weights=weights.astype(np.float32),
        kintree_table=kintree,
        hands_componentsl=np.eye(45, dtype=np.float32),
        hands_componentsr=np.eye(45, dtype=np.float32),
        hands_meanl=rng.normal(scale=0.3, size=45).astype(np.float32),
        hands_meanr=rng.normal(scale=0.3, size=45).astype(np.float32),
        lmk_faces_idx=rng.integers(0, 20000, size=51).astype(np.int64),
        lmk_bary_coords=rng.dirichlet(np.ones(3), size=51).astype(np.float32),
    )
    out = pathlib.Path(directory) / "smplx" / "SMPLX_NEUTRAL.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **data)
    return out
