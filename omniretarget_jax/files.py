"""Atomic file writes: every file is filled under a hidden temporary name beside it
(.name.PID.RANDOM.tmp) and renamed onto its path, so an interrupted run never leaves a partial
file behind. Raw arrays: written back to back (write_arrays) and read back into arrays of
known shapes and dtypes at known offsets (read_arrays), with no header to parse.
"""

from __future__ import annotations

import contextlib
import io
import os
import secrets
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np


def _temporary_prefix(path: Path) -> str:
    """Hidden temporaries beside path, named with the writer's process id: .name.PID."""
    return f".{path.name}.{os.getpid()}."


def _open_temporary(path: Path) -> tuple[Path, int]:
    """A new temporary beside path, .name.PID.RANDOM.tmp, created (O_EXCL) with mode 0o666 less
    the umask (as open() creates a file), so the renamed file has a new file's permissions:
    (its path, a descriptor open for writing)."""
    while True:
        temporary = path.parent / f"{_temporary_prefix(path)}{secrets.token_hex(4)}.tmp"
        try:
            return temporary, os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue


@contextlib.contextmanager
def _renamed_onto(path: str | os.PathLike) -> Iterator[tuple[Path, int]]:
    """A new temporary beside path (its folder made if missing): (its path, a descriptor open
    for writing, which the block closes), renamed onto path when the block ends and removed
    when it raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary, descriptor = _open_temporary(path)
    try:
        yield temporary, descriptor
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_atomic_file(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call write(temporary) to fill a temporary file beside path (hidden, ending in .tmp),
    then rename it onto path; the temporary is removed if write fails."""
    with _renamed_onto(path) as (temporary, descriptor):
        os.close(descriptor)
        write(temporary)
    return Path(path)


def write_atomic(path: str | os.PathLike, write) -> Path:
    """Call write(stream) on a temporary file beside path (binary, the descriptor that created
    it), then rename it onto path; the temporary is removed if write fails."""
    with _renamed_onto(path) as (_, descriptor), open(descriptor, "wb") as stream:
        write(stream)
    return Path(path)


def write_atomic_npz(path: str | os.PathLike, **arrays) -> Path:
    """np.savez to memory, then that archive in one write to a temporary file beside path,
    renamed onto path."""
    archive = io.BytesIO()
    np.savez(archive, **arrays)
    return write_atomic(path, lambda stream: stream.write(archive.getbuffer()))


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


def write_arrays(file, arrays: Iterable[np.ndarray]) -> list[int]:
    """Write each array's bytes (C order) back to back to an open binary file, from its current
    position: the byte offset of each."""
    offsets = []
    for array in arrays:
        offsets.append(file.tell())
        file.write(memoryview(np.ascontiguousarray(array).reshape(-1)).cast("B"))
    return offsets


def read_arrays(path: str | os.PathLike, pieces: Iterable[tuple[int, list[np.ndarray], str]]) -> None:
    """Fill arrays from a file written by write_arrays: each piece (offset, arrays, what) reads
    its arrays (C-contiguous) back to back from byte offset, with one os.preadv where the
    platform has it (else seek and readinto); OSError naming the file and `what` where it falls
    short."""
    with open(path, "rb", buffering=0) as file:
        for offset, arrays, what in pieces:
            views = [memoryview(array.reshape(-1)).cast("B") for array in arrays]
            if hasattr(os, "preadv"):
                read = os.preadv(file.fileno(), views, offset)
            else:
                file.seek(offset)
                read = sum(file.readinto(view) for view in views)
            expected = sum(view.nbytes for view in views)
            if read != expected:
                raise OSError(f"{path}: {what} falls short: read {read} of {expected} bytes at byte {offset}")
