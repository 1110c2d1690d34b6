"""Humanoid bone names: VRM 1.0's human bones, the bones a humanoid must have, SMPL-X's joint for each, and the built-in
bone maps of plain glTF humanoids (Mixamo's)."""

from __future__ import annotations

from magjax.body.skeleton import JOINT_NAMES, PARENTS

_SIDES = ("left", "right")
_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Little")
_FINGER_PARTS = {"Thumb": ("Metacarpal", "Proximal", "Distal")}

#: VRM 1.0's human bones (the names every map here targets)
HUMAN_BONES: tuple[str, ...] = (
    "hips", "spine", "chest", "upperChest", "neck", "head", "jaw", "leftEye", "rightEye",
    *(f"{s}{b}" for s in _SIDES for b in ("UpperLeg", "LowerLeg", "Foot", "Toes", "Shoulder", "UpperArm", "LowerArm", "Hand")),
    *(f"{s}{f}{p}" for s in _SIDES for f in _FINGERS for p in _FINGER_PARTS.get(f, ("Proximal", "Intermediate", "Distal"))),
)

#: the bones a humanoid must have (VRM 1.0's required set)
REQUIRED: tuple[str, ...] = ("hips", "spine", "head", *(f"{s}{b}" for s in _SIDES for b in
                                                         ("UpperLeg", "LowerLeg", "Foot", "UpperArm", "LowerArm", "Hand")))

_SMPLX_FINGERS = {"index": "Index", "middle": "Middle", "ring": "Ring", "pinky": "Little", "thumb": "Thumb"}


def _smplx_bones() -> dict[str, str]:
    out = {"pelvis": "hips", "spine1": "spine", "spine2": "chest", "spine3": "upperChest", "neck": "neck", "head": "head",
           "jaw": "jaw", "left_eye_smplhf": "leftEye", "right_eye_smplhf": "rightEye"}
    for side in _SIDES:
        out.update({f"{side}_hip": f"{side}UpperLeg", f"{side}_knee": f"{side}LowerLeg", f"{side}_ankle": f"{side}Foot",
                    f"{side}_foot": f"{side}Toes", f"{side}_collar": f"{side}Shoulder", f"{side}_shoulder": f"{side}UpperArm",
                    f"{side}_elbow": f"{side}LowerArm", f"{side}_wrist": f"{side}Hand"})
        for finger, name in _SMPLX_FINGERS.items():
            parts = _FINGER_PARTS.get(name, ("Proximal", "Intermediate", "Distal"))
            out.update({f"{side}_{finger}{k + 1}": f"{side}{name}{parts[k]}" for k in range(3)})
    return out


#: SMPL-X joint -> the human bone it drives
SMPLX_BONES: dict[str, str] = _smplx_bones()


def _mixamo() -> dict[str, str]:
    out = {"hips": "Hips", "spine": "Spine", "chest": "Spine1", "upperChest": "Spine2", "neck": "Neck", "head": "Head",
           "leftEye": "LeftEye", "rightEye": "RightEye"}
    for side, cap in zip(_SIDES, ("Left", "Right"), strict=True):
        out.update({f"{side}UpperLeg": f"{cap}UpLeg", f"{side}LowerLeg": f"{cap}Leg", f"{side}Foot": f"{cap}Foot",
                    f"{side}Toes": f"{cap}ToeBase", f"{side}Shoulder": f"{cap}Shoulder", f"{side}UpperArm": f"{cap}Arm",
                    f"{side}LowerArm": f"{cap}ForeArm", f"{side}Hand": f"{cap}Hand"})
        for finger, mixamo in zip(_FINGERS, ("Thumb", "Index", "Middle", "Ring", "Pinky"), strict=True):
            parts = _FINGER_PARTS.get(finger, ("Proximal", "Intermediate", "Distal"))
            out.update({f"{side}{finger}{parts[k]}": f"{cap}Hand{mixamo}{k + 1}" for k in range(3)})
    return out


#: built-in bone maps of plain glTF humanoids: {map name: {human bone: node name}}
BONE_MAPS: dict[str, dict[str, str]] = {"mixamo": _mixamo()}


def bone_children(bones) -> dict[str, str]:
    """Each of ``bones`` (human bone names, e.g. an avatar's mapped ones) -> the one among them its direction points to
    (SMPL-X's child joint's bone; a chest: its neck). The hips and leaf bones have none."""
    joint_of = {b: j for j, b in SMPLX_BONES.items()}
    out = {}
    for bone in bones:
        if bone not in joint_of or bone == "hips":
            continue
        j = JOINT_NAMES.index(joint_of[bone])
        kids = [SMPLX_BONES.get(JOINT_NAMES[c]) for c in range(len(PARENTS)) if PARENTS[c] == j]
        kids = [k for k in kids if k in bones and k not in ("leftEye", "rightEye", "jaw")]
        if len(kids) == 1:
            out[bone] = kids[0]
        elif kids:
            out[bone] = "neck" if "neck" in kids else kids[0]
    return out
