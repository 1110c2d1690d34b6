"""Retargeting onto other humanoids (tests/avatars.py: Mixamo-named glTF, VRM 1.0, VRM 0.x facing -Z; other bone
lengths, an A-pose, random bone roll): each limb points where the motion's limb points, frame by frame; the feet stay
on the ground; the written avatar, evaluated by glTF's rules, moves so; the validator passes it; bad avatars are one line."""

import numpy as np
import pytest
from gltf_tools import validate

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.body.humanoid import SMPLX_BONES, bone_children
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.core.errors import ModelFileError
from magjax.output.avatar import load_avatar
from magjax.output.gltf import glb_node_positions
from magjax.output.retarget import retarget
from magjax.readers.beat2 import load_motion
from magjax.testing.avatars import write_avatar

KINDS = ("mixamo", "vrm1", "vrm0")


@pytest.fixture(scope="module")
def clip(tiny_corpus):
    return tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"


@pytest.fixture(scope="module")
def avatars(tmp_path_factory):
    root = tmp_path_factory.mktemp("avatars")
    return {k: write_avatar(root / f"{k}.{'glb' if k == 'mixamo' else 'vrm'}", k, seed=i) for i, k in enumerate(KINDS)}


def _directions(positions, pairs):
    d = np.stack([positions[:, b] - positions[:, a] for a, b in pairs], 1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _segments(avatar):
    """(avatar node pairs, SMPL-X joint pairs) of every mapped bone with a mapped child."""
    joint = {b: JOINT_NAMES.index(j) for j, b in SMPLX_BONES.items()}
    kids = bone_children(avatar.bones)
    pairs = [(b, k) for b, k in kids.items()]
    return [(avatar.bones[b], avatar.bones[k]) for b, k in pairs], [(joint[b], joint[k]) for b, k in pairs]


@pytest.mark.parametrize("kind", KINDS)
def test_limbs_point_where_the_motions_do(kind, avatars, clip):
    avatar = load_avatar(avatars[kind])
    assert avatar.kind == {"mixamo": "gltf", "vrm1": "vrm1",
                           "vrm0": "vrm0"}[kind] and len(avatar.bones) == (54 if kind == "mixamo" else 55)  # Mixamo has no jaw
    motion = load_motion(clip)
    moved = retarget(motion, default_body_model(), avatar)
    src = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)
    nodes, joints = _segments(avatar)
    assert len(nodes) == 38  # the spine and neck 4, legs 6, arms 6, hands 2, fingers 20
    world = np.full((motion.num_frames, len(avatar.names), 3), np.nan)
    world[:, list(moved.chain)] = moved.world  # the nodes it evaluated: the mapped bones and those above them
    assert set(moved.nodes) == set(avatar.bones.values()) and set(moved.chain) - set(moved.nodes) == {avatar.names.index("Armature")}
    cos = np.sum(_directions(world, nodes) * _directions(src, joints), -1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05  # every limb, every frame
    # the feet on the ground: the lower foot as high above the avatar's floor as the motion's, in its proportions
    feet_a = [avatar.bones[b] for b in ("leftFoot", "rightFoot", "leftToes", "rightToes")]
    feet_s = [JOINT_NAMES.index(j) for j in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
    floor_a = min(avatar.world[i, 1, 3] for i in feet_a)
    rest = np.asarray(default_body_model().shaped_joints(motion.betas))
    floor_s = rest[feet_s, 1].min()
    np.testing.assert_allclose(moved.positions(feet_a)[..., 1].min(1) - floor_a, moved.scale * (src[:, feet_s, 1].min(1) - floor_s),
                               atol=1e-6)
    assert 1.05 < moved.scale < 1.25  # the test avatars' legs are 1.15x


@pytest.mark.parametrize("kind", ["vrm1", pytest.param("mixamo", marks=pytest.mark.slow), pytest.param("vrm0", marks=pytest.mark.slow)])
def test_the_written_avatar_moves_so(kind, avatars, clip, tmp_path):
    out = tmp_path / "moved.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(avatars[kind]), "--out", str(out)]) == 0
    avatar = load_avatar(out)  # still the same humanoid (a VRM keeps its extension)
    assert avatar.kind == load_avatar(avatars[kind]).kind
    _, pos = glb_node_positions(str(out))
    motion = load_motion(clip)
    src = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)
    nodes, joints = _segments(avatar)
    cos = np.sum(_directions(pos, nodes) * _directions(src, joints), -1)
    assert pos.shape[0] == motion.num_frames and np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05
    report = validate(out)
    assert report["errors"] == 0, report["messages"]


@pytest.mark.parametrize("broken, words", [
    (dict(drop=("hips",)), "no hips"),
    (dict(drop=("leftLowerArm",)), "missing leftLowerArm"),
    (dict(humanoid=False), "without humanoid bones"),
])
def test_not_a_humanoid_is_one_line(broken, words, tmp_path, clip, capsys):
    kind = "vrm1" if "humanoid" in broken else "mixamo"
    path = write_avatar(tmp_path / f"bad.{'vrm' if kind == 'vrm1' else 'glb'}", kind, **broken)
    with pytest.raises(ModelFileError, match=words):
        load_avatar(path)
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(path), "--out", str(tmp_path / "m.glb")]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1 and not (tmp_path / "m.glb").exists()


def test_a_truncated_file_is_one_line(avatars, tmp_path, clip, capsys):
    data = avatars["vrm1"].read_bytes()
    cut = tmp_path / "cut.vrm"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(cut), "--out", str(tmp_path / "m.glb")]) == 2
    err = capsys.readouterr().err.strip()
    assert "cut.vrm" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_a_bone_map_names_another_humanoid(tmp_path, clip, capsys):
    """A glTF whose bones are named otherwise moves with a bone map file; a bad map is one line."""
    import json

    import pygltflib as gl

    path = write_avatar(tmp_path / "other.glb", "mixamo")
    g = gl.GLTF2().load_binary(str(path))
    renamed = {}
    for node in g.nodes:
        if node.name and node.name.startswith("mixamorig:"):
            node.name = "bone_" + node.name.split(":")[1].lower()
            renamed[node.name] = node.name
    g.save_binary(str(path))
    with pytest.raises(ModelFileError, match="not a humanoid"):
        load_avatar(path)
    from magjax.body.humanoid import BONE_MAPS

    bone_map = {b: "bone_" + n.lower() for b, n in BONE_MAPS["mixamo"].items() if "bone_" + n.lower() in renamed}
    (tmp_path / "map.json").write_text(json.dumps(bone_map))
    out = tmp_path / "moved.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(path), "--bone-map", str(tmp_path / "map.json"),
                 "--out", str(out)]) == 0
    assert len(load_avatar(path, bone_map).bones) == len(bone_map) >= 50
    (tmp_path / "bad.json").write_text(json.dumps({"pelvis_bone": "x"}))
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(path), "--bone-map", str(tmp_path / "bad.json"),
                 "--out", str(tmp_path / "m2.glb")]) == 2
    err = capsys.readouterr().err.strip()
    assert "unknown human bones ['pelvis_bone']" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("kind", ["vrm1", pytest.param("vrm0", marks=pytest.mark.slow)])
def test_the_written_vrm_carries_its_expressions(kind, avatars, clip, smplx_model_file, tmp_path):
    """With an SMPL-X model file the written VRM keys its expression presets (aa ih ou ee oh blink, from the face) as
    the morph-target weights they bind; the validator passes it."""
    from magjax.output.expressions import VRM_EXPRESSIONS, vrm_expressions
    from magjax.output.glb import accessor_array, read_glb
    from magjax.web.face_mesh import head_mesh

    out = tmp_path / "face.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(avatars[kind]), "--smplx-model", str(smplx_model_file),
                 "--out", str(out)]) == 0
    glb = read_glb(str(out), 2**30)
    (anim,) = glb.document["animations"]
    (channel,) = [c for c in anim["channels"] if c["target"]["path"] == "weights"]
    keyed = accessor_array(glb.document, glb.blob, anim["samplers"][channel["sampler"]]["output"]).reshape(-1, 6)  # 6 targets
    motion = load_motion(clip)
    names, want = vrm_expressions(motion.poses, motion.expressions, head_mesh(smplx_model_file))
    assert names == VRM_EXPRESSIONS and want.max() > 0
    np.testing.assert_allclose(keyed, np.clip(want, 0, 1), atol=1e-6)  # the test avatars bind preset k to target k
    assert validate(out)["errors"] == 0


def test_the_generated_clip_plays_first(avatars, clip, tmp_path):
    """A character with a clip of its own (the Mixamo test avatar's, as Mixamo's downloads): the export's
    ``animations[0]``, what viewers and engines play, is the generated motion and by default the only one;
    ``--keep-clips`` keeps the character's own after it, named and keyed as they were."""
    from magjax.output.glb import accessor_array, read_glb

    source = read_glb(str(avatars["mixamo"]), 2**30)
    (own,) = source.document["animations"]
    plain, kept = tmp_path / "plain.glb", tmp_path / "kept.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(avatars["mixamo"]), "--out", str(plain)]) == 0
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(avatars["mixamo"]), "--keep-clips", "--out", str(kept)]) == 0
    assert [a["name"] for a in read_glb(str(plain), 2**30).document["animations"]] == ["magjax"]
    glb = read_glb(str(kept), 2**30)
    names = [a["name"] for a in glb.document["animations"]]
    assert names == ["magjax", "Armature|mixamo.com|Layer0"]
    for ch_then, ch_now in zip(own["channels"], glb.document["animations"][1]["channels"], strict=True):
        assert ch_then["target"] == ch_now["target"]
        then = accessor_array(source.document, source.blob, own["samplers"][ch_then["sampler"]]["output"])
        now = accessor_array(glb.document, glb.blob, glb.document["animations"][1]["samplers"][ch_now["sampler"]]["output"])
        np.testing.assert_array_equal(then, now)
    _, first = glb_node_positions(str(kept))  # the default: animations[0]
    _, second = glb_node_positions(str(kept), animation=1)
    motion = load_motion(clip)
    assert len(first) == motion.num_frames and len(second) == 2 and np.abs(first[5] - first[200]).max() > 0.01
    assert validate(kept)["errors"] == 0
