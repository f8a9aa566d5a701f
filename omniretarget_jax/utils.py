"""Helpers kept for callers of the seed's API."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def load_smplx_trajectory(
    motion_file: str | Path,
    model_directory: str | Path | None = None,
    gender: str = "neutral",
    betas: Sequence[float] | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(positions (T, J, 3), joint orientations wxyz (T, 22, 4) or None) of an SMPL-X file.

    Reads through SmplxDataSource; orientations come from metadata["joint_orientations"]
    (stage-ii files, and .npz files with full_pose), else None. New code should use
    SmplxDataSource(...).load(), which returns MotionData.
    """
    from .data_sources.smplx import SmplxDataSource

    motion = SmplxDataSource(
        motion_file, model_directory=model_directory, gender=gender, betas=betas
    ).load()
    return motion.positions, motion.metadata.get("joint_orientations")
