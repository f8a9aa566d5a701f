"""YAML source configurations: which adapter reads which motion file, with which options.

    type: joint_positions          # a registered adapter (required)
    motion: clip.npy               # the motion file (required)
    source: mocap                  # robot-profile source entry for the joint mapping (optional)
    framerate: 120                 # the clip's frame rate, overriding the file's (optional)
    terrain: boxes.obj             # terrain mesh (optional; flat ground when absent)
    names_file: meta.json          # every other key is an option of the adapter
    units: m

A batch's source config (load_source_config(path, batch=True)) has every key but ``motion``:
the batch takes its clips from its input folder (SourceConfig.with_motion).

Relative paths (motion, terrain, and the options model_directory, names_file or any option
named *_file, *_dir, *_directory, *_path) resolve against the YAML file's folder. Options whose
value is null are left out, so the adapter's default applies. ``framerate`` replaces the
loaded clip's frame rate (SourceConfig.load(), and the CLI).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..motion import MotionData
from .base import DataSource
from .registry import create_data_source, registered_sources

RESERVED_KEYS = ("type", "motion", "source", "framerate", "terrain")
PATH_OPTIONS = ("model_directory", "names_file")
PATH_SUFFIXES = ("_file", "_dir", "_directory", "_path")


@dataclass(frozen=True)
class SourceConfig:
    """One parsed source configuration.

    type: registered adapter name. motion: the motion file (absolute when read from YAML; None
    in a batch's config until with_motion).
    options: adapter options. source: the robot-profile source entry to take the joint mapping
    from, or None (the entry of this type, else the profile's default). framerate: clip frame
    rate override or None. terrain: terrain mesh path or None. path: the YAML file, if any.
    """

    type: str
    motion: Path | None
    options: dict = field(default_factory=dict)
    source: str | None = None
    framerate: float | None = None
    terrain: Path | None = None
    path: Path | None = None

    def with_motion(self, motion: str | Path) -> "SourceConfig":
        """This configuration for another motion file (one clip of a batch)."""
        return dataclasses.replace(self, motion=Path(motion))

    def to_dict(self) -> dict:
        """The YAML mapping of this configuration (source_config_from_dict reads it back):
        absolute paths, options at the top level, unset keys left out."""
        raw = {"type": self.type, "motion": None if self.motion is None else str(Path(self.motion).absolute())}
        for key, value in self.options.items():
            is_path = isinstance(value, str) and (key in PATH_OPTIONS or key.endswith(PATH_SUFFIXES))
            raw[key] = str(Path(value).expanduser().absolute()) if is_path else value
        for key, value in (("source", self.source), ("framerate", self.framerate)):
            if value is not None:
                raw[key] = value
        if self.terrain is not None:
            raw["terrain"] = str(Path(self.terrain).absolute())
        return {key: value for key, value in raw.items() if value is not None}

    def data_source(self) -> DataSource:
        """The adapter for this configuration (create_data_source); errors name the YAML file."""
        try:
            return create_data_source(self.type, self.motion, self.options)
        except ValueError as error:
            if self.path is None:
                raise
            raise ValueError(f"source config {self.path}: {error}") from None

    def load(self) -> MotionData:
        """The clip: data_source().load(), with the framerate override applied when set."""
        motion = self.data_source().load()
        if self.framerate is not None:
            motion = dataclasses.replace(motion, framerate=self.framerate)
        return motion


def load_source_config(path: str | Path, batch: bool = False) -> SourceConfig:
    """Read a YAML source configuration; ValueError naming the file and key for bad content.
    batch: the configuration of a batch's clips, without a ``motion`` key."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"source config not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error)
        raise ValueError(f"source config {path}: invalid YAML{where}: {problem}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"source config {path}: cannot read: {error}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"source config {path}: the top level must be a mapping of keys to values")
    return source_config_from_dict(raw, base_dir=path.parent.resolve(), path=path, batch=batch)


def source_config_from_dict(
    raw: dict, base_dir: Path | None = None, path: Path | None = None, batch: bool = False, where: str | None = None
) -> SourceConfig:
    """A SourceConfig from a mapping (the YAML content); relative paths resolve against base_dir.
    batch: without ``motion`` (an error when it is there). where: how errors name the mapping
    (default: "source config PATH")."""
    where = where or (f"source config {path}" if path is not None else "source config")

    def fail(key: str, why: str) -> ValueError:
        return ValueError(f"{where}: key {key!r} {why}")

    def resolve(value: Any, key: str) -> Path:
        if not isinstance(value, (str, Path)) or not str(value):
            raise fail(key, f"must be a path, got {value!r}")
        resolved = Path(value).expanduser()
        if not resolved.is_absolute() and base_dir is not None:
            resolved = base_dir / resolved
        return resolved

    for key in ("type",) if batch else ("type", "motion"):
        if raw.get(key) is None:
            raise fail(key, "is required")
    if batch and raw.get("motion") is not None:
        raise fail("motion", "names one clip; a batch takes its clips from --input (leave the key out)")
    source_type = raw["type"]
    if not isinstance(source_type, str) or source_type not in registered_sources():
        raise fail("type", f"names no registered source type: {source_type!r}; known: {registered_sources()}")
    source = raw.get("source")
    if source is not None and not isinstance(source, str):
        raise fail("source", f"must be a profile source entry name, got {source!r}")
    framerate = raw.get("framerate")
    if framerate is not None:
        if isinstance(framerate, bool) or not isinstance(framerate, (int, float)) or not framerate > 0:
            raise fail("framerate", f"must be a number > 0, got {framerate!r}")
        framerate = float(framerate)
    terrain = raw.get("terrain")
    options = {}
    for key, value in raw.items():
        if key in RESERVED_KEYS or value is None:
            continue
        if not isinstance(key, str):
            raise ValueError(f"{where}: option names must be strings, got {key!r}")
        if isinstance(value, str) and (key in PATH_OPTIONS or key.endswith(PATH_SUFFIXES)):
            value = str(resolve(value, key))
        options[key] = value
    return SourceConfig(
        type=source_type,
        motion=None if batch else resolve(raw["motion"], "motion"),
        options=options,
        source=source,
        framerate=framerate,
        terrain=None if terrain is None else resolve(terrain, "terrain"),
        path=None if path is None else Path(path),
    )
