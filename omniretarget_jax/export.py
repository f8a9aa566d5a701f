"""Output writers. Every file is written under a temporary name and renamed, so an
interrupted run never leaves a partial file behind.

Seed npz schema: framerate (), joint_names (DOF,), joint_pos (T, DOF), base_pos_w (T, 3),
base_quat_w (T, 4) wxyz.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

SUFFIX = "_retargeted.npz"


def retargeted_path(path: str | os.PathLike) -> Path:
    """The output path with its name normalised to end in _retargeted.npz."""
    path = Path(path)
    name = path.name
    if name.endswith(SUFFIX):
        return path
    stem = name[: -len(".npz")] if name.endswith(".npz") else name
    return path.with_name(stem + SUFFIX)


def write_atomic_npz(path: str | os.PathLike, **arrays) -> Path:
    """np.savez to a temporary file beside path, then rename it onto path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            np.savez(stream, **arrays)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_seed_npz(path, qpos: np.ndarray, joint_names, framerate: float) -> Path:
    """Write qpos (T, 7 + DOF) in the seed's npz schema to retargeted_path(path)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    return write_atomic_npz(
        retargeted_path(path),
        framerate=np.float64(framerate),
        joint_names=np.asarray(list(joint_names), dtype=str),
        joint_pos=qpos[:, 7:],
        base_pos_w=qpos[:, :3],
        base_quat_w=qpos[:, 3:7],
    )
