import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from magjax.body import geometry as g


def _random_rotvecs(n, seed=0, max_angle=np.pi):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=(n, 1))


def test_known_rotation_quarter_turn_about_z():
    r = np.asarray(g.axis_angle_to_matrix(jnp.asarray([0.0, 0.0, np.pi / 2])))
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], atol=1e-6)


def test_axis_angle_to_matrix_matches_scipy():
    v = _random_rotvecs(500)
    np.testing.assert_allclose(g.axis_angle_to_matrix(v.astype(np.float32)), Rotation.from_rotvec(v).as_matrix(), atol=1e-6)


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-5, 1e-3, 0.5, 2.0, np.pi - 1e-3, np.pi - 1e-5, np.pi])
def test_matrix_to_axis_angle_accurate_near_zero_and_pi(angle):
    axis = _random_rotvecs(200, seed=1, max_angle=1.0)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    mats = Rotation.from_rotvec(axis * angle).as_matrix().astype(np.float32)
    back = np.asarray(g.matrix_to_axis_angle(mats), np.float64)
    # Compare rotations (axis-angle is ambiguous at pi): the recovered one must reproduce the matrix.
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), mats, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=2e-6)


def test_rot6d_is_first_two_rows():
    mats = Rotation.from_rotvec(_random_rotvecs(10)).as_matrix().astype(np.float32)
    d6 = np.asarray(g.matrix_to_rot6d(mats))
    np.testing.assert_array_equal(d6, mats[:, :2, :].reshape(10, 6))
    np.testing.assert_allclose(g.rot6d_to_matrix(d6), mats, atol=1e-6)


def test_rot6d_to_matrix_is_gram_schmidt_on_noisy_input():
    rng = np.random.default_rng(3)
    d6 = rng.normal(size=(100, 6)).astype(np.float32)
    r = np.asarray(g.rot6d_to_matrix(d6))
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)
    first = d6[:, :3] / np.linalg.norm(d6[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(r[:, 0], first, atol=1e-6)  # first row keeps its direction
    assert np.all(np.einsum("ni,ni->n", r[:, 1], d6[:, 3:]) > 0)  # second row in the plane, same side


def test_axis_angle_rot6d_round_trip_batched():
    v = _random_rotvecs(2 * 3 * 55, seed=4, max_angle=3.0).reshape(2, 3, 55, 3).astype(np.float32)
    d6 = g.axis_angle_to_rot6d(v)
    assert d6.shape == (2, 3, 55, 6)
    back = np.asarray(g.rot6d_to_axis_angle(d6))
    np.testing.assert_allclose(back, v, atol=2e-5)


def test_geodesic_distance_known_angles():
    a = g.axis_angle_to_matrix(jnp.asarray([[0.3, 0.0, 0.0], [0.0, 0.0, 1e-4], [0.0, np.pi, 0.0]]))
    d = np.asarray(g.geodesic_distance(a, jnp.eye(3)))
    np.testing.assert_allclose(d, [0.3, 1e-4, np.pi], rtol=1e-5, atol=1e-7)
    # symmetric, and the distance between two rotations about the same axis is the angle difference
    b = g.axis_angle_to_matrix(jnp.asarray([1.0, 0.0, 0.0]))
    c = g.axis_angle_to_matrix(jnp.asarray([0.25, 0.0, 0.0]))
    np.testing.assert_allclose(g.geodesic_distance(b, c), 0.75, rtol=1e-5)
    np.testing.assert_allclose(g.geodesic_distance(c, b), 0.75, rtol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-6, np.pi])
def test_gradients_finite_at_zero_and_pi(angle):
    v = jnp.asarray([[angle, 0.0, 0.0], [0.0, angle, 0.0]], jnp.float32)
    fns = [
        lambda x: g.geodesic_distance(g.axis_angle_to_matrix(x), jnp.eye(3)).sum(),
        lambda x: g.matrix_to_axis_angle(g.axis_angle_to_matrix(x)).sum(),
        lambda x: g.rot6d_to_axis_angle(g.axis_angle_to_rot6d(x)).sum(),
    ]
    for f in fns:
        grad = jax.jit(jax.grad(f))(v)  # as a train step runs it (one program, not every operation compiled eagerly)
        assert np.all(np.isfinite(grad)), grad


def test_jit_and_quaternion_sign():
    q = jax.jit(g.matrix_to_quaternion)(Rotation.from_rotvec(_random_rotvecs(50, seed=5)).as_matrix().astype(np.float32))
    assert np.all(np.asarray(q)[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
