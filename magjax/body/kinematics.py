"""SMPL-X forward kinematics in JAX: joint positions from axis-angle poses, betas, expressions, trans.

Joint positions of SMPL-X depend only on the shaped rest skeleton and the kinematic chain, so a
``BodyModel`` stores just that: rest joints ``J(beta, psi) = J0 + S beta + E psi`` (the J_regressor
applied to the template and to the shape/expression blend shapes) plus the hand mean pose.

Two sources:

* ``load_smplx_model(path)``: an SMPL-X model file (``SMPLX_NEUTRAL_2020.npz`` etc.) that the user
  has under the SMPL-X licence; matches the ``smplx`` package's first 55 joints.
* ``default_body_model()``: the built-in skeleton (no model file needed), see
  ``magjax/body/assets/NOTICE.md`` for its source and licence.

Dimension legend: ``[...]`` any leading dims (e.g. ``[B, T]``), S betas, E expression coefficients.
"""

from __future__ import annotations

import functools
import importlib.resources
import os
import zipfile

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from magjax.body import skeleton
from magjax.body.geometry import axis_angle_to_matrix
from magjax.core.errors import ModelFileError

_SHAPE_SPACE_DIM = 300  # smplx's SMPL-X constants: real model files carry 300 betas + 100 expressions
_EXPRESSION_SPACE_DIM = 100


@flax.struct.dataclass
class BodyModel:
    """Shape-dependent rest skeleton of SMPL-X (a pytree; pass it into jitted functions).

    Attributes:
      rest_joints: [55, 3] rest joint positions at beta = 0, psi = 0 (metres, y up, +x = body left).
      shape_dirs: [55, 3, S] joint offsets per unit beta.
      expr_dirs: [55, 3, E] joint offsets per unit expression coefficient.
      hand_mean: [90] SMPL-X hand mean pose (left 45 then right 45), added unless flat_hand_mean.
      parents: static, the kinematic tree (``skeleton.PARENTS``).
      source: static, where the numbers came from (file path or ``"builtin"``).
    """

    rest_joints: jnp.ndarray
    shape_dirs: jnp.ndarray
    expr_dirs: jnp.ndarray
    hand_mean: jnp.ndarray
    parents: tuple[int, ...] = flax.struct.field(pytree_node=False, default=skeleton.PARENTS)
    source: str = flax.struct.field(pytree_node=False, default="")

    @property
    def num_betas(self) -> int:
        """Shape coefficients the model has."""
        return self.shape_dirs.shape[-1]

    @property
    def num_expressions(self) -> int:
        """Expression coefficients the model has."""
        return self.expr_dirs.shape[-1]

    def shaped_joints(self, betas=None, expressions=None):
        """Rest joints for a shape: betas [..., S'] and expressions [..., E'] -> [..., 55, 3].

        Coefficients beyond the model's S (E) are ignored, missing ones count as 0 (BEAT2 stores 300
        betas; the built-in skeleton has 10 shape directions).
        """
        joints = self.rest_joints
        for coeffs, dirs in ((betas, self.shape_dirs), (expressions, self.expr_dirs)):
            if coeffs is None or dirs.shape[-1] == 0:
                continue
            coeffs = jnp.asarray(coeffs, joints.dtype)
            n = min(coeffs.shape[-1], dirs.shape[-1])
            joints = joints + jnp.einsum("...s,jcs->...jc", coeffs[..., :n], dirs[..., :n])
        return joints


def _check_keys(data, path, keys):
    missing = [k for k in keys if k not in data]
    if missing:
        raise ModelFileError(
            f"{path}: not an SMPL-X model file, missing keys {missing}; pass the SMPLX_*.npz from the SMPL-X download"
        )


def load_smplx_model(path: str | os.PathLike, *, num_betas: int = 300, num_expressions: int = 100) -> BodyModel:
    """Read an SMPL-X model ``.npz`` into a ``BodyModel``.

    Follows the ``smplx`` package: a file with >= 400 blend shapes holds 300 betas then 100
    expressions; a smaller file holds 10 betas then 10 expressions.

    Args:
      path: the ``.npz`` (e.g. ``smplx_models/smplx/SMPLX_NEUTRAL_2020.npz``). ``.pkl`` model files are
        not read (no unpickling); convert them to .npz with the SMPL-X tools.
      num_betas: shape coefficients to keep (at most 300).
      num_expressions: expression coefficients to keep (at most 100).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ModelFileError(f"SMPL-X model file not found: {path}; pass --smplx-model with the path to SMPLX_NEUTRAL_2020.npz")
    if path.endswith(".pkl"):
        raise ModelFileError(f"{path}: .pkl model files are not unpickled; use the .npz release of the SMPL-X model")
    try:
        with np.load(path, allow_pickle=False) as data:
            _check_keys(data, path, ("v_template", "shapedirs", "J_regressor", "kintree_table"))
            v_template = np.asarray(data["v_template"], np.float64)
            shapedirs = np.asarray(data["shapedirs"], np.float64)
            regressor = np.asarray(data["J_regressor"], np.float64)
            kintree = np.asarray(data["kintree_table"])
            hands_l = np.asarray(data["hands_meanl"], np.float64) if "hands_meanl" in data else np.zeros(45)
            hands_r = np.asarray(data["hands_meanr"], np.float64) if "hands_meanr" in data else np.zeros(45)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"{path}: cannot read as an .npz SMPL-X model ({exc}); re-download the model file") from None
    n_vertices = v_template.shape[0]
    if v_template.ndim != 2 or v_template.shape[1] != 3:
        raise ModelFileError(f"{path}: v_template must be [V, 3], got {v_template.shape}")
    if regressor.shape != (skeleton.NUM_JOINTS, n_vertices):
        raise ModelFileError(f"{path}: J_regressor must be [55, {n_vertices}] for SMPL-X, got {regressor.shape}")
    if shapedirs.ndim == 2:
        shapedirs = shapedirs[:, :, None]
    if shapedirs.shape[:2] != (n_vertices, 3):
        raise ModelFileError(f"{path}: shapedirs must be [{n_vertices}, 3, S], got {shapedirs.shape}")
    parents = tuple(int(p) for p in kintree[0])
    parents = (-1,) + parents[1:]
    if parents != skeleton.PARENTS:
        raise ModelFileError(f"{path}: kinematic tree is not SMPL-X's 55-joint tree; pass an SMPL-X (not SMPL/SMPL-H) model")
    if shapedirs.shape[-1] >= _SHAPE_SPACE_DIM + _EXPRESSION_SPACE_DIM:
        beta_dirs = shapedirs[:, :, : min(num_betas, _SHAPE_SPACE_DIM)]
        expr_dirs = shapedirs[:, :, _SHAPE_SPACE_DIM : _SHAPE_SPACE_DIM + min(num_expressions, _EXPRESSION_SPACE_DIM)]
    else:
        beta_dirs = shapedirs[:, :, : min(num_betas, 10)]
        expr_dirs = shapedirs[:, :, 10 : 10 + min(num_expressions, 10)]
    return BodyModel(
        rest_joints=jnp.asarray(regressor @ v_template, jnp.float32),
        shape_dirs=jnp.asarray(np.einsum("jv,vcs->jcs", regressor, beta_dirs), jnp.float32),
        expr_dirs=jnp.asarray(np.einsum("jv,vcs->jcs", regressor, expr_dirs), jnp.float32),
        hand_mean=jnp.asarray(np.concatenate([hands_l.reshape(45), hands_r.reshape(45)]), jnp.float32),
        source=path,
    )


@functools.cache
def default_body_model() -> BodyModel:
    """The built-in SMPL-X-like skeleton (no model file needed); see assets/NOTICE.md."""
    ref = importlib.resources.files("magjax.body") / "assets" / "default_skeleton.npz"
    with ref.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
        return BodyModel(
            rest_joints=jnp.asarray(data["rest_joints"], jnp.float32),
            shape_dirs=jnp.asarray(data["shape_dirs"], jnp.float32),
            expr_dirs=jnp.zeros((skeleton.NUM_JOINTS, 3, 0), jnp.float32),
            hand_mean=jnp.asarray(data["hand_mean"], jnp.float32),
            source="builtin",
        )


def resolve_body_model(smplx_model: str | os.PathLike | None = None) -> BodyModel:
    """``load_smplx_model(smplx_model)`` when a path is given, else the built-in skeleton."""
    return default_body_model() if smplx_model is None else load_smplx_model(smplx_model)


def forward_kinematics(
    body: BodyModel,
    poses,
    betas=None,
    expressions=None,
    trans=None,
    *,
    flat_hand_mean: bool = False,
    return_rotations: bool = False,
):
    """Joint positions of SMPL-X (the first 55 joints of ``smplx``'s output).

    Args:
      body: the rest skeleton.
      poses: [..., 165] axis-angle (BEAT2 ``poses``), or [..., 55, 3].
      betas: optional [..., S'] (or [S'], broadcast) shape coefficients.
      expressions: optional [..., E'] expression coefficients (they move the jaw/eye joints slightly).
      trans: optional [..., 3] root translation in metres.
      flat_hand_mean: smplx's flag. False (smplx's and EMAGE's default) adds the SMPL-X hand mean pose
        to the hand rotations, so zero hand parameters give relaxed hands.
      return_rotations: also return the global joint rotations.
    Returns:
      joints [..., 55, 3] (and global rotations [..., 55, 3, 3] when asked).
    """
    poses = jnp.asarray(poses, jnp.float32)
    if poses.shape[-1] == 165:
        poses = poses.reshape(*poses.shape[:-1], 55, 3)
    if poses.shape[-2:] != (55, 3):
        raise ValueError(f"poses must be [..., 165] or [..., 55, 3], got {poses.shape}")
    if not flat_hand_mean:
        poses = poses.at[..., 25:, :].add(body.hand_mean.reshape(30, 3))
    lead = poses.shape[:-2]
    rest = jnp.broadcast_to(body.shaped_joints(betas, expressions), lead + (55, 3))
    local = axis_angle_to_matrix(poses)
    # Walk the tree once (parents come before children); XLA fuses the 54 small steps.
    rot, pos = [local[..., 0, :, :]], [rest[..., 0, :]]
    for j, parent in enumerate(body.parents[1:], start=1):
        offset = rest[..., j, :] - rest[..., parent, :]
        pos.append(pos[parent] + jnp.einsum("...ij,...j->...i", rot[parent], offset))
        rot.append(rot[parent] @ local[..., j, :, :])
    pos = jnp.stack(pos, axis=-2)
    if trans is not None:
        pos = pos + jnp.asarray(trans, pos.dtype)[..., None, :]
    return (pos, jnp.stack(rot, axis=-3)) if return_rotations else pos


forward_kinematics_jit = jax.jit(forward_kinematics, static_argnames=("flat_hand_mean", "return_rotations"))
