"""Joint-limit violations and joint speed and acceleration peaks, from joint angles (T, D).

Limits: with lower l_j and upper u_j (+-inf where a joint is unlimited),

    violation[t, j] = max(0, l_j - q[t, j], q[t, j] - u_j)        (rad, or m for slide joints)
    margin[t, j]    = min(q[t, j] - l_j, u_j - q[t, j])           (negative outside)

and a violation counts when it exceeds the tolerance.

Rates at framerate f (step h = 1 / f), by finite differences that are exact for quadratics:

    speed[t]        = |q[t+1] - q[t-1]| / (2 h)          (one-sided at the two ends)
    acceleration[t] = |q[t+1] - 2 q[t] + q[t-1]| / h^2   (the ends repeat their neighbours)

A peak is compared with its limit as peak / limit (a ratio above 1 breaks the limit); joints
without a limit (inf) have ratio 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LIMIT_TOLERANCE = 1e-6


@dataclass(frozen=True)
class JointLimits:
    """violations: joint-frames beyond the tolerance; worst: largest violation; worst_joint:
    its joint index (None when there is none); margin_min: smallest margin over the clip;
    violation: (T, D)."""

    violations: int
    worst: float
    worst_joint: int | None
    margin_min: float
    violation: np.ndarray


def joint_limits(
    joints: np.ndarray, lower: np.ndarray, upper: np.ndarray, tolerance: float = LIMIT_TOLERANCE
) -> JointLimits:
    """Limit figures of joint angles (T, D) against limits lower, upper (D,)."""
    q = np.asarray(joints, dtype=np.float64)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    if q.ndim != 2 or lower.shape != (q.shape[1],) or upper.shape != (q.shape[1],):
        raise ValueError(f"joints (T, D) and limits (D,) expected, got {q.shape}, {lower.shape}, {upper.shape}")
    violation = np.maximum(0.0, np.maximum(lower - q, q - upper))
    margin = np.minimum(q - lower, upper - q)
    beyond = violation > tolerance
    worst = float(violation.max()) if violation.size else 0.0
    return JointLimits(
        violations=int(beyond.sum()),
        worst=worst,
        worst_joint=int(np.unravel_index(np.argmax(violation), violation.shape)[1]) if beyond.any() else None,
        margin_min=float(margin.min()) if margin.size else float("inf"),
        violation=violation,
    )


@dataclass(frozen=True)
class JointRates:
    """speed (T, D) and acceleration (T, D) magnitudes; per rate its peak, the joint of the
    peak, peak / limit over the joints (ratio) and the joint-frames above the limit."""

    speed: np.ndarray
    acceleration: np.ndarray
    speed_peak: float
    speed_peak_joint: int
    speed_ratio: float
    speed_violations: int
    acceleration_peak: float
    acceleration_peak_joint: int
    acceleration_ratio: float
    acceleration_violations: int


def joint_speed(joints: np.ndarray, framerate: float) -> np.ndarray:
    """|dq/dt| (T, D) by central differences (one-sided at the ends); T >= 2."""
    return np.abs(np.gradient(np.asarray(joints, dtype=np.float64), 1.0 / framerate, axis=0))


def joint_acceleration(joints: np.ndarray, framerate: float) -> np.ndarray:
    """|d2q/dt2| (T, D) by second differences (the two ends repeat their neighbours); T >= 3."""
    q = np.asarray(joints, dtype=np.float64)
    inner = (q[2:] - 2.0 * q[1:-1] + q[:-2]) * framerate**2
    return np.abs(np.concatenate([inner[:1], inner, inner[-1:]], axis=0))


def _peak(rate: np.ndarray, limit: np.ndarray) -> tuple[float, int, float, int]:
    per_joint = rate.max(axis=0)
    ratio = np.where(np.isfinite(limit), per_joint / limit, 0.0)
    return float(per_joint.max()), int(np.argmax(per_joint)), float(ratio.max()), int((rate > limit).sum())


def joint_rates(
    joints: np.ndarray,
    framerate: float,
    speed_limits: np.ndarray | float = np.inf,
    acceleration_limits: np.ndarray | float = np.inf,
) -> JointRates:
    """Speed and acceleration figures of joint angles (T, D), T >= 3, at framerate (frames/s),
    against limits (D,) or one number (inf: no limit)."""
    q = np.asarray(joints, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] < 3 or q.shape[1] == 0:
        raise ValueError(f"joints must have shape (T, D) with T >= 3, D >= 1, got {q.shape}")
    if not framerate > 0:
        raise ValueError(f"framerate must be > 0, got {framerate}")
    speed_limits = np.broadcast_to(np.asarray(speed_limits, dtype=np.float64), q.shape[1:])
    acceleration_limits = np.broadcast_to(np.asarray(acceleration_limits, dtype=np.float64), q.shape[1:])
    if np.any(speed_limits <= 0) or np.any(acceleration_limits <= 0):
        raise ValueError("joint speed and acceleration limits must be > 0")
    speed, acceleration = joint_speed(q, framerate), joint_acceleration(q, framerate)
    s_peak, s_joint, s_ratio, s_count = _peak(speed, speed_limits)
    a_peak, a_joint, a_ratio, a_count = _peak(acceleration, acceleration_limits)
    return JointRates(speed, acceleration, s_peak, s_joint, s_ratio, s_count, a_peak, a_joint, a_ratio, a_count)
