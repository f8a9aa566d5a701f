"""Dataset bookkeeping for the batch converter: finding clips, shards and job lists, output
paths, completeness (for resuming), per-clip sidecars and the failures file.

Output layout: a clip INPUT/a/b/clip.npz becomes OUTPUT/a/b/clip_retargeted.npz plus its
sidecar OUTPUT/a/b/clip_retargeted.json (its quality report, metrics.QualityReport without the
per-frame arrays). A clip is complete when both exist
and the npz reads back with every key; both are written under temporary names and renamed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .export import SEED_KEYS, SUFFIX


def find_clips(input_dir: str | os.PathLike, pattern: str) -> list[Path]:
    """Clips under input_dir matching the glob pattern (recursive with **), sorted, relative."""
    root = Path(input_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"input folder {root} does not exist")
    return sorted(p.relative_to(root) for p in root.glob(pattern) if p.is_file())


def shard(clips: list[Path], num_shards: int, shard_index: int) -> list[Path]:
    """Clip i of the sorted list goes to shard i mod num_shards: every clip in exactly one."""
    if num_shards < 1 or not 0 <= shard_index < num_shards:
        raise ValueError(f"--shard-index must be in [0, {num_shards}), got {shard_index}")
    return sorted(clips)[shard_index::num_shards]


def read_job_list(path: str | os.PathLike, input_dir: str | os.PathLike) -> list[Path]:
    """Clips named one per line in a job-list file, relative to input_dir (or absolute inside
    it); blank lines and lines starting with # are skipped."""
    path, root = Path(path), Path(input_dir).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"job list {path} does not exist")
    clips = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        clip = Path(line)
        if clip.is_absolute():
            try:
                clip = clip.resolve().relative_to(root)
            except ValueError:
                raise ValueError(f"{path}:{number}: {line} is not inside the input folder {root}") from None
        clips.append(clip)
    return clips


def output_path(output_dir: str | os.PathLike, clip: Path) -> Path:
    """OUTPUT/<clip folder>/<clip stem>_retargeted.npz."""
    return Path(output_dir) / clip.parent / (clip.stem + SUFFIX)


def sidecar_path(npz_path: Path) -> Path:
    """The quality report sidecar beside an output npz: same name, .json."""
    return npz_path.with_suffix(".json")


def is_complete(npz_path: Path) -> bool:
    """True when the output npz reads back with every key and its sidecar exists."""
    if not (npz_path.is_file() and sidecar_path(npz_path).is_file()):
        return False
    try:
        with np.load(npz_path) as data:
            return all(key in data.files for key in SEED_KEYS) and len(data["joint_pos"]) > 0
    except Exception:  # noqa: BLE001 - any unreadable file is incomplete
        return False


def append_failure(failures_path: Path, clip: str, error: BaseException) -> None:
    """Append one JSON line {path, error} to the failures file."""
    failures_path.parent.mkdir(parents=True, exist_ok=True)
    with open(failures_path, "a") as stream:
        stream.write(json.dumps({"path": clip, "error": f"{type(error).__name__}: {error}"}) + "\n")
