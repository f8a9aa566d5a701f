"""One retargeted clip (RetargetResult), without JAX: the converter's workers make them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .prepare import PreparedClip


@dataclass(frozen=True)
class RetargetResult:
    """One retargeted clip.

    qpos: (T, 7 + DOF) rows [base xyz, base quaternion wxyz, joint angles (rad)] at framerate
    (frames/s); scale: the source-to-robot scale; joint_names: (DOF,) in qpos order;
    prepared: the PreparedClip that was solved.
    diagnostics: per-frame solver figures, each (T,) (solve.frame.solve_frame): energy_initial
    and energy (objective E at the frame's start and end), accepted (Gauss-Newton steps kept),
    violation (largest constraint violation beyond its tolerance, max(0, -g), metres).
    timings: wall seconds of "prepare" (host preparation and compilation, overlapped) and
    "solve" (the device solve), and "solve_started" (time.perf_counter() when it began).
    quality_figures: the clip's quality figures computed on the device with its solve
    (metrics.device.clip_figures, one numpy value each), when the batch computed them; else None.
    """

    qpos: np.ndarray
    framerate: float
    scale: float
    joint_names: tuple[str, ...]
    diagnostics: dict
    prepared: PreparedClip
    timings: dict
    quality_figures: dict | None = None
