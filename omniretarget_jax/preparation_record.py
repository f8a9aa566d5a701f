"""The preparation record: how a result's source clip was prepared, written beside the result
by `retarget` and `batch` so that `eval` prepares it again exactly.

    OUTPUT/<name>_retargeted_preparation.json:
    {"format": "omniretarget-jax preparation", "version": 1,
     "source": {"type": "joint_positions", "motion": "/abs/clip.npy", "source": "mocap",
                "framerate": 120.0, "terrain": "/abs/terrain.obj", ...adapter options},
     "terrain_scaling": true,
     "robot": {"config": null, "model": null, "penetration_resolver": null,
               "replace_cylinders_with_capsules": false},
     "scale": 0.7312, "ground_offset": -0.0121, "frames": 60, "framerate": 30.0}

source: the source config as it was used (source_config_from_dict reads it; the --framerate and
--terrain flags folded in). terrain_scaling: the terrain was scaled with the clip. robot: the
robot profile (its file, also for a shipped profile given by name) and model files (null: the
shipped G1 profile, the profile's model) and the contact
flags that overrode the profile. scale, ground_offset (PreparedClip), frames, framerate (the
result's): what the preparation gave, checked when it is made again.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .data_sources.config import SourceConfig, source_config_from_dict
from .robot.profile import resolve_profile_path
from .settings import Resolver

FORMAT = "omniretarget-jax preparation"
VERSION = 1


@dataclass(frozen=True)
class PreparationRecord:
    """One result's preparation (see the module docstring for the fields)."""

    source: SourceConfig
    terrain_scaling: bool
    robot_config: Path | None
    robot_model: Path | None
    penetration_resolver: str | None
    replace_cylinders_with_capsules: bool
    scale: float
    ground_offset: float
    frames: int
    framerate: float

    @classmethod
    def of(cls, prepared, source: SourceConfig, **settings) -> "PreparationRecord":
        """The record of a PreparedClip made from `source`; settings: terrain_scaling,
        robot_config, robot_model, penetration_resolver, replace_cylinders_with_capsules."""
        return cls(
            source=source,
            scale=float(prepared.scale),
            ground_offset=float(prepared.ground_offset),
            frames=int(prepared.problem.num_frames),
            framerate=float(prepared.motion.framerate),
            **settings,
        )

    def to_json(self) -> str:
        def path(value):
            return None if value is None else str(Path(value).absolute())

        return json.dumps(
            {
                "format": FORMAT,
                "version": VERSION,
                "source": self.source.to_dict(),
                "terrain_scaling": self.terrain_scaling,
                "robot": {
                    "config": None if self.robot_config is None else str(resolve_profile_path(self.robot_config)),
                    "model": path(self.robot_model),
                    "penetration_resolver": self.penetration_resolver,
                    "replace_cylinders_with_capsules": self.replace_cylinders_with_capsules,
                },
                "scale": self.scale,
                "ground_offset": self.ground_offset,
                "frames": self.frames,
                "framerate": self.framerate,
            },
            indent=2,
        ) + "\n"

    def check(self, prepared, where: str) -> None:
        """ValueError when a PreparedClip made again from this record differs from what the
        record says (the source file, robot profile or code changed since)."""
        found = {
            "scale": float(prepared.scale),
            "ground_offset": float(prepared.ground_offset),
            "frames": int(prepared.problem.num_frames),
            "framerate": float(prepared.motion.framerate),
        }
        for key, value in found.items():
            if not math.isclose(value, getattr(self, key), rel_tol=1e-9, abs_tol=1e-12):
                raise ValueError(
                    f"{where}: key {key!r} is {getattr(self, key)!r}, but the source prepared again gives "
                    f"{value!r}: the source file, the robot profile or the retargeter changed since the result was made"
                )


def record_path(stem: str | Path) -> Path:
    """The record of the outputs with stem OUTPUT/<name>_retargeted."""
    stem = Path(stem)
    return stem.with_name(stem.name + "_preparation.json")


def read_record(path: str | Path) -> PreparationRecord:
    """Read a record; ValueError naming the file and key for bad content or another version."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: invalid JSON: {error}") from None

    def fail(key: str, why: str) -> ValueError:
        return ValueError(f"{path}: key {key!r} {why}")

    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{path}: not a preparation record (key 'format' must be {FORMAT!r})")
    if raw.get("version") != VERSION:
        raise fail("version", f"is {raw.get('version')!r}; this version reads version {VERSION} only")

    def get(mapping: dict, key: str, kinds: tuple, name: str | None = None):
        if key not in mapping:
            raise fail(name or key, "is required")
        value = mapping[key]
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            raise fail(name or key, f"has the wrong type: {value!r}")
        return value

    source = get(raw, "source", (dict,))
    robot = get(raw, "robot", (dict,))
    resolver = get(robot, "penetration_resolver", (str, type(None)), "robot.penetration_resolver")
    if resolver is not None and resolver not in list(Resolver):
        raise fail("robot.penetration_resolver", f"must be one of {[r.value for r in Resolver]}, got {resolver!r}")
    config, model = (get(robot, k, (str, type(None)), f"robot.{k}") for k in ("config", "model"))
    frames = get(raw, "frames", (int,))
    framerate = float(get(raw, "framerate", (int, float)))
    if frames < 1 or not framerate > 0:
        raise fail("frames" if frames < 1 else "framerate", "must be > 0")
    return PreparationRecord(
        source=source_config_from_dict(source, where=f"{path}: key 'source'"),
        terrain_scaling=get(raw, "terrain_scaling", (bool,)),
        robot_config=None if config is None else Path(config),
        robot_model=None if model is None else Path(model),
        penetration_resolver=resolver,
        replace_cylinders_with_capsules=get(
            robot, "replace_cylinders_with_capsules", (bool,), "robot.replace_cylinders_with_capsules"
        ),
        scale=float(get(raw, "scale", (int, float))),
        ground_offset=float(get(raw, "ground_offset", (int, float))),
        frames=frames,
        framerate=framerate,
    )
