"""``magjax export``: a BEAT2-format motion as a BVH of the 55-joint SMPL-X skeleton (Blender imports it).

The hierarchy is SMPL-X's kinematic tree with each joint's rest offset from its parent (the built-in
skeleton, or an SMPL-X model file, shaped by the motion's betas). The root carries
``Xposition Yposition Zposition`` (translation plus the root's rest position) and every joint
``Zrotation Xrotation Yrotation`` in degrees: R = Rz Rx Ry, the local rotation of ``poses`` (with the
SMPL-X hand mean added, as ``smplx`` does by default, so the BVH pose equals the model's). Lengths are
in metres times ``scale`` (Blender's BVH importer: set its scale to 1 for metres, or export with
``--scale 100`` for centimetres). Y is up, as in SMPL-X; end sites close the leaf joints.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.body import resolve_body_model
from magjax.body.skeleton import JOINT_NAMES, PARENTS
from magjax.readers.beat2 import load_motion

CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


def motion_to_bvh(motion, body, *, scale: float = 1.0, flat_hand_mean: bool = False) -> str:
    """The BVH text of ``motion`` (a ``magjax.readers.beat2.Motion``)."""

    rest = np.asarray(body.shaped_joints(motion.betas), np.float64)
    poses = np.asarray(motion.poses, np.float64).reshape(-1, 55, 3).copy()
    if not flat_hand_mean:
        poses[:, 25:] += np.asarray(body.hand_mean, np.float64).reshape(30, 3)
    n = len(poses)
    euler = Rotation.from_rotvec(poses.reshape(-1, 3)).as_euler("ZXY", degrees=True).reshape(n, 55, 3)
    children = {j: [c for c in range(1, 55) if PARENTS[c] == j] for j in range(55)}
    lines = ["HIERARCHY"]

    def write(j, depth):
        pad = "  " * depth
        off = np.zeros(3) if j == 0 else (rest[j] - rest[PARENTS[j]]) * scale
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        chans = (("Xposition", "Yposition", "Zposition") if j == 0 else ()) + CHANNELS
        lines.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        for c in children[j]:
            write(c, depth + 1)
        if not children[j]:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET 0.000000 {0.02 * scale:.6f} 0.000000")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    write(0, 0)
    order = []

    def visit(j):
        order.append(j)
        for c in children[j]:
            visit(c)

    visit(0)
    root = (np.asarray(motion.trans, np.float64) + rest[0]) * scale
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / motion.fps:.6f}"]
    for t in range(n):
        vals = list(root[t]) + [v for j in order for v in euler[t, j]]
        lines.append(" ".join(f"{v:.5f}" for v in vals))
    return "\n".join(lines) + "\n"


def export_bvh(motion_path: str, out: str, *, smplx_model: str | None = None, scale: float = 1.0) -> dict:
    """The BEAT2 motion at ``motion_path`` as a BVH file at ``out`` (``motion_to_bvh``: the SMPL-X skeleton of
    ``smplx_model``, default the built-in one, offsets times ``scale``), written whole or not at all. Returns
    ``{"path", "frames", "joints"}``."""
    motion = load_motion(motion_path)
    text = motion_to_bvh(motion, resolve_body_model(smplx_model), scale=scale)
    os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
    with open(out + ".part", "w") as fh:
        fh.write(text)
    os.replace(out + ".part", out)
    return {"path": out, "frames": motion.num_frames, "joints": 55}


def read_bvh(path: str) -> dict:
    """A small BVH reader (enough for magjax's own files and tests): names, parents, offsets [J, 3],
    channels per joint, frame time and motion [T, C]."""
    names, parents, offsets, channels, stack = [], [], [], [], []
    with open(path) as fh:
        lines = [ln.strip() for ln in fh]
    i = 0
    while lines[i] != "MOTION":
        tok = lines[i].split()
        if tok and tok[0] in ("ROOT", "JOINT"):
            names.append(tok[1])
            parents.append(stack[-1] if stack else -1)
            stack.append(len(names) - 1)
        elif tok and tok[0] == "End":
            stack.append(None)
        elif tok and tok[0] == "OFFSET" and stack and stack[-1] is not None and len(offsets) < len(names):
            offsets.append([float(v) for v in tok[1:4]])
        elif tok and tok[0] == "CHANNELS":
            channels.append(tok[2:])
        elif tok and tok[0] == "}":
            stack.pop()
        i += 1
    frames = int(lines[i + 1].split(":")[1])
    frame_time = float(lines[i + 2].split(":")[1])
    motion = np.asarray([[float(v) for v in ln.split()] for ln in lines[i + 3 : i + 3 + frames]])
    return {"names": names, "parents": parents, "offsets": np.asarray(offsets), "channels": channels,
            "frame_time": frame_time, "motion": motion}


def bvh_joint_positions(bvh: dict) -> np.ndarray:
    """World joint positions [T, J, 3] from a ``read_bvh`` result (channel orders as written)."""

    motion, out = bvh["motion"], []
    t = len(motion)
    col, glob_r, glob_p = 0, {}, {}
    for j, (parent, chans) in enumerate(zip(bvh["parents"], bvh["channels"], strict=True)):
        vals = motion[:, col : col + len(chans)]
        col += len(chans)
        pos = np.zeros((t, 3))
        rot_axes, rot_vals = "", []
        for c, name_c in enumerate(chans):
            if name_c.endswith("position"):
                pos[:, "XYZ".index(name_c[0])] = vals[:, c]
            else:
                rot_axes += name_c[0]
                rot_vals.append(vals[:, c])
        local = Rotation.from_euler(rot_axes, np.stack(rot_vals, -1), degrees=True).as_matrix()
        off = bvh["offsets"][j]
        if parent < 0:
            glob_p[j], glob_r[j] = pos + off, local
        else:
            glob_p[j] = glob_p[parent] + np.einsum("tij,j->ti", glob_r[parent], off) + pos
            glob_r[j] = glob_r[parent] @ local
        out.append(glob_p[j])
    return np.stack(out, 1)
