"""The registry of source adapters: adapters register themselves by name.

    @register("my_format")
    class MyFormatSource(DataSource): ...

    create_data_source("my_format", "clip.ext", {"option": 1}).load()  -> MotionData
"""

from __future__ import annotations

from pathlib import Path
from .base import DataSource

_ADAPTERS: dict[str, type[DataSource]] = {}

# The shipped adapters' motion files: adapter type -> (file endings, what the files hold).
FILE_FORMATS = {
    "smplx": ((".npy", ".npz"), "SMPL-X joint positions or AMASS stage-ii parameters"),
    "joint_positions": ((".npy", ".npz"), "joint positions with their names"),
    "bvh": ((".bvh",), "BVH motion capture"),
    "asf": ((".amc",), "Acclaim/CMU motion capture, beside its .asf skeleton"),
    "omomo": ((".p", ".pkl"), "OMOMO human-object sequences"),
}


def unsupported_file(path: str | Path, source_type: str) -> ValueError:
    """The error for a motion file the source_type adapter does not read: the formats each
    adapter reads and how to choose one (a source config's type, retarget's --source, batch's
    --source-type)."""
    suffix = Path(path).suffix.lower()
    endings, _ = FILE_FORMATS[source_type]
    fitting = [kind for kind, (ends, _) in FILE_FORMATS.items() if suffix in ends]
    hint = f" a {suffix} file is read by the {' or '.join(map(repr, fitting))} source;" if fitting else ""
    listed = "; ".join(f"{kind}: {' '.join(ends)} ({what})" for kind, (ends, what) in FILE_FORMATS.items())
    return ValueError(
        f"{path}: the {source_type!r} source reads {' or '.join(endings)} files, not {suffix or 'no ending'!r};"
        f"{hint} choose the source with a source config's `type` (configs/<type>_template.yaml,"
        f" --source-config), retarget's --source or batch's --source-type. Supported: {listed}"
    )


def register(name: str):
    """Class decorator: make the adapter available to create_data_source under name."""

    def decorate(adapter: type[DataSource]) -> type[DataSource]:
        if name in _ADAPTERS and _ADAPTERS[name] is not adapter:
            raise ValueError(f"source adapter {name!r} is already registered by {_ADAPTERS[name]!r}")
        _ADAPTERS[name] = adapter
        return adapter

    return decorate


def registered_sources() -> list[str]:
    """Names of the registered adapters, sorted."""
    return sorted(_ADAPTERS)


def create_data_source(source_type: str, motion_file: str | Path, source_config: dict | None = None) -> DataSource:
    """The adapter registered as source_type, for motion_file with source_config options."""
    if source_type not in _ADAPTERS:
        raise ValueError(f"unknown source type {source_type!r}; known: {registered_sources()}")
    return _ADAPTERS[source_type].from_config(motion_file, dict(source_config or {}))
