"""Blender itself (the ``bpy`` module, the optional ``blender`` extra: ``pip install 'magjax[blender]'``) imports
magjax's BVH and GLB: every bone of the imported armature is where magjax's forward kinematics puts the joint, frame
by frame. Skips where bpy is not installed (it is ~1 GB and not in the README's test command)."""

import numpy as np
import pytest

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.readers.beat2 import load_motion

bpy = pytest.importorskip("bpy")

FRAMES = (0, 13, 47, 89)


def _bone_heads(armature, frames) -> np.ndarray:
    """World positions [F, 55, 3] of the armature's bones named as SMPL-X's joints, back in Y-up axes."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(f + 1 if armature.get("magjax_bvh") else f)
        bpy.context.view_layer.update()
        heads = [armature.matrix_world @ armature.pose.bones[name].head for name in JOINT_NAMES]
        out.append([(h.x, h.z, -h.y) for h in heads])  # Blender's Z up to SMPL-X's Y up
    return np.asarray(out)


def _imported(kind: str, path: str):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = 30
    if kind == "bvh":
        bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, frame_start=1, use_fps_scale=False, update_scene_fps=False,
                                axis_forward="-Z", axis_up="Y", rotate_mode="NATIVE")
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    (armature,) = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
    if kind == "bvh":
        armature["magjax_bvh"] = True  # the BVH importer keys frame 1 onwards
    return armature


@pytest.mark.parametrize("kind", ["bvh", "glb"])
def test_blender_puts_every_joint_where_magjax_does(kind, tiny_corpus, tmp_path):
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz"
    out = tmp_path / f"m.{kind}"
    assert main(["export", "--format", kind, str(clip), "--out", str(out)]) == 0
    armature = _imported(kind, str(out))
    assert {b.name for b in armature.data.bones} >= set(JOINT_NAMES)
    motion = load_motion(clip)
    ref = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)[list(FRAMES)]
    np.testing.assert_allclose(_bone_heads(armature, FRAMES), ref, atol=1e-4)  # metres
