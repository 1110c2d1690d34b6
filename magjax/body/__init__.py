"""SMPL-X body: skeleton layout, per-part vectors, forward kinematics, foot contact."""

from magjax.body.contact import foot_contact
from magjax.body.kinematics import (
    BodyModel,
    default_body_model,
    forward_kinematics,
    load_smplx_model,
    resolve_body_model,
)
from magjax.body.parts import merge_parts, motion_to_parts, split_parts
from magjax.body.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

__all__ = [
    "BodyModel", "default_body_model", "forward_kinematics", "load_smplx_model", "resolve_body_model",
    "foot_contact", "split_parts", "merge_parts", "motion_to_parts",
    "JOINT_NAMES", "NUM_JOINTS", "PARENTS",
]
