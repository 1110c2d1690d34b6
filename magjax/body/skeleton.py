"""The 55-joint SMPL-X skeleton (the body-part joint sets: ``magjax.core.parts``).

Joint order is the SMPL-X / BEAT2 order of the 165-d ``poses`` vector (3 axis-angle values per joint):
0 pelvis (global orientation), 1-21 body, 22 jaw, 23-24 eyes, 25-39 left hand, 40-54 right hand; each
hand lists index, middle, pinky, ring, thumb (3 joints each).
"""

from __future__ import annotations

from magjax.core.conventions import NUM_JOINTS

_FINGERS = ("index", "middle", "pinky", "ring", "thumb")

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "jaw", "left_eye_smplhf", "right_eye_smplhf",
) + tuple(f"{side}_{finger}{k}" for side in ("left", "right") for finger in _FINGERS for k in (1, 2, 3))

#: Parent of each joint (-1 for the root), the SMPL-X kinematic tree.
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
)

JAW_JOINT = 22
EYE_JOINTS: tuple[int, ...] = (23, 24)

#: Joints whose displacement decides foot contact (left/right ankle, left/right foot).
FOOT_JOINTS: tuple[int, ...] = (7, 8, 10, 11)


def _depths(parents):
    depth = []
    for i, p in enumerate(parents):
        if p >= i:
            raise ValueError(f"parents must be topologically ordered; joint {i} has parent {p}")
        depth.append(0 if p < 0 else depth[p] + 1)
    return tuple(depth)


#: Depth of each joint in the tree (pelvis = 0); forward kinematics runs level by level.
DEPTH: tuple[int, ...] = _depths(PARENTS)


def joint_index(name: str) -> int:
    """Index of a joint by its SMPL-X name (see ``JOINT_NAMES``)."""
    try:
        return JOINT_NAMES.index(name)
    except ValueError:
        raise KeyError(f"unknown SMPL-X joint {name!r}; known joints: {', '.join(JOINT_NAMES)}") from None


assert len(JOINT_NAMES) == NUM_JOINTS and len(PARENTS) == NUM_JOINTS
