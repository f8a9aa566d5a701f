"""The demo skeleton: a small forward-kinematics skeleton of adult proportions (1.70 m, head
top) in SMPL-X body-joint order (22 joints), +Z up, metres. demo.py poses it; make_profile.py
maps its T-pose onto a robot.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .names import SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS

# Rest offsets of each joint from its parent, in the parent's frame (22, 3), metres.
# The rest pose is a T-pose: legs straight down, arms straight out sideways.
REST_OFFSETS = (
    (0.0, 0.0, 0.0),  # Pelvis (root)
    (0.0, 0.085, -0.07),  # L_Hip
    (0.0, -0.085, -0.07),  # R_Hip
    (0.0, 0.0, 0.10),  # Spine1
    (0.0, 0.0, -0.40),  # L_Knee
    (0.0, 0.0, -0.40),  # R_Knee
    (0.0, 0.0, 0.13),  # Spine2
    (0.0, 0.0, -0.38),  # L_Ankle
    (0.0, 0.0, -0.38),  # R_Ankle
    (0.0, 0.0, 0.06),  # Spine3
    (0.14, 0.0, -0.06),  # L_Foot (toes)
    (0.14, 0.0, -0.06),  # R_Foot
    (0.0, 0.0, 0.22),  # Neck
    (0.0, 0.07, 0.15),  # L_Collar
    (0.0, -0.07, 0.15),  # R_Collar
    (0.0, 0.0, 0.14),  # Head
    (0.0, 0.11, 0.02),  # L_Shoulder
    (0.0, -0.11, 0.02),  # R_Shoulder
    (0.0, 0.27, 0.0),  # L_Elbow
    (0.0, -0.27, 0.0),  # R_Elbow
    (0.0, 0.25, 0.0),  # L_Wrist
    (0.0, -0.25, 0.0),  # R_Wrist
)
TOE_HEIGHT = 0.02  # Foot joint above the ground when the foot is flat
THIGH = 0.40
SHIN = 0.38
PELVIS_HEIGHT = TOE_HEIGHT - sum(REST_OFFSETS[j][2] for j in (1, 4, 7, 10))  # 0.93, legs straight
HEAD_TOP_OFFSET = 0.12  # head top above the Head joint
SPINE_TO_HEAD = sum(REST_OFFSETS[j][2] for j in (3, 6, 9, 12, 15))  # Spine1 .. Head
STANDING_HEIGHT = PELVIS_HEIGHT + SPINE_TO_HEAD + HEAD_TOP_OFFSET  # 1.70, head top


def forward_kinematics(root_pos: np.ndarray, root_rot: Rotation, local: list) -> np.ndarray:
    """World joint positions (T, 22, 3) of the demo skeleton.

    root_pos: (T, 3) pelvis position; root_rot: T pelvis rotations; local: 22 Rotation stacks
    of T each, joint j's rotation in its parent's frame (local[0] is ignored).
    """
    offsets = np.array(REST_OFFSETS)
    world_rot: list[Rotation] = [root_rot]
    positions = [np.asarray(root_pos, dtype=np.float64)]
    for j in range(1, len(SMPLX_BODY_JOINTS)):
        parent = int(SMPLX_BODY_PARENTS[j])
        positions.append(positions[parent] + world_rot[parent].apply(offsets[j]))
        world_rot.append(world_rot[parent] * local[j])
    return np.stack(positions, axis=1)


def t_pose_positions() -> np.ndarray:
    """Joint positions (22, 3) of the rest pose (a T-pose: legs straight down, arms straight out
    sideways), the pelvis at (0, 0, PELVIS_HEIGHT)."""
    local = [Rotation.identity(1) for _ in SMPLX_BODY_JOINTS]
    return forward_kinematics(np.array([[0.0, 0.0, PELVIS_HEIGHT]]), Rotation.identity(1), local)[0]
