"""Every shipped robot profile (robot_models/*/*.json, found by glob): it loads, its mapping
resolves, the demo clip retargets with finite output and joint limits held exactly, and its
T-pose tracking error stays within the bound stated below.

A new profile must add its bounds to T_POSE_BOUNDS (measured, plus about 30%), or its test
fails.
"""

from __future__ import annotations

import numpy as np
import pytest
from robot_tracking import clip_errors, retargeter, shipped_profiles

from omniretarget_jax.robot import load_robot_config

# Robot (its robot_models folder) -> (mean, max) T-pose tracking error bound in metres, about
# 1.3 x the value measured when the profile was written (in the comment: mean / max, cm).
T_POSE_BOUNDS = {
    "apptronik_apollo": (0.020, 0.067),  # 1.51 / 5.15
    "berkeley_humanoid": (0.008, 0.012),  # 0.61 / 0.89
    "booster_t1": (0.009, 0.019),  # 0.67 / 1.45
    "robotis_op3": (0.006, 0.020),  # 0.42 / 1.54
    "unitree_g1": (0.017, 0.047),  # 1.25 / 3.55
    "unitree_h1": (0.029, 0.077),  # 2.21 / 5.89
}
# No bound may exceed these for a 1.70 m robot (scaled by robot height / 1.70 m).
MEAN_CAP, MAX_CAP, HUMAN_HEIGHT = 0.05, 0.12, 1.70


@pytest.mark.parametrize("path", shipped_profiles(), ids=lambda p: p.parent.name)
def test_robot_profile(path):
    robot = path.parent.name
    assert robot in T_POSE_BOUNDS, (
        f"{path}: no T-pose tracking bound for {robot!r}; measure it and add it to "
        "T_POSE_BOUNDS in tests/test_robot_profiles.py"
    )
    profile = load_robot_config(path)
    assert profile["name"] == robot == path.stem
    rt = retargeter(str(path))
    assert rt.validate_joint_mapping() == []

    demo, _ = clip_errors(str(path), "demo")
    assert np.all(np.isfinite(demo.qpos))
    joints = demo.qpos[:, 7:]
    assert np.all(joints >= rt.joints.lower) and np.all(joints <= rt.joints.upper)

    mean_bound, max_bound = T_POSE_BOUNDS[robot]
    size = rt.robot_height / HUMAN_HEIGHT
    assert mean_bound <= MEAN_CAP * size and max_bound <= MAX_CAP * size, (
        f"{robot}: bounds {T_POSE_BOUNDS[robot]} exceed the caps for a {rt.robot_height:.2f} m robot"
    )
    _, errors = clip_errors(str(path), "t_pose")
    assert errors.mean() <= mean_bound and errors.max() <= max_bound, (
        f"{robot}: T-pose tracking error mean {errors.mean():.4f} m, max {errors.max():.4f} m; "
        f"bounds {mean_bound} / {max_bound}"
    )
