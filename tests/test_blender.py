"""Blender itself imports magjax's BVH and GLB: every bone of the imported armature is where magjax's forward
kinematics puts the joint, frame by frame. Blender's Python pins its own numpy (bpy 5.0.1: numpy 1.26), so it runs in
its own interpreter: ``MAGJAX_BLENDER_PYTHON`` (a venv with ``pip install bpy==5.0.1``) or a ``blender`` binary on
PATH; without either the test skips (it is ~1 GB and not in the README's test command)."""

import json
import os
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.readers.beat2 import load_motion

FRAMES = (0, 13, 47, 89)
SCRIPT = pathlib.Path(__file__).with_name("blender_import.py")


def _blender(path) -> dict:
    python = os.environ.get("MAGJAX_BLENDER_PYTHON")
    if python:
        cmd = [python, str(SCRIPT), str(path), *map(str, FRAMES)]
    elif shutil.which("blender"):
        cmd = ["blender", "-b", "--python", str(SCRIPT), "--", str(path), *map(str, FRAMES)]
    else:
        pytest.skip("no Blender here: set MAGJAX_BLENDER_PYTHON to a Python with bpy==5.0.1, or put blender on PATH")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    (line,) = [ln for ln in res.stdout.splitlines() if ln.startswith("MAGJAX ")]
    return json.loads(line[len("MAGJAX "):])


@pytest.mark.parametrize("kind", ["bvh", "glb"])
def test_blender_puts_every_joint_where_magjax_does(kind, tiny_corpus, tmp_path):
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    out = tmp_path / f"m.{kind}"
    assert main(["export", "--format", kind, str(clip), "--out", str(out)]) == 0
    got = _blender(out)
    assert set(got["bones"]) >= set(JOINT_NAMES)
    heads = np.asarray([[got["heads"][str(f)][n] for n in JOINT_NAMES] for f in FRAMES])
    heads = np.stack([heads[..., 0], heads[..., 2], -heads[..., 1]], -1)  # Blender's Z up to SMPL-X's Y up
    motion = load_motion(clip)
    ref = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)[list(FRAMES)]
    np.testing.assert_allclose(heads, ref, atol=1e-4)  # metres


def test_blender_plays_the_generated_clip_of_an_avatar(tiny_corpus, tmp_path):
    """A Mixamo character with a clip of its own, exported with --keep-clips: Blender makes the generated clip (the
    first) the armature's active action, and its bones follow the motion."""
    from magjax.body.humanoid import SMPLX_BONES, bone_children
    from magjax.output.avatar import load_avatar
    from magjax.testing.avatars import write_avatar

    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    avatar_path = write_avatar(tmp_path / "mixamo.glb", "mixamo")
    out = tmp_path / "moved.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(avatar_path), "--keep-clips", "--out", str(out)]) == 0
    got = _blender(out)
    assert got["action"] is not None and got["action"].startswith("magjax"), got["action"]
    avatar = load_avatar(avatar_path)
    motion = load_motion(clip)
    src = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)[list(FRAMES)]
    joint = {b: JOINT_NAMES.index(j) for j, b in SMPLX_BONES.items()}
    for bone, kid in bone_children(avatar.bones).items():
        a = np.asarray([np.subtract(got["heads"][str(f)][avatar.names[avatar.bones[kid]]],
                                    got["heads"][str(f)][avatar.names[avatar.bones[bone]]])
                        for f in FRAMES])
        a = np.stack([a[:, 0], a[:, 2], -a[:, 1]], -1)  # Blender's Z up to glTF's Y up
        b = src[:, joint[kid]] - src[:, joint[bone]]
        cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05, bone
