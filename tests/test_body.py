import jax
import numpy as np
import pytest

from magjax.body import (
    PARENTS,
    default_body_model,
    foot_contact,
    forward_kinematics,
    load_smplx_model,
    merge_parts,
    skeleton,
    split_parts,
)
from magjax.body.geometry import IDENTITY_ROT6D, axis_angle_to_rot6d
from magjax.body.parts import MOTION_CHUNK, _chunk_to_parts, motion_to_parts
from magjax.core.errors import ModelFileError
from magjax.core.parts import EMAGE_PARTS


def test_skeleton_layout_matches_emage():
    assert len(skeleton.JOINT_NAMES) == 55 and skeleton.JOINT_NAMES[22] == "jaw"
    assert skeleton.JOINT_NAMES[25] == "left_index1" and skeleton.JOINT_NAMES[54] == "right_thumb3"
    assert PARENTS[20] == 18 and PARENTS[25] == 20 and PARENTS[40] == 21 and PARENTS[22] == 15
    parts = set().union(*(p.joints for p in EMAGE_PARTS))
    assert parts == set(range(55)) - {22, 23, 24}
    assert [len(p.joints) for p in EMAGE_PARTS] == [13, 30, 9]
    assert {p.name: p.dim for p in EMAGE_PARTS} == {"upper": 78, "hands": 180, "lower": 61}
    with pytest.raises(KeyError, match="unknown SMPL-X joint"):
        skeleton.joint_index("left_hand")


def test_split_merge_round_trip():
    rng = np.random.default_rng(0)
    rot6d = np.asarray(axis_angle_to_rot6d(rng.normal(size=(2, 7, 55, 3)).astype(np.float32)))
    trans = rng.normal(size=(2, 7, 3)).astype(np.float32)
    contact = (rng.uniform(size=(2, 7, 4)) > 0.5).astype(np.float32)
    parts = split_parts(rot6d.reshape(2, 7, 330), trans, contact)
    assert {k: v.shape for k, v in parts.items()} == {"upper": (2, 7, 78), "hands": (2, 7, 180), "lower": (2, 7, 61)}
    # upper's first joint is spine1 (3); lower's first is the pelvis; lower ends with trans then contact
    np.testing.assert_array_equal(parts["upper"][..., :6], rot6d[:, :, 3])
    np.testing.assert_array_equal(parts["lower"][..., :6], rot6d[:, :, 0])
    np.testing.assert_array_equal(parts["lower"][..., 54:57], trans)
    np.testing.assert_array_equal(parts["lower"][..., 57:], contact)
    full, t, c, _ = merge_parts(parts)
    keep = np.r_[0:22, 25:55]
    np.testing.assert_array_equal(np.asarray(full)[:, :, keep], rot6d[:, :, keep])
    np.testing.assert_array_equal(np.asarray(full)[:, :, 22], np.broadcast_to(IDENTITY_ROT6D, (2, 7, 6)))
    np.testing.assert_array_equal(t, trans)
    np.testing.assert_array_equal(c, contact)
    full_jaw = merge_parts(parts, jaw=rot6d[:, :, 22]).rot6d
    np.testing.assert_array_equal(np.asarray(full_jaw)[:, :, 22], rot6d[:, :, 22])


def test_split_merge_reject_wrong_shapes():
    with pytest.raises(ValueError, match="55, 6"):
        split_parts(np.zeros((4, 54, 6)), np.zeros((4, 3)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="hands"):
        merge_parts({"upper": np.zeros((4, 78)), "hands": np.zeros((4, 170)), "lower": np.zeros((4, 61))})


def test_default_skeleton_is_human_sized():
    body = default_body_model()
    j = np.asarray(body.rest_joints)
    assert body.source == "builtin" and body.num_betas == 10
    height = j[15, 1] - min(j[10, 1], j[11, 1])  # head joint above the feet
    assert 1.3 < height < 1.8
    assert j[16, 0] > 0 > j[17, 0]  # left shoulder on +x
    np.testing.assert_allclose(j[22:25, 1] - j[15, 1], [-0.015, 0.045, 0.045], atol=1e-6)


def test_fk_zero_pose_gives_rest_joints_and_trans_adds():
    body = default_body_model()
    zero = np.zeros((3, 165), np.float32)
    j = np.asarray(forward_kinematics(body, zero, flat_hand_mean=True))
    np.testing.assert_allclose(j, np.broadcast_to(body.rest_joints, (3, 55, 3)), atol=1e-6)
    moved = np.asarray(forward_kinematics(body, zero, trans=np.asarray([0.1, -0.2, 0.3], np.float32), flat_hand_mean=True))
    np.testing.assert_allclose(moved - j, np.broadcast_to([0.1, -0.2, 0.3], j.shape), atol=1e-6)
    # the hand mean bends the fingers but leaves the body alone
    relaxed = np.asarray(forward_kinematics(body, zero))
    np.testing.assert_allclose(relaxed[:, :25], j[:, :25], atol=1e-6)
    assert np.abs(relaxed[:, 25:] - j[:, 25:]).max() > 0.005


def test_fk_root_rotation_rotates_about_the_pelvis():
    body = default_body_model()
    pose = np.zeros(165, np.float32)
    pose[1] = np.pi / 2  # 90 degrees about y: +z (forward) goes to +x
    j = np.asarray(forward_kinematics(body, pose, flat_hand_mean=True))
    rest = np.asarray(body.rest_joints)
    rel, rel_rest = j - j[0], rest - rest[0]
    expected = np.stack([rel_rest[:, 2], rel_rest[:, 1], -rel_rest[:, 0]], -1)
    np.testing.assert_allclose(rel, expected, atol=1e-6)
    np.testing.assert_allclose(j[0], rest[0], atol=1e-7)


def test_fk_elbow_bend_keeps_bone_lengths():
    body = default_body_model()
    rng = np.random.default_rng(0)
    poses = rng.normal(scale=0.8, size=(5, 165)).astype(np.float32)
    j = np.asarray(forward_kinematics(body, poses, flat_hand_mean=True))
    rest = np.asarray(body.rest_joints)
    for child in range(1, 55):
        p = PARENTS[child]
        np.testing.assert_allclose(np.linalg.norm(j[:, child] - j[:, p], axis=-1),
                                   np.linalg.norm(rest[child] - rest[p]), atol=1e-5)


def test_fk_betas_change_the_skeleton():
    body = default_body_model()
    zero = np.zeros(165, np.float32)
    betas = np.zeros(300, np.float32)
    betas[0] = 2.0
    a = np.asarray(forward_kinematics(body, zero, betas))
    b = np.asarray(forward_kinematics(body, zero))
    assert np.abs(a - b).max() > 0.01


@pytest.mark.torch
def test_fk_matches_smplx_package(smplx_model_file):
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    rng = np.random.default_rng(1)
    n = 6
    poses = rng.normal(scale=0.6, size=(n, 165)).astype(np.float32)
    betas = rng.normal(size=(n, 10)).astype(np.float32)
    expr = rng.normal(size=(n, 10)).astype(np.float32)
    trans = rng.normal(size=(n, 3)).astype(np.float32)
    body = load_smplx_model(smplx_model_file)
    assert body.num_betas == 10 and body.num_expressions == 10
    for flat in (False, True):
        model = smplx.create(str(smplx_model_file.parent.parent), model_type="smplx", ext="npz", use_pca=False,
                             flat_hand_mean=flat, num_betas=10, num_expression_coeffs=10, batch_size=n)
        p = lambda a, b: torch.from_numpy(poses[:, a:b])
        with torch.no_grad():
            out = model(betas=torch.from_numpy(betas), expression=torch.from_numpy(expr), transl=torch.from_numpy(trans),
                        global_orient=p(0, 3), body_pose=p(3, 66), jaw_pose=p(66, 69), leye_pose=p(69, 72),
                        reye_pose=p(72, 75), left_hand_pose=p(75, 120), right_hand_pose=p(120, 165))
        ours = np.asarray(forward_kinematics(body, poses, betas, expr, trans, flat_hand_mean=flat))
        np.testing.assert_allclose(ours, out.joints[:, :55].numpy(), atol=1e-5, rtol=0)


def test_load_smplx_model_errors(tmp_path, smplx_model_file):
    with pytest.raises(ModelFileError, match="not found.*--smplx-model"):
        load_smplx_model(tmp_path / "SMPLX_NEUTRAL_2020.npz")
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    pkl.write_bytes(b"\x80\x04N.")
    with pytest.raises(ModelFileError, match="not unpickled"):
        load_smplx_model(pkl)
    partial = tmp_path / "partial.npz"
    np.savez(partial, v_template=np.zeros((10, 3)))
    with pytest.raises(ModelFileError, match="missing keys"):
        load_smplx_model(partial)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(smplx_model_file.read_bytes()[: 100000])
    with pytest.raises(ModelFileError, match="cannot read"):
        load_smplx_model(truncated)
    smpl_like = tmp_path / "smplh.npz"
    with np.load(smplx_model_file) as d:
        data = dict(d)
    data["kintree_table"] = data["kintree_table"].copy()
    data["kintree_table"][0, 30] = 2
    np.savez(smpl_like, **data)
    with pytest.raises(ModelFileError, match="kinematic tree"):
        load_smplx_model(smpl_like)


def test_foot_contact_rule():
    t = 6
    joints = np.zeros((t, 55, 3), np.float32)
    # left ankle moves 2 cm per frame from frame 2 to 4; right foot moves 5 mm per frame (still contact)
    joints[3:, 7, 0] = 0.02
    joints[4:, 7, 0] = 0.04
    joints[:, 11, 2] = 0.005 * np.arange(t)
    c = np.asarray(foot_contact(joints))
    assert c.shape == (t, 4)
    np.testing.assert_array_equal(c[:, 0], [1, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(c[:, 3], 1)
    np.testing.assert_array_equal(c[-1], 1)  # last frame counts as contact
    np.testing.assert_array_equal(np.asarray(foot_contact(joints, threshold=0.004))[:-1, 3], 0)


@pytest.mark.parametrize("frames", [1, 7, MOTION_CHUNK, MOTION_CHUNK + 1, 2 * MOTION_CHUNK + 300])
def test_motion_to_parts_in_chunks_equals_the_whole_sequence(frames):
    """Chunking (one compiled program for every length) changes nothing: rot6d, translation and the
    contact across chunk edges equal the unchunked computation; the last frame counts as contact."""
    rng = np.random.default_rng(frames)
    body = default_body_model()
    poses = rng.normal(0, 0.3, (frames, 165)).astype(np.float32)
    trans = np.cumsum(rng.normal(0, 0.006, (frames, 3)), 0).astype(np.float32)  # contact flips often
    betas, expr = rng.normal(0, 1, 300).astype(np.float32), rng.normal(0, 1, (frames, 100)).astype(np.float32)
    programs = _chunk_to_parts._cache_size()
    got = motion_to_parts(body, poses, trans, betas, expr)
    assert {k: v.shape for k, v in got.items()} == {p.name: (frames, p.dim) for p in EMAGE_PARTS}
    np.testing.assert_array_equal(got["lower"][-1, -4:], 1)
    if frames > 1:
        joints = forward_kinematics(body, poses, betas, expr, trans)
        want = split_parts(axis_angle_to_rot6d(poses.reshape(-1, 55, 3)), trans, foot_contact(joints))
        for k in want:
            np.testing.assert_allclose(got[k], np.asarray(want[k]), rtol=0, atol=1e-6, err_msg=k)
    # every length shares one program per (split, betas and expressions given or not): here EMAGE's, with both
    assert _chunk_to_parts._cache_size() - programs <= 1


def test_per_frame_functions_in_chunks_equal_the_whole_sequence():
    """Forward kinematics and the rotation conversions in fixed chunks (one compiled program for every
    length) equal the computation on the whole sequence, across a chunk edge and for one frame."""
    from magjax.body import frames
    from magjax.body.geometry import rot6d_to_axis_angle
    from magjax.body.kinematics import forward_kinematics_jit

    body = default_body_model()
    rng = np.random.default_rng(0)
    betas = rng.normal(0, 1, 300).astype(np.float32)
    whole_rot6d, whole_poses = jax.jit(axis_angle_to_rot6d), jax.jit(rot6d_to_axis_angle)
    frames._fk.clear_cache()  # count only this test's compiles (another test on this worker may have run it)
    for n in (1, 13):  # 13 = 8 + 5: the last chunk is edge-padded
        poses = rng.normal(0, 0.5, (n, 165)).astype(np.float32)
        trans = rng.normal(0, 1, (n, 3)).astype(np.float32)
        want = np.asarray(forward_kinematics_jit(body, poses, betas, trans=trans))
        np.testing.assert_allclose(frames.joint_positions(body, poses, betas, trans, chunk=8), want, rtol=0, atol=1e-5)
        r6 = frames.poses_to_rot6d(poses, chunk=8)
        np.testing.assert_allclose(r6, np.asarray(whole_rot6d(poses.reshape(n, 55, 3))), rtol=0, atol=1e-6)
        back = frames.rot6d_to_poses(r6, chunk=8)
        np.testing.assert_allclose(back, np.asarray(whole_poses(r6)).reshape(n, 165), rtol=0, atol=1e-5)
    assert frames._fk._cache_size() == 1  # the 8-frame chunk, whatever the length
