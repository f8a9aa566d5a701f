"""Penetration of the robot into the terrain (as in the OmniRetarget evaluation), from signed distances.

With d[t, n] the signed distance (m) of robot point or geom n to the terrain at frame t
(negative inside) and depth_t = max(0, -min_n d[t, n]) the frame's largest depth:

    frames     = #{t : depth_t > tolerance}          (1 cm in the reference evaluation)
    duration   = frames / T
    max_depth  = max_t depth_t

max_depth is taken over every frame. The reference takes it over the penetrating frames; the
two agree whenever any frame penetrates (the deepest frame is then one of them), and where none
does the reference's figure is 0 while this one still tells how deep the robot sinks (less
than the tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PENETRATION_TOLERANCE = 0.01


@dataclass(frozen=True)
class Penetration:
    """duration: fraction of frames deeper than the tolerance; max_depth (m); frames: their
    count; depth: (T,) per-frame largest depth (m, >= 0); worst: (T,) index n of the deepest
    point or geom per frame."""

    duration: float
    max_depth: float
    frames: int
    depth: np.ndarray
    worst: np.ndarray


def penetration(signed_distance: np.ndarray, tolerance: float = PENETRATION_TOLERANCE) -> Penetration:
    """Penetration figures of signed distances (T, N) (m, negative inside the terrain)."""
    distance = np.asarray(signed_distance, dtype=np.float64)
    if distance.ndim != 2 or distance.shape[0] == 0 or distance.shape[1] == 0:
        raise ValueError(f"signed_distance must have shape (T, N) with T, N >= 1, got {distance.shape}")
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    depth = np.maximum(0.0, -distance.min(axis=1)) + 0.0  # + 0.0: no -0.0
    frames = int(np.count_nonzero(depth > tolerance))
    return Penetration(
        duration=frames / len(depth),
        max_depth=float(depth.max()),
        frames=frames,
        depth=depth,
        worst=np.argmin(distance, axis=1),
    )
