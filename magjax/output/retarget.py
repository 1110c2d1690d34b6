"""A SMPL-X motion on another humanoid (``magjax.output.avatar.Avatar``): per frame, every mapped bone's local rotation
and the hips' translation.

Each mapped bone takes its SMPL-X joint's world rotation from rest, after a rest alignment that turns the avatar's rest
bone onto SMPL-X's rest bone: ``W_b(t) = G_j(t) A_b Q_b`` (``G_j`` the joint's world rotation, identity at SMPL-X's
rest; ``Q_b`` the bone's world rest rotation; ``A_b`` the smallest rotation taking the avatar's rest direction from the
bone to its child onto SMPL-X's from the joint to its child). So each bone points where the motion's bone points, frame by
frame, whatever the avatar's rest pose (a T-pose against SMPL-X's), bone lengths or bone roll, and turns about its
length as the joint does. The hips align on two directions (left hip to right hip, hips to spine), which also turns an
avatar that faces -Z (VRM 0.x). A leaf bone (no mapped child) takes its parent's alignment; a bone the motion does not
map keeps its rest local rotation.

Proportions: the hips move by the motion's pelvis translation scaled by the ratio of the avatar's hip height to
SMPL-X's (legs of another length take steps of another length), and each frame the hips are raised or lowered so that
the lower foot is as high above the avatar's ground as the motion's lower foot is above its own, scaled the same: the
feet stay on the ground. Hands then reach where the motion's hands reach relative to the body, in the avatar's
proportions.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.body.frames import FRAME_CHUNK, map_frames
from magjax.body.humanoid import SMPLX_BONES, bone_children
from magjax.body.kinematics import forward_kinematics_jit
from magjax.body.skeleton import JOINT_NAMES
from magjax.output.avatar import FEET, Avatar

_SMPLX_FEET = ("left_ankle", "right_ankle", "left_foot", "right_foot")


@dataclasses.dataclass(frozen=True)
class Retargeted:
    """A motion on an avatar, over the nodes it moves: ``nodes`` [M] the rotated nodes (``Avatar.moving``), ``local``
    [T, M, 4] their local rotations (x, y, z, w) per frame; ``hips`` [T, 3]: the hips node's local translation;
    ``chain`` [C] (``Avatar.chain``) and ``world`` [T, C, 3]: those nodes' world positions (for checks); ``scale``: the
    proportion used. Every other node keeps its rest transform relative to its parent."""

    nodes: tuple
    local: np.ndarray
    hips: np.ndarray
    chain: tuple
    world: np.ndarray
    scale: float

    def positions(self, nodes) -> np.ndarray:
        """World positions [T, len(nodes), 3] of some of ``chain``'s nodes (by node index)."""
        col = {i: k for k, i in enumerate(self.chain)}
        return self.world[:, [col[int(i)] for i in nodes]]


def _smallest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation matrix taking direction a onto direction b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        other = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * other / np.linalg.norm(other)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _frame(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """An orthonormal frame [3, 3] (columns) from a first direction and a second one (Gram-Schmidt)."""
    x = x / np.linalg.norm(x)
    y = y - np.dot(y, x) * x
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], 1)


def retarget(motion, body, avatar: Avatar, *, flat_hand_mean: bool = False, chunk: int = FRAME_CHUNK) -> Retargeted:
    """``motion`` (``magjax.readers.beat2.Motion``) on ``body``'s skeleton, moved onto ``avatar`` (module docstring).
    ``chunk``: frames per forward-kinematics call (one compiled shape; a live burst's is small)."""
    poses = np.asarray(motion.poses, np.float32)
    n = len(poses)
    betas = np.broadcast_to(np.asarray(motion.betas, np.float32), (n, np.shape(motion.betas)[-1]))
    pos, rot = map_frames(lambda p, b: forward_kinematics_jit(body, p, b, flat_hand_mean=flat_hand_mean, return_rotations=True),
                          poses, betas, chunk=chunk)
    pos, rot = np.asarray(pos, np.float64), np.asarray(rot, np.float64)
    rest = np.asarray(body.shaped_joints(motion.betas), np.float64)
    trans = np.asarray(motion.trans, np.float64)
    joint_of = {b: JOINT_NAMES.index(j) for j, b in SMPLX_BONES.items() if b in avatar.bones}
    world_rest = avatar.world
    q_rest = {b: world_rest[i, :3, :3] / np.linalg.norm(world_rest[i, :3, :3], axis=0) for b, i in avatar.bones.items()}
    # the rest alignment of each mapped bone
    align: dict[str, np.ndarray] = {}
    children = bone_children(avatar.bones)
    src = {b: rest[j] for b, j in joint_of.items()}
    hips_frame_avatar = _frame(avatar.position("leftUpperLeg") - avatar.position("rightUpperLeg"),
                               avatar.position("spine") - avatar.position("hips"))
    hips_frame_smplx = _frame(src["leftUpperLeg"] - src["rightUpperLeg"], src["spine"] - src["hips"])
    align["hips"] = hips_frame_smplx @ hips_frame_avatar.T
    chain = avatar.chain
    col = {i: k for k, i in enumerate(chain)}
    by_node = {i: b for b, i in avatar.bones.items()}
    for i in chain:  # parents first: a leaf takes its parent's alignment
        bone = by_node.get(i)
        if bone is None or bone == "hips" or bone not in joint_of:
            continue
        kid = children.get(bone)
        if kid is not None:
            align[bone] = _smallest(avatar.position(kid) - avatar.position(bone), src[kid] - src[bone])
        else:
            p = avatar.parents[i]
            while p >= 0 and by_node.get(int(p)) not in align:
                p = avatar.parents[p]
            align[bone] = align[by_node[int(p)]] if p >= 0 else np.eye(3)
    # world rotations per frame, then locals down the chain (every other node keeps its rest local transform)
    rest_rot = avatar.rest[list(chain), :3, :3]
    local_rest = rest_rot / np.linalg.norm(rest_rot, axis=1, keepdims=True)
    world_rot = np.zeros((n, len(chain), 3, 3))
    local = np.zeros((n, len(chain), 3, 3))
    for k, i in enumerate(chain):
        parent = avatar.parents[i]
        parent_rot = world_rot[:, col[int(parent)]] if parent >= 0 else np.eye(3)
        bone = by_node.get(i)
        if bone in align:
            world_rot[:, k] = rot[:, joint_of[bone]] @ align[bone] @ q_rest[bone]
            local[:, k] = np.swapaxes(parent_rot, -1, -2) @ world_rot[:, k]
        else:
            local[:, k] = local_rest[k]
            world_rot[:, k] = parent_rot @ local_rest[k]
    # the hips: the pelvis' translation in the avatar's proportions, then the feet on the ground
    ground_src = min(rest[JOINT_NAMES.index(j), 1] for j in _SMPLX_FEET)
    feet = [col[avatar.bones[b]] for b in FEET if b in avatar.bones]
    ground_avatar = min(avatar.world[chain[k], 1, 3] for k in feet)
    scale = (avatar.position("hips")[1] - ground_avatar) / (rest[0, 1] - ground_src)
    hips_world = avatar.position("hips") + scale * (pos[:, 0] + trans - rest[0])
    world = _positions(avatar, local, hips_world)
    src_feet = np.min((pos + trans[:, None])[:, [JOINT_NAMES.index(j) for j in _SMPLX_FEET], 1], axis=1) - ground_src
    lift = ground_avatar + scale * src_feet - np.min(world[:, feet, 1], axis=1)
    hips_world[:, 1] += lift
    world = _positions(avatar, local, hips_world)
    hips = avatar.bones["hips"]
    parent = avatar.parents[hips]
    parent_world = avatar.world[parent] if parent >= 0 else np.eye(4)  # the hips' ancestors stay at rest
    hips_local = (np.linalg.inv(parent_world) @ np.concatenate([hips_world, np.ones((n, 1))], 1).T).T[:, :3]
    moving = [col[i] for i in avatar.moving]
    quats = Rotation.from_matrix(local[:, moving].reshape(-1, 3, 3)).as_quat().reshape(n, len(moving), 4)
    return Retargeted(tuple(avatar.moving), quats, hips_local, chain, world, float(scale))


def _positions(avatar: Avatar, local: np.ndarray, hips_world: np.ndarray) -> np.ndarray:
    """World positions [T, C, 3] of the avatar's chain nodes (``Avatar.chain``): locals [T, C, 3, 3] at the rest
    translations (and scales), the hips at ``hips_world``; nodes above the hips at rest."""
    n = len(local)
    chain = avatar.chain
    col = {i: k for k, i in enumerate(chain)}
    hips = avatar.bones["hips"]
    mats = np.zeros((n, len(chain), 4, 4))
    below = set()
    for k, i in enumerate(chain):
        p = int(avatar.parents[i])
        if i == hips or (p >= 0 and p in below):
            below.add(i)
        if i not in below:
            mats[:, k] = avatar.world[i]
            continue
        m = np.tile(np.eye(4), (n, 1, 1))
        m[:, :3, :3] = local[:, k] * np.linalg.norm(avatar.rest[i, :3, :3], axis=0)
        m[:, :3, 3] = avatar.rest[i, :3, 3]
        if i == hips:
            mats[:, k] = m
            mats[:, k, :3, :3] = (avatar.world[p, :3, :3] if p >= 0 else np.eye(3)) @ m[:, :3, :3]
            mats[:, k, :3, 3] = hips_world
        else:
            mats[:, k] = mats[:, col[p]] @ m
    return mats[:, :, :3, 3]
