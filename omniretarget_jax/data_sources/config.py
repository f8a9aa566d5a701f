"""YAML source configurations: which adapter reads which motion file, with which options.

    type: joint_positions          # a registered adapter (required)
    motion: clip.npy               # the motion file (required)
    source: mocap                  # robot-profile source entry for the joint mapping (optional)
    framerate: 120                 # the clip's frame rate, overriding the file's (optional)
    terrain: boxes.obj             # terrain mesh (optional; flat ground when absent)
    joint_mapping:                 # source target -> robot body, over the profile entry's (optional)
      pelvis_joint: pelvis
      LeftHand: null               #   null removes the profile's entry for that target
    height_estimation: {head: head_joint, feet: [l_toe, r_toe]}   # over the entry's (optional)
    base_orientation: {pelvis: pelvis_joint}                      # over the entry's (optional)
    names_file: meta.json          # every other key is an option of the adapter
    units: m

A batch's source config (load_source_config(path, batch=True)) has every key but ``motion``:
the batch takes its clips from its input folder (SourceConfig.with_motion).

joint_mapping, height_estimation and base_orientation adapt the robot profile's source entry to
the clip's skeleton, so a file with other joint names needs no copied profile
(SourceConfig.apply_to_profile): a joint_mapping entry replaces the profile's entries of the same
source target and of the same robot body; height_estimation and base_orientation keys replace
the profile's same keys.

Relative paths (motion, terrain, and the options model_directory, names_file or any option
named *_file, *_dir, *_directory, *_path) resolve against the YAML file's folder. Options whose
value is null are left out, so the adapter's default applies. ``framerate`` replaces the
loaded clip's frame rate (SourceConfig.load(), and the CLI).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from ..motion import MotionData
from .base import DataSource
from .registry import create_data_source, registered_sources

if TYPE_CHECKING:
    from ..robot.profile import RobotProfile

SOURCE_ENTRY_KEYS = ("joint_mapping", "height_estimation", "base_orientation")
RESERVED_KEYS = ("type", "motion", "source", "framerate", "terrain", *SOURCE_ENTRY_KEYS)
HEIGHT_KEYS = ("head", "feet", "head_top_offset")
BASE_KEYS = ("pelvis", "left_hip", "right_hip", "spine")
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
    joint_mapping ({source target: robot body or None}), height_estimation, base_orientation:
    changes to the profile's source entry (apply_to_profile), or None.
    """

    type: str
    motion: Path | None
    options: dict = field(default_factory=dict)
    source: str | None = None
    framerate: float | None = None
    terrain: Path | None = None
    path: Path | None = None
    joint_mapping: dict | None = None
    height_estimation: dict | None = None
    base_orientation: dict | None = None

    def apply_to_profile(self, profile: RobotProfile, target_names, body_names) -> RobotProfile:
        """A new RobotProfile (dataclasses.replace of profile) with this config's joint_mapping,
        height_estimation and base_orientation applied. target_names: the clip's targets;
        body_names: the robot model's bodies. ValueError naming the YAML file and key for a
        source target the clip lacks, a robot body the model lacks, or a null entry that
        removes nothing."""
        where = f"source config {self.path}" if self.path is not None else "source config"
        known, bodies = set(target_names), set(body_names)

        def check(key: str, names) -> None:
            missing = [n for n in names if n not in known]
            if missing:
                raise ValueError(
                    f"{where}: key {key!r} names source targets the clip lacks: {missing};"
                    f" the clip's targets: {list(target_names)}"
                )

        changed = {}
        if self.joint_mapping is not None:
            given = {t: b for t, b in self.joint_mapping.items() if b is not None}
            check("joint_mapping", given)
            unknown = [b for b in given.values() if b not in bodies]
            if unknown:
                raise ValueError(f"{where}: key 'joint_mapping' names robot bodies the robot model lacks: {unknown}")
            old = profile.joint_mapping
            removed = [t for t, b in self.joint_mapping.items() if b is None and t not in old]
            if removed:
                raise ValueError(
                    f"{where}: key 'joint_mapping' removes {removed}, which the profile's mapping"
                    f" does not have; it maps {sorted(old)}"
                )
            kept = {t: b for t, b in old.items() if t not in self.joint_mapping and b not in given.values()}
            changed["joint_mapping"] = {**kept, **given}
            if not changed["joint_mapping"]:
                raise ValueError(f"{where}: key 'joint_mapping' removes every entry of the profile's mapping")
        for key in ("height_estimation", "base_orientation"):
            changes = getattr(self, key)
            if changes is not None:
                names = [v for k, v in changes.items() if k in ("head", *BASE_KEYS)]
                check(key, names + list(changes.get("feet", [])))
                changed[key] = {**(getattr(profile, key) or {}), **changes}
        return dataclasses.replace(profile, **changed)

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
        for key, value in (("source", self.source), ("framerate", self.framerate)) + tuple(
            (key, getattr(self, key)) for key in SOURCE_ENTRY_KEYS
        ):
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
    joint_mapping = raw.get("joint_mapping")
    if joint_mapping is not None and not (
        isinstance(joint_mapping, dict) and joint_mapping
        and all(isinstance(t, str) and (b is None or isinstance(b, str)) for t, b in joint_mapping.items())
    ):
        raise fail("joint_mapping", f"must be a non-empty mapping of source target -> robot body (or null), got {joint_mapping!r}")
    height = raw.get("height_estimation")
    if height is not None:
        _check_keys(height, HEIGHT_KEYS, "height_estimation", fail)
        if "head" in height and not isinstance(height["head"], str):
            raise fail("height_estimation", f"head must be a source target name, got {height['head']!r}")
        feet = height.get("feet", [""])
        if not isinstance(feet, list) or not feet or not all(isinstance(f, str) for f in feet):
            raise fail("height_estimation", f"feet must be a list of source target names, got {feet!r}")
        offset = height.get("head_top_offset", 0.0)
        if isinstance(offset, bool) or not isinstance(offset, (int, float)):
            raise fail("height_estimation", f"head_top_offset must be a number (metres), got {offset!r}")
    base = raw.get("base_orientation")
    if base is not None:
        _check_keys(base, BASE_KEYS, "base_orientation", fail)
        bad = {k: v for k, v in base.items() if not isinstance(v, str)}
        if bad:
            raise fail("base_orientation", f"values must be source target names, got {bad}")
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
        joint_mapping=None if joint_mapping is None else dict(joint_mapping),
        height_estimation=None if height is None else dict(height),
        base_orientation=None if base is None else dict(base),
    )


def _check_keys(value: Any, known: tuple[str, ...], key: str, fail) -> None:
    """ValueError (via fail) unless value is a mapping with keys among known."""
    if not isinstance(value, dict):
        raise fail(key, f"must be a mapping with keys among {list(known)}, got {value!r}")
    unknown = sorted(str(k) for k in value if k not in known)
    if unknown:
        raise fail(key, f"has unknown keys {unknown}; known: {list(known)}")
