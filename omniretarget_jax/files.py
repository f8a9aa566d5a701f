"""Atomic file writes: every file is filled under a hidden temporary name beside it
(.name.PID.RANDOM.tmp) and renamed onto its path, so an interrupted run never leaves a partial
file behind.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Callable

import numpy as np


def _temporary_prefix(path: Path) -> str:
    """Hidden temporaries beside path, named with the writer's process id: .name.PID."""
    return f".{path.name}.{os.getpid()}."


def _create_temporary(path: Path) -> Path:
    """A new empty temporary beside path, .name.PID.RANDOM.tmp, created with mode 0o666 less the
    umask (as open() creates a file), so the renamed file has a new file's permissions."""
    while True:
        temporary = path.parent / f"{_temporary_prefix(path)}{secrets.token_hex(4)}.tmp"
        try:
            os.close(os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return temporary


def write_atomic_file(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call write(temporary) to fill a temporary file beside path (hidden, ending in .tmp),
    then rename it onto path; the temporary is removed if write fails."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = _create_temporary(path)
    try:
        write(temporary)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_atomic(path: str | os.PathLike, write) -> Path:
    """Call write(stream) on a temporary file beside path (binary), then rename it onto path."""

    def fill(temporary: Path) -> None:
        with open(temporary, "wb") as stream:
            write(stream)

    return write_atomic_file(path, fill)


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
