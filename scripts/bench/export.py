"""Exports for other tools and other characters: the time to write 60 s of motion per format, and the retargeting
error per limb on the test avatars (``magjax.testing.avatars``: Mixamo-named glTF, VRM 1.0, VRM 0.x facing -Z; other
bone lengths, an A-pose, random bone roll).

    python -m scripts.bench export [--smplx-model SMPLX_NEUTRAL_2020.npz] [--json out.json]
    python -m scripts.bench export --quick          # CI smoke run (4 s of motion)

Time: ``magjax export`` of a 60-s motion (the synthetic corpus's, BEAT2 npz), median of 3, per format (BVH, GLB with
the bone figure, GLB with the SMPL-X mesh and its expressions when a model file is given, each test avatar, and the
Mixamo one with 1,000 nodes: hair strands hung from its head, as a VRoid export's), with the peak of the memory the
export allocates (``tracemalloc``: numpy's arrays and Python's objects, in a run of its own).
Error: the written avatar evaluated by glTF's rules (``glb_node_positions``) against magjax's forward kinematics, per
limb group, the angle between each bone's direction and its SMPL-X joint's (max over bones and frames, and mean); the
feet: the lower foot's height above the avatar's ground against the motion's, scaled (max |difference|).
"""

from __future__ import annotations

import os
import sys
import tempfile
import tracemalloc

import numpy as np

from scripts.bench.timing import median_time, meta, topic_parser, write_json

HAIR = 1000 - 58  # the test avatar's 55 joints, its head end, its armature root and its mesh node, then hair
GROUPS = {"spine and head": ("spine", "chest", "upperChest", "neck"), "legs": ("UpperLeg", "LowerLeg", "Foot"),
          "arms": ("Shoulder", "UpperArm", "LowerArm"), "hands and fingers": ("Hand", "Thumb", "Index", "Middle", "Ring", "Little")}


def _group(bone: str) -> str:
    for name, keys in GROUPS.items():
        if any(bone == k or bone.startswith(("left" + k, "right" + k)) for k in keys):
            return name
    return "other"


def main(argv=None) -> int:
    p = topic_parser("export", __doc__)
    p.add_argument("--smplx-model", help="an SMPL-X model .npz: adds the mesh GLB row")
    p.add_argument("--quick", action="store_true", help="CI smoke run: 4 s of motion, one repeat")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.body.humanoid import SMPLX_BONES, bone_children
    from magjax.body.skeleton import JOINT_NAMES
    from magjax.cli import main as cli
    from magjax.output.avatar import load_avatar
    from magjax.output.gltf import glb_node_positions
    from magjax.readers.beat2 import load_motion
    from magjax.readers.configs import SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.testing.avatars import write_avatar

    seconds, repeats = (4, 1) if args.quick else (60, 3)
    out: dict = {"meta": meta(command=" ".join(sys.argv), seconds=seconds), "time": [], "error": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = os.path.join(tmp, "corpus")
        make_synthetic_corpus(root, SyntheticConfig(speakers=1, minutes=3 * seconds / 60, clip_seconds=seconds))
        clip = os.path.join(root, "smplxflame_30", sorted(os.listdir(os.path.join(root, "smplxflame_30")))[0])
        motion = load_motion(clip)
        avatars = {k: write_avatar(os.path.join(tmp, f"{k}.{'glb' if k == 'mixamo' else 'vrm'}"), k, seed=i)
                   for i, k in enumerate(("mixamo", "vrm1", "vrm0"))}
        avatars["mixamo-1000-nodes"] = write_avatar(os.path.join(tmp, "hair.glb"), "mixamo", hair=HAIR)
        rows = [("BVH", ["--format", "bvh"], "m.bvh"), ("GLB, bone figure", ["--format", "glb"], "m.glb")]
        if args.smplx_model:
            rows.append(("GLB, SMPL-X mesh + expressions", ["--format", "glb", "--smplx-model", args.smplx_model], "mesh.glb"))
        rows += [(f"GLB, avatar {k}", ["--format", "glb", "--avatar", str(a)], f"{k}_moved.glb") for k, a in avatars.items()]
        for label, flags, name in rows:
            path = os.path.join(tmp, name)
            export = lambda: cli(["export", clip, *flags, "--out", path]) == 0 or sys.exit(f"{label}: export failed")
            t = median_time(export, repeats)
            tracemalloc.start()
            export()
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            out["time"].append({"format": label, "seconds": round(t, 3), "frames": motion.num_frames,
                                "megabytes": round(os.path.getsize(path) / 1e6, 2), "peak_alloc_mb": round(peak / 2**20, 1)})
            print(out["time"][-1], flush=True)
        src = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)
        joint = {b: JOINT_NAMES.index(j) for j, b in SMPLX_BONES.items()}
        rest = np.asarray(default_body_model().shaped_joints(motion.betas))
        feet_s = [JOINT_NAMES.index(j) for j in ("left_ankle", "right_ankle", "left_foot", "right_foot")]
        for kind in avatars:
            written = os.path.join(tmp, f"{kind}_moved.glb")
            avatar = load_avatar(written)
            nodes = sorted(avatar.bones.values())  # the mapped bones only: the file's other nodes are not evaluated
            _, mapped = glb_node_positions(written, nodes=nodes)
            pos = np.full((len(mapped), len(avatar.names), 3), np.nan)
            pos[:, nodes] = mapped
            angles: dict[str, list] = {}
            for bone, kid in bone_children(avatar.bones).items():
                a = pos[:, avatar.bones[kid]] - pos[:, avatar.bones[bone]]
                b = src[:, joint[kid]] - src[:, joint[bone]]
                cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
                angles.setdefault(_group(bone), []).append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
            feet_a = [avatar.bones[b] for b in ("leftFoot", "rightFoot", "leftToes", "rightToes")]
            floor_a = min(avatar.world[i, 1, 3] for i in feet_a)
            heights = pos[:, feet_a, 1].min(1) - floor_a
            scale = (avatar.position("hips")[1] - floor_a) / (rest[0, 1] - rest[feet_s, 1].min())
            feet = np.abs(heights - scale * (src[:, feet_s, 1].min(1) - rest[feet_s, 1].min())).max()
            for group, values in angles.items():
                v = np.concatenate(values)
                out["error"].append({"avatar": kind, "limbs": group, "bones": len(values), "max_deg": float(f"{v.max():.2g}"),
                                     "mean_deg": float(f"{v.mean():.2g}")})
                print(out["error"][-1], flush=True)
            out["error"].append({"avatar": kind, "limbs": "feet above ground, max |error| mm", "value": round(1000 * float(feet), 4)})
            print(out["error"][-1], flush=True)
    write_json(args.json, out)
    return 0
