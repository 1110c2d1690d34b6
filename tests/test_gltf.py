"""magjax export --format glb: the skinned armature and its animation, read back by glTF's rules, checked by the
Khronos validator; with an SMPL-X model file the mesh (skinned as smplx poses it) and the expressions as morph targets."""

import numpy as np
import pygltflib as gl
import pytest
from gltf_tools import validate
from scipy.spatial.transform import Rotation

from magjax.body import default_body_model, load_smplx_model
from magjax.body.frames import joint_positions
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.output.glb import accessor_array
from magjax.output.gltf import glb_joint_positions
from magjax.readers.beat2 import load_motion


def _accessor(g: gl.GLTF2, blob: bytes, index: int) -> np.ndarray:
    """An accessor of a file read by pygltflib (an independent reader of magjax's output), as [count, width]."""
    return accessor_array({"accessors": [a.to_dict() for a in g.accessors],
                           "bufferViews": [v.to_dict() for v in g.bufferViews]}, blob, index)


def _clip(tiny_corpus):
    return tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"


def _with_face(path, tmp_path, zero: bool = False):
    """A copy of the clip with its expression coefficients (the synthetic corpus' own face track), or zeroed."""
    with np.load(path) as d:
        data = dict(d)
    assert np.abs(data["expressions"]).max() > 0
    if zero:
        data["expressions"] = np.zeros_like(data["expressions"])
    out = tmp_path / ("body.npz" if zero else "face.npz")
    np.savez(out, **data)
    return out


@pytest.fixture(scope="module")
def exported(tiny_corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("glb") / "m.glb"
    assert main(["export", "--format", "glb", str(_clip(tiny_corpus)), "--out", str(out)]) == 0
    return out


def test_joints_follow_forward_kinematics(exported, tiny_corpus):
    """Every joint of the file's armature, by glTF's rules at every key, is where magjax's forward kinematics puts it."""
    motion = load_motion(_clip(tiny_corpus))
    names, pos = glb_joint_positions(str(exported))
    assert names == list(JOINT_NAMES) and pos.shape == (motion.num_frames, 55, 3)
    ref = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)
    np.testing.assert_allclose(pos, ref, atol=1e-5)  # metres
    g = gl.GLTF2().load_binary(str(exported))
    times = _accessor(g, g.binary_blob(), g.animations[0].samplers[0].input)[:, 0]
    np.testing.assert_allclose(np.diff(times), 1 / 30, atol=1e-6)  # 30 fps keys from 0
    assert times[0] == 0 and len(g.animations[0].channels) == 56  # 55 rotations + the pelvis' translation


def test_valid_for_the_khronos_validator(exported):
    report = validate(exported)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
    info = report["info"]
    assert info["hasSkins"] and info["animationCount"] == 1 and info["totalVertexCount"] > 0


def _skinned(path, frame: int) -> np.ndarray:
    """Vertices [V, 3] of the file's skinned mesh at a key, by glTF's rules: morph targets, then the skin."""
    g = gl.GLTF2().load_binary(str(path))
    blob = g.binary_blob()
    prim = g.meshes[0].primitives[0]
    v = _accessor(g, blob, prim.attributes.POSITION).astype(np.float64)
    anim = g.animations[0]
    weights_ch = [c for c in anim.channels if c.target.path == "weights"]
    if weights_ch:
        w = _accessor(g, blob, anim.samplers[weights_ch[0].sampler].output)[:, 0].reshape(-1, len(prim.targets))
        for k, target in enumerate(prim.targets):
            v = v + w[frame, k] * _accessor(g, blob, target["POSITION"] if isinstance(target, dict) else target.POSITION)
    joints = _accessor(g, blob, prim.attributes.JOINTS_0).astype(int)
    weights = _accessor(g, blob, prim.attributes.WEIGHTS_0).astype(np.float64)
    inverse_bind = _accessor(g, blob, g.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    world = _world_matrices(g, blob, frame)
    skin = np.stack([world[j] @ inverse_bind[k] for k, j in enumerate(g.skins[0].joints)])
    vh = np.concatenate([v, np.ones((len(v), 1))], 1)
    mats = np.einsum("vk,vkij->vij", weights, skin[joints])
    return np.einsum("vij,vj->vi", mats, vh)[:, :3]


def _world_matrices(g, blob, frame):
    keyed = {(c.target.node, c.target.path): _accessor(g, blob, g.animations[0].samplers[c.sampler].output)
             for c in g.animations[0].channels}
    parent = {c: i for i, nd in enumerate(g.nodes) for c in (nd.children or [])}
    out = {}

    def world(i):
        if i not in out:
            nd = g.nodes[i]
            local = np.eye(4)
            rot = keyed.get((i, "rotation"), [nd.rotation or [0, 0, 0, 1]] * (frame + 1))[frame]
            local[:3, :3] = Rotation.from_quat(rot).as_matrix()
            local[:3, 3] = keyed.get((i, "translation"), [nd.translation or [0, 0, 0]] * (frame + 1))[frame]
            out[i] = local if i not in parent else world(parent[i]) @ local
        return out[i]

    return {i: world(i) for i in range(len(g.nodes))}


def test_the_smplx_mesh_skinned_as_smplx_poses_it(tiny_corpus, smplx_model_file, tmp_path):
    """With a model file (four blend weights a vertex here, as glTF's skin carries; no pose correctives), the
    file's mesh at each checked frame, expressions included, is smplx's own vertices; valid for the validator."""
    smplx = pytest.importorskip("smplx")  # noqa: F841 (the reference)
    from magjax.output.render import mesh_vertices

    with np.load(smplx_model_file) as d:
        data = dict(d)
    w = data["weights"]
    top = np.argsort(-w, axis=1)[:, 2:]
    np.put_along_axis(w, top, 0.0, axis=1)  # two joints a vertex: exact under a 4-influence skin
    data["weights"] = (w / w.sum(1, keepdims=True)).astype(np.float32)
    model = tmp_path / "smplx" / "SMPLX_NEUTRAL.npz"
    model.parent.mkdir()
    np.savez(model, **data)
    clip = _with_face(_clip(tiny_corpus), tmp_path)
    out = tmp_path / "mesh.glb"
    assert main(["export", "--format", "glb", str(clip), "--smplx-model", str(model), "--out", str(out)]) == 0
    motion = load_motion(clip)
    body = load_smplx_model(model)
    ref, _ = mesh_vertices(str(model.parent.parent), motion, 31, body)
    # SMPL-X regresses its joints from the expressed template too; a glTF skin's joints stay at their rest: the mesh
    # is off by at most about that joint shift (its rotation about the joint's parent adds nothing to the length)
    shift = np.linalg.norm(np.asarray(body.shaped_joints(motion.betas, motion.expressions[:31]))
                           - np.asarray(body.shaped_joints(motion.betas)), axis=-1).max()
    assert shift > 0
    for frame in (0, 30):
        np.testing.assert_allclose(_skinned(out, frame), ref[frame], atol=2e-5 + 2 * shift)
    body_only = _with_face(_clip(tiny_corpus), tmp_path, zero=True)  # no expressions: no morph targets, exact
    plain = tmp_path / "plain.glb"
    assert main(["export", "--format", "glb", str(body_only), "--smplx-model", str(model), "--out", str(plain)]) == 0
    ref, _ = mesh_vertices(str(model.parent.parent), load_motion(body_only), 31, body)
    np.testing.assert_allclose(_skinned(plain, 30), ref[30], atol=2e-5)
    assert gl.GLTF2().load_binary(str(plain)).meshes[0].primitives[0].targets in (None, [])
    g = gl.GLTF2().load_binary(str(out))
    assert len(g.meshes[0].primitives[0].targets) == body.num_expressions
    (channel,) = [c for c in g.animations[0].channels if c.target.path == "weights"]
    keyed = _accessor(g, g.binary_blob(), g.animations[0].samplers[channel.sampler].output).reshape(-1, body.num_expressions)
    np.testing.assert_array_equal(keyed, motion.expressions[:, : body.num_expressions])  # the coefficients, frame by frame
    report = validate(out)
    assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
    assert report["info"]["hasMorphTargets"]
    _, pos = glb_joint_positions(str(out))
    np.testing.assert_allclose(pos, joint_positions(body, motion.poses, motion.betas, motion.trans), atol=1e-5)


def test_bad_exports_are_one_line(tiny_corpus, tmp_path, capsys):
    clip = str(_clip(tiny_corpus))
    for args, words in ((["--out", str(tmp_path / "m.bvh")], "ending in .glb"),
                        (["--out", str(tmp_path / "m.glb"), "--scale", "100"], "--scale is for BVH only"),
                        (["--out", str(tmp_path / "m.glb"), "--smplx-model", str(tmp_path / "none.npz")], "none.npz")):
        assert main(["export", "--format", "glb", clip, *args]) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1
    assert main(["export", "--format", "glb", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.glb")]) == 2
    assert not list(tmp_path.glob("*.glb*"))  # nothing half-written
