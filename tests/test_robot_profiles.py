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
# 1.3 x the value measured when the profile was written (in the comment: mean / max, cm, as
# measured with the hard constraints, the default; with penetration_resolver "none" in
# brackets). Apollo's and Berkeley's were raised for the hard constraints: see "Legs above".
T_POSE_BOUNDS = {
    "apptronik_apollo": (0.032, 0.067),  # 2.43 / 3.96 (1.48 / 5.14)
    "berkeley_humanoid": (0.058, 0.077),  # 4.40 / 5.87 (0.61 / 0.83)
    "booster_t1": (0.009, 0.019),  # 0.68 / 1.45 (0.66 / 1.53)
    "robotis_op3": (0.006, 0.020),  # 0.43 / 1.54 (0.42 / 1.56)
    "unitree_g1": (0.017, 0.047),  # 1.26 / 3.64 (1.25 / 3.53)
    "unitree_h1": (0.029, 0.077),  # 2.26 / 5.82 (2.31 / 5.66)
}
# No bound may exceed these for a 1.70 m robot (scaled by robot height / 1.70 m).
MEAN_CAP, MAX_CAP, HUMAN_HEIGHT = 0.05, 0.12, 1.70
# Legs above their targets: Apollo's and Berkeley's legs, standing on their soles, are higher
# than the scaled T-pose's. At the default pose their hip, knee and ankle points are 2.6, 2.9,
# 3.2 cm (Apollo) and 6.0, 6.1, 6.1 cm (Berkeley) above their targets, the source being grounded
# at its toes, whose points these profiles put on the robot's sole; Berkeley's ankle point is
# 9.2 cm above its sole, the scaled source's ankle 3.1 cm above its toe. The feet cannot go
# into the floor, so these errors remain (without the constraints the solve sank the soles 4.6
# and 7.8 cm into the floor to track the legs), and Berkeley's bounds exceed the caps.
CAPS_EXEMPT = {"berkeley_humanoid"}


@pytest.mark.parametrize("path", shipped_profiles(), ids=lambda p: p.parent.name)
def test_robot_profile(path):
    robot = path.parent.name
    assert robot in T_POSE_BOUNDS, (
        f"{path}: no T-pose tracking bound for {robot!r}; measure it and add it to "
        "T_POSE_BOUNDS in tests/test_robot_profiles.py"
    )
    profile = load_robot_config(path)
    assert profile.name == robot == path.stem
    rt = retargeter(str(path))
    assert rt.validate_joint_mapping() == []

    demo, _ = clip_errors(str(path), "demo")
    assert np.all(np.isfinite(demo.qpos))
    joints = demo.qpos[:, 7:]
    assert np.all(joints >= rt.joints.lower) and np.all(joints <= rt.joints.upper)

    mean_bound, max_bound = T_POSE_BOUNDS[robot]
    size = rt.robot_height / HUMAN_HEIGHT
    assert robot in CAPS_EXEMPT or (mean_bound <= MEAN_CAP * size and max_bound <= MAX_CAP * size), (
        f"{robot}: bounds {T_POSE_BOUNDS[robot]} exceed the caps for a {rt.robot_height:.2f} m robot"
    )
    _, errors = clip_errors(str(path), "t_pose")
    assert errors.mean() <= mean_bound and errors.max() <= max_bound, (
        f"{robot}: T-pose tracking error mean {errors.mean():.4f} m, max {errors.max():.4f} m; "
        f"bounds {mean_bound} / {max_bound}"
    )
