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


def _temporary_prefix(path: Path) -> str:
    """Hidden temporaries beside path, named with the writer's process id: .name.PID."""
    return f".{path.name}.{os.getpid()}."


def write_atomic(path: str | os.PathLike, write) -> Path:
    """Call write(stream) on a temporary file beside path (binary), then rename it onto path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=_temporary_prefix(path), suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            write(stream)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_atomic_npz(path: str | os.PathLike, **arrays) -> Path:
    """np.savez to a temporary file beside path, then rename it onto path."""
    return write_atomic(path, lambda stream: np.savez(stream, **arrays))


def write_atomic_text(path: str | os.PathLike, text: str) -> Path:
    """Write text to a temporary file beside path, then rename it onto path."""
    return write_atomic(path, lambda stream: stream.write(text.encode()))


def remove_stale_temporaries(folder: str | os.PathLike) -> int:
    """Delete temporaries under folder left by writers that no longer run (a killed run);
    returns how many. Temporaries of live processes (another shard) are kept."""
    removed = 0
    for temporary in Path(folder).rglob(".*.tmp"):
        pid = temporary.name.rsplit(".", 3)[-3] if temporary.name.count(".") >= 3 else ""
        if pid.isdigit() and _process_alive(int(pid)):
            continue
        temporary.unlink(missing_ok=True)
        removed += 1
    return removed


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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


SEED_KEYS = ("framerate", "joint_names", "joint_pos", "base_pos_w", "base_quat_w")


def read_seed_npz(path: str | os.PathLike) -> tuple[np.ndarray, tuple[str, ...], float]:
    """(qpos (T, 7 + DOF), joint names (DOF,), framerate) of a seed-schema npz.

    Raises FileNotFoundError for a missing file and ValueError naming the file and the key for
    an unreadable file, a missing key or arrays of the wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"result file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except Exception as error:  # noqa: BLE001 - any unreadable file gets the same message
        raise ValueError(f"{path}: not a readable .npz file ({type(error).__name__}: {error})") from None
    missing = [key for key in SEED_KEYS if key not in arrays]
    if missing:
        raise ValueError(f"{path}: missing key(s) {missing} of the seed schema (has: {sorted(arrays)})")
    joints, base, quat = arrays["joint_pos"], arrays["base_pos_w"], arrays["base_quat_w"]
    frames = len(joints)
    expected = {"joint_pos": (frames, len(arrays["joint_names"])), "base_pos_w": (frames, 3), "base_quat_w": (frames, 4)}
    for key, shape in expected.items():
        if np.shape(arrays[key]) != shape:
            raise ValueError(f"{path}: key {key!r} has shape {np.shape(arrays[key])}, expected {shape}")
    if np.shape(arrays["framerate"]) != () or not float(arrays["framerate"]) > 0:
        raise ValueError(f"{path}: key 'framerate' must be one positive number, got {arrays['framerate']!r}")
    qpos = np.concatenate([base, quat, joints], axis=1).astype(np.float64)
    if not np.all(np.isfinite(qpos)):
        raise ValueError(f"{path}: non-finite values in joint_pos, base_pos_w or base_quat_w")
    return qpos, tuple(str(n) for n in arrays["joint_names"]), float(arrays["framerate"])
