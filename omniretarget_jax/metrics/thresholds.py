"""The robot's joint speed and acceleration limits from the robot profile, in joint order.
The thresholds on a QualityReport's per-clip figures that decide when to reject a clip are
settings.QualityThresholds (the profile validates them at load).

Profile keys (robot block or top level):

    "quality_thresholds": {"max_penetration_duration": 0.05, "min_contact_preservation": 0.8, ...}
    "joint_velocity_limits": 37.0            or {"left_knee_joint": 20.0, ...}   (rad/s)
    "joint_acceleration_limits": 600.0       or {joint: rad/s^2}

A threshold named max_<figure> rejects a clip whose figure is above it, min_<figure> one whose
figure is below it; null switches it off, and a figure the report lacks (one that needs the
source, evaluated without it) is not checked. Keys left out keep the defaults below.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np


def joint_limit_array(limits, joint_names: tuple[str, ...], what: str) -> np.ndarray:
    """(D,) limits in joint order from None (no limits: inf), one number, or {joint: number}
    (joints left out: inf). Raises ValueError for unknown joints or values that are not > 0."""
    names = tuple(joint_names)
    if limits is None:
        return np.full(len(names), np.inf)
    if isinstance(limits, Mapping):
        unknown = sorted(set(limits) - set(names))
        if unknown:
            raise ValueError(f"{what} name joints the robot lacks: {unknown}")
        values = np.array([limits.get(n, np.inf) for n in names], dtype=np.float64)
    elif isinstance(limits, (int, float)) and not isinstance(limits, bool):
        values = np.full(len(names), float(limits))
    else:
        raise ValueError(f"{what} must be a number or an object of joint name -> number, got {limits!r}")
    if np.any(~(values > 0)):
        raise ValueError(f"{what} must be > 0")
    return values
