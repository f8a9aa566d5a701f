"""When to reject a clip: thresholds on the per-clip figures of a QualityReport, and the
robot's joint speed and acceleration limits, both from the robot profile.

Profile keys (robot block or top level):

    "quality_thresholds": {"max_penetration_duration": 0.05, "min_contact_preservation": 0.8, ...}
    "joint_velocity_limits": 37.0            or {"left_knee_joint": 20.0, ...}   (rad/s)
    "joint_acceleration_limits": 600.0       or {joint: rad/s^2}

A threshold named max_<figure> rejects a clip whose figure is above it, min_<figure> one whose
figure is below it; null switches it off, and a figure the report lacks (one that needs the
source, evaluated without it) is not checked. Keys left out keep the defaults below.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..keys import check_known_keys


@dataclass(frozen=True)
class QualityThresholds:
    """Reject a clip when a figure passes its threshold (None: not checked)."""

    max_penetration_duration: float | None = 0.05
    max_penetration_max_depth_m: float | None = 0.05
    max_self_penetration_max_depth_m: float | None = 0.02
    max_foot_sliding_duration: float | None = 0.10
    min_contact_preservation: float | None = 0.80
    max_object_penetration_max_depth_m: float | None = 0.05
    min_object_contact_preservation: float | None = 0.80
    max_joint_limit_worst_violation_rad: float | None = 0.01
    max_joint_speed_peak_ratio: float | None = 1.0
    max_joint_acceleration_peak_ratio: float | None = 1.0
    max_tracking_error_max_m: float | None = 0.15

    @classmethod
    def from_dict(cls, values: Mapping | None) -> QualityThresholds:
        """Thresholds from a profile block; unknown keys and non-numbers raise ValueError."""
        values = dict(values or {})
        known = [f.name for f in dataclasses.fields(cls)]
        check_known_keys(values, known, "quality_thresholds", "keys")
        for key, value in values.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise ValueError(f"quality_thresholds {key!r} must be a number or null, got {value!r}")
        return cls(**{k: None if v is None else float(v) for k, v in values.items()})

    def reasons(self, figures: Mapping) -> list[str]:
        """Why figures (name -> value) fail: one line per threshold passed ([] if none)."""
        out = []
        for f in dataclasses.fields(self):
            limit = getattr(self, f.name)
            bound, figure = f.name.split("_", 1)
            value = figures.get(figure)
            if limit is None or value is None:
                continue
            if (bound == "max" and value > limit) or (bound == "min" and value < limit):
                out.append(f"{figure} {value:.4g} {'>' if bound == 'max' else '<'} {limit:g}")
        return out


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
