"""Robot models (URDF/MJCF with a free base) and robot profiles."""

from omniretarget_jax.robot.model import (
    JointInfo,
    body_names,
    detect_robot_height,
    joint_info,
    load_robot_model,
    neutral_joint_pose,
)
from omniretarget_jax.robot.profile import (
    RobotProfile,
    default_profile_path,
    load_robot_config,
    resolve_model_path,
    with_retargeting,
)

__all__ = [
    "JointInfo",
    "RobotProfile",
    "body_names",
    "default_profile_path",
    "detect_robot_height",
    "joint_info",
    "load_robot_model",
    "load_robot_config",
    "neutral_joint_pose",
    "resolve_model_path",
    "with_retargeting",
]
