"""Rotation geometry in JAX: axis-angle, rotation matrices, 6D rotations, geodesic distance.

Conventions (EMAGE / pytorch3d, which EMAGE's FGD evaluator was trained on):

* a rotation matrix ``R`` acts on column vectors, ``x' = R @ x``; axis-angle ``r = theta * axis``
  gives ``R = exp([r]_x)`` (Rodrigues).
* **rot6d is the first two ROWS of R, flattened row-major**: ``[R00, R01, R02, R10, R11, R12]``.
  The inverse is Gram-Schmidt on the two 3-vectors, with the third row their cross product.

Every function is batched over any leading dimensions ``[...]``, jit-able, differentiable (no NaN
gradients at angle 0 or pi), and float32-accurate both near the identity and near a half turn.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "axis_angle_to_rot6d",
    "rot6d_to_axis_angle",
    "matrix_to_quaternion",
    "quaternion_to_axis_angle",
    "geodesic_distance",
    "IDENTITY_ROT6D",
]

#: rot6d of the identity rotation, ``[1, 0, 0, 0, 1, 0]``.
IDENTITY_ROT6D = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)

_SMALL = 1e-4  # below this angle (rad) the Taylor series are exact to float32 precision


def _safe_norm(v, axis=-1, keepdims=False):
    """Euclidean norm whose gradient is 0 (not NaN) at the zero vector."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def _skew(v):
    """Cross-product matrices: v [..., 3] -> [..., 3, 3] with skew(v) @ x = v x x."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([zero, -z, y], axis=-1),
            jnp.stack([z, zero, -x], axis=-1),
            jnp.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def axis_angle_to_matrix(axis_angle):
    """Rodrigues' formula.

    Args:
      axis_angle: [..., 3] rotation vectors (angle in radians times unit axis).
    Returns:
      [..., 3, 3] rotation matrices.
    """
    axis_angle = jnp.asarray(axis_angle)
    theta2 = jnp.sum(axis_angle * axis_angle, axis=-1)
    small = theta2 < _SMALL**2
    safe_t2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe_t2)
    # a = sin(t)/t, b = (1 - cos t)/t^2, both with Taylor series near 0.
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe_t2)
    # R = I + a K + b K^2 with K^2 = v v^T - theta^2 I (no batched 3x3 matmul: 2x faster on CPU).
    k = _skew(axis_angle)
    eye = jnp.eye(3, dtype=k.dtype)
    outer = axis_angle[..., :, None] * axis_angle[..., None, :]
    return (1.0 - b * theta2)[..., None, None] * eye + a[..., None, None] * k + b[..., None, None] * outer


def matrix_to_quaternion(matrix):
    """Rotation matrices to unit quaternions ``(w, x, y, z)`` with ``w >= 0``.

    Uses the numerically stable branch selection (largest of the four candidate denominators), so it
    is accurate for every rotation, half turns included.

    Args:
      matrix: [..., 3, 3].
    Returns:
      [..., 4] quaternions, real part first.
    """
    m = jnp.asarray(matrix)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * q_i^2 for i = w, x, y, z.
    sq = jnp.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    q_abs = jnp.sqrt(jnp.maximum(sq, 1e-12))  # 2 * |q_i|; never 0 for the selected branch
    # Row i is the quaternion scaled by 4 * q_i (valid where q_i is large).
    cand = jnp.stack(
        [
            jnp.stack([q_abs[..., 0] ** 2, m21 - m12, m02 - m20, m10 - m01], axis=-1),
            jnp.stack([m21 - m12, q_abs[..., 1] ** 2, m10 + m01, m02 + m20], axis=-1),
            jnp.stack([m02 - m20, m10 + m01, q_abs[..., 2] ** 2, m12 + m21], axis=-1),
            jnp.stack([m10 - m01, m20 + m02, m21 + m12, q_abs[..., 3] ** 2], axis=-1),
        ],
        axis=-2,
    )
    cand = cand / (2.0 * q_abs[..., :, None])
    best = jnp.argmax(sq, axis=-1)
    q = jnp.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / _safe_norm(q, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def quaternion_to_axis_angle(quaternion):
    """Unit quaternions ``(w, x, y, z)`` to rotation vectors with angle in [0, pi].

    Args:
      quaternion: [..., 4], real part first (need not have ``w >= 0``).
    Returns:
      [..., 3].
    """
    q = jnp.asarray(quaternion)
    q = jnp.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    s = _safe_norm(xyz)  # sin(theta / 2)
    theta = 2.0 * jnp.arctan2(s, q[..., 0])
    small = s < _SMALL
    safe_s = jnp.where(small, 1.0, s)
    # theta / sin(theta/2) -> 2 + theta^2 / 12 as theta -> 0 (w ~ 1 there).
    scale = jnp.where(small, 2.0 + theta**2 / 12.0, theta / safe_s)
    return xyz * scale[..., None]


def matrix_to_axis_angle(matrix):
    """Rotation matrices [..., 3, 3] to rotation vectors [..., 3] (angle in [0, pi])."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def matrix_to_rot6d(matrix):
    """First two rows of R, row-major: [..., 3, 3] -> [..., 6]."""
    matrix = jnp.asarray(matrix)
    return matrix[..., :2, :].reshape(*matrix.shape[:-2], 6)


def rot6d_to_matrix(rot6d):
    """Gram-Schmidt: [..., 6] -> [..., 3, 3]; rows b1, b2 from the two 3-vectors, b3 = b1 x b2."""
    rot6d = jnp.asarray(rot6d)
    a1, a2 = rot6d[..., :3], rot6d[..., 3:]
    b1 = a1 / jnp.maximum(_safe_norm(a1, keepdims=True), 1e-8)
    a2 = a2 - jnp.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / jnp.maximum(_safe_norm(a2, keepdims=True), 1e-8)
    b3 = jnp.cross(b1, b2)
    return jnp.stack([b1, b2, b3], axis=-2)


def axis_angle_to_rot6d(axis_angle):
    """[..., 3] -> [..., 6]."""
    return matrix_to_rot6d(axis_angle_to_matrix(axis_angle))


def rot6d_to_axis_angle(rot6d):
    """[..., 6] -> [..., 3]."""
    return matrix_to_axis_angle(rot6d_to_matrix(rot6d))


def geodesic_distance(r1, r2):
    """Angle in radians of the relative rotation ``R1 @ R2^T``, in [0, pi].

    Computed as ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``, which stays accurate near 0 and pi where
    the textbook ``arccos((tr R - 1) / 2)`` (EMAGE's GeodesicLoss) loses float32 precision.

    Args:
      r1, r2: [..., 3, 3] rotation matrices (broadcastable).
    Returns:
      [...] angles.
    """
    rel = jnp.asarray(r1) @ jnp.swapaxes(jnp.asarray(r2), -1, -2)
    cos = (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0) * 0.5
    vee = jnp.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * _safe_norm(vee)
    return jnp.arctan2(sin, cos)
