"""Dataset bookkeeping for the batch converter: finding clips, shards and job lists, output
paths, completeness (for resuming), per-clip sidecars and the failures file.

Output layout: a clip INPUT/a/b/clip.npz has the output stem OUTPUT/a/b/clip_retargeted; each
selected format adds its ending (export.FORMAT_SUFFIXES: clip_retargeted.npz,
clip_retargeted_beyondmimic.npz, clip_retargeted.csv) and the sidecar of quality figures is
clip_retargeted.json (its quality report, metrics.QualityReport without the per-frame arrays).
A clip is complete when the sidecar exists and the file of every selected format reads back
whole; all are written under temporary names and renamed.
"""

from __future__ import annotations

import json
import os
import traceback
from pathlib import Path

from . import export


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


def output_stem(output_dir: str | os.PathLike, clip: Path) -> Path:
    """OUTPUT/<clip folder>/<clip stem>_retargeted, the common stem of a clip's outputs."""
    return Path(output_dir) / clip.parent / (clip.stem + "_retargeted")


def sidecar_path(output: Path) -> Path:
    """The quality sidecar of a clip's outputs, given their stem or any of their files:
    export.output_stem(output) + .json (clip_retargeted.npz -> clip_retargeted.json)."""
    stem = export.output_stem(output)
    return stem.with_name(stem.name + ".json")


def is_complete(output: Path, formats=("seed",)) -> bool:
    """True when the sidecar of output (a stem or one of its files) exists and the file of
    every format reads back whole."""
    if not sidecar_path(output).is_file():
        return False
    return all(export.is_readable(path, fmt) for fmt, path in export.output_paths(output, formats).items())


def append_failure(failures_path: Path, clip: str, error: BaseException) -> None:
    """Append one JSON line {path, error, traceback} to the failures file."""
    failures_path.parent.mkdir(parents=True, exist_ok=True)
    record = {"path": clip, "error": f"{type(error).__name__}: {error}", "traceback": error_traceback(error)}
    with open(failures_path, "a") as stream:
        stream.write(json.dumps(record) + "\n")


def error_traceback(error: BaseException) -> str:
    """The traceback text of error: of the worker process that raised it where it has one
    (workers.run_each), else its own."""
    return getattr(error, "worker_traceback", None) or "".join(
        traceback.format_exception(type(error), error, error.__traceback__)
    )
