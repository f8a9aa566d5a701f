"""Source naming conventions: the name another skeleton gives the point an SMPL-X joint names.

A robot profile's SMPL-X source entry maps SMPL-X joints to robot bodies; convention_entry()
renames it into the source entry of another convention (the same bodies, so the profile's
link offsets serve both). The conventions:

- "mocap" (type joint_positions): the 53-name motion-capture convention (Hips, Spine, Spine1,
  Neck, Head, LeftShoulder, LeftArm, LeftForeArm, LeftHand, LeftUpLeg, LeftLeg, LeftFoot,
  LeftToeBase, fingers, ...);
- "bvh" (type bvh): Mixamo BVH skeletons, the same names ("mixamorig:" removed);
- "cmu" (type asf): CMU ASF/AMC bone ends (data_sources/asf.py: "lfemur" ends at the knee).

SMPL-X Spine3 has no mocap counterpart (that convention has two spine joints), Collars none in
CMU (its clavicles start at the thorax's end); targets without one are left out of the entry.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

MOCAP_NAMES = {
    "Pelvis": "Hips", "L_Hip": "LeftUpLeg", "R_Hip": "RightUpLeg", "Spine1": "Spine",
    "L_Knee": "LeftLeg", "R_Knee": "RightLeg", "Spine2": "Spine1", "L_Ankle": "LeftFoot",
    "R_Ankle": "RightFoot", "L_Foot": "LeftToeBase", "R_Foot": "RightToeBase", "Neck": "Neck",
    "L_Collar": "LeftShoulder", "R_Collar": "RightShoulder", "Head": "Head",
    "L_Shoulder": "LeftArm", "R_Shoulder": "RightArm", "L_Elbow": "LeftForeArm",
    "R_Elbow": "RightForeArm", "L_Wrist": "LeftHand", "R_Wrist": "RightHand",
}  # fmt: skip
CMU_NAMES = {
    "Pelvis": "root", "L_Hip": "lhipjoint", "R_Hip": "rhipjoint", "Spine1": "lowerback",
    "L_Knee": "lfemur", "R_Knee": "rfemur", "Spine2": "upperback", "L_Ankle": "ltibia",
    "R_Ankle": "rtibia", "Spine3": "thorax", "L_Foot": "lfoot", "R_Foot": "rfoot",
    "Neck": "lowerneck", "Head": "upperneck", "L_Shoulder": "lclavicle", "R_Shoulder": "rclavicle",
    "L_Elbow": "lhumerus", "R_Elbow": "rhumerus", "L_Wrist": "lradius", "R_Wrist": "rradius",
}  # fmt: skip
MOCAP_HEIGHT = {"head": "Head", "feet": ["LeftToeBase", "RightToeBase"], "head_top_offset": 0.15}
MOCAP_BASE = {"pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine": "Spine1"}


@dataclass(frozen=True)
class SourceConvention:
    """One convention: its profile entry name, adapter type, SMPL-X joint -> its name, and the
    entry's height_estimation (head, feet, head_top_offset in metres) and base_orientation."""

    name: str
    type: str
    names: dict
    height_estimation: dict
    base_orientation: dict


CONVENTIONS = (
    SourceConvention("mocap", "joint_positions", MOCAP_NAMES, MOCAP_HEIGHT, MOCAP_BASE),
    SourceConvention("bvh", "bvh", MOCAP_NAMES, MOCAP_HEIGHT, MOCAP_BASE),
    SourceConvention(
        "cmu", "asf", CMU_NAMES,
        # The CMU head bone ends about 5 cm below the top of the head.
        {"head": "head", "feet": ["ltoes", "rtoes"], "head_top_offset": 0.05},
        {"pelvis": "root", "left_hip": "lhipjoint", "right_hip": "rhipjoint", "spine": "upperback"},
    ),
)  # fmt: skip


def convention_entry(convention: SourceConvention, smplx_mapping: dict) -> tuple[dict, list[str]]:
    """(the profile source entry of convention, the SMPL-X targets it could not rename) from
    an SMPL-X joint_mapping {SMPL-X joint: robot body}."""
    mapping = {convention.names[t]: body for t, body in smplx_mapping.items() if t in convention.names}
    skipped = [t for t in smplx_mapping if t not in convention.names]
    entry = {
        "name": convention.name,
        "type": convention.type,
        "joint_mapping": mapping,
        "height_estimation": copy.deepcopy(convention.height_estimation),
        "base_orientation": dict(convention.base_orientation),
    }
    return entry, skipped
