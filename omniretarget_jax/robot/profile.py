"""Robot profiles: one JSON file per robot, loaded into one typed RobotProfile.

Two schemas are accepted on disk; in memory there is one type, RobotProfile, validated once
by load_robot_config.

Flat::

    {"name": "unitree_g1",
     "urdf_path": "pkg://some_package/path/robot.xml",     # or a path; required
     "joint_mapping": {"Pelvis": "pelvis", ...},          # source target -> robot body; required
     "robot_height": null,                                # metres, null = detect from the model
     "source_target_names": ["Pelvis", ...],              # alias: "smplx_joint_names"
     "height_estimation": {"head": "Head", "feet": ["L_Foot", "R_Foot"], "head_top_offset": 0.12},
     "base_orientation": {"pelvis": "Pelvis", "left_hip": "L_Hip", "right_hip": "R_Hip",
                          "spine": "Spine3"},
     "link_offset_config": {"left_ankle_roll_link": [0.05, 0.0, -0.03]},
     "retargeting": {"penetration_resolver": "hard_constraint", ...},
     "joint_velocity_limits": {"left_knee_joint": 20.0, ...},   # rad/s, or one number
     "joint_acceleration_limits": 500.0,                        # rad/s^2, or {joint: number}
     "quality_thresholds": {"max_penetration_duration": 0.05, ...}}   # metrics/thresholds.py

Nested::

    {"robot": {"name": ..., "urdf_path" (or "model_path"): ..., "robot_height": ...,
               "link_offset_config": {...}},
     "retargeting": {"solver": {...}, ...},
     "active_source": "smplx",
     "source": [{"name": "smplx", "type": "smplx", "joint_mapping": {...},
                 "source_target_names": [...], "height_estimation": {...},
                 "base_orientation": {...}}, ...]}

In the nested schema the robot keys (name, urdf_path/model_path, robot_height,
link_offset_config, joint_velocity_limits, joint_acceleration_limits, quality_thresholds) are
looked up in the robot block, then at the top level; the source keys
(joint_mapping, source_target_names, height_estimation, base_orientation) in the selected
source entry, then the robot block, then the top level. The source entry is picked by the
``source`` argument (matching an entry's name or type), else by ``active_source``, else the
first entry. ``retargeting.solver``
keys are merged flat into ``retargeting`` (a solver key wins over a same-named outer key).

Every key is checked: one no level of the schema knows is a ValueError naming the profile file,
the block, the key and the closest known key. ``notes`` and ``make_profile_report`` hold free
text and are not read.

Model path values: ``pkg://<python package>/<path inside it>``, an absolute path, or a path
relative to the profile file's folder.

link_offset_config: ``{"<robot body name>": [dx, dy, dz]}``, the offset (metres) of the mapped
point from the body's origin, in the body's frame. One offset per body, so two source targets
mapped to one body share its point, unless a source key target_offsets
``{"<source target>": [dx, dy, dz]}`` gives a target its own offset in its body's frame (G1's
``mocap`` entry: the toe targets on the ankle_roll_link, ahead of the ankle's point).

load_robot_config returns a RobotProfile (its fields are described there). A profile is
changed with dataclasses.replace (with_retargeting for retargeting settings, which checks their
keys) and written back in the flat schema by RobotProfile.to_json_dict.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import importlib.util
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..keys import check_known_keys
from ..settings import FOOT_STABILIZATION_KEYS, RETARGETING_KEYS, QualityThresholds, RetargetingSettings

PKG_SCHEME = "pkg://"
ROBOT_KEYS = (
    "name", "urdf_path", "model_path", "robot_height", "link_offset_config",
    "joint_velocity_limits", "joint_acceleration_limits", "quality_thresholds",
)  # fmt: skip
SOURCE_KEYS = (
    "joint_mapping", "source_target_names", "smplx_joint_names", "height_estimation", "base_orientation",
    "target_offsets",
)  # fmt: skip
NOTE_KEYS = ("notes", "make_profile_report")  # free text, not read
NESTED_KEYS = ("robot", "retargeting", "active_source", "source")
HEIGHT_ESTIMATION_KEYS = ("head", "feet", "head_top_offset")
BASE_ORIENTATION_KEYS = ("pelvis", "left_hip", "right_hip", "spine")


@dataclass(frozen=True)
class RobotProfile:
    """One robot profile, validated (load_robot_config makes it; change it with
    dataclasses.replace or with_retargeting, not in place).

    name: the robot's name. urdf_path: the absolute path of its URDF or MJCF (an existing
    file). joint_mapping: source target name -> robot body name. robot_height: metres, None to
    detect it from the model. source_target_names: the source's target names in order, None
    when the profile lists none. height_estimation: {"head", "feet", "head_top_offset"} or None.
    base_orientation: {"pelvis", "left_hip", "right_hip", "spine"} source names, or None.
    link_offset_config: {body: [dx, dy, dz]} or None. target_offsets: {source target: [dx, dy,
    dz]} or None. joint_velocity_limits, joint_acceleration_limits: rad/s and rad/s^2, one
    number or {joint: number}, or None. quality_thresholds: metrics.thresholds.QualityThresholds
    keys, or None. retargeting: the settings.RetargetingSettings of the profile's flat
    retargeting block (the nested schema's retargeting.solver merged in), each key in the
    stage that reads it. profile_path: the profile file it was read from. robot_model: the
    user's model file that replaced the profile's (then also urdf_path), or None.
    """

    name: str
    urdf_path: str
    joint_mapping: dict[str, str]
    robot_height: float | None = None
    source_target_names: tuple[str, ...] | None = None
    height_estimation: dict | None = None
    base_orientation: dict | None = None
    link_offset_config: dict[str, list[float]] | None = None
    target_offsets: dict[str, list[float]] | None = None
    joint_velocity_limits: float | dict[str, float] | None = None
    joint_acceleration_limits: float | dict[str, float] | None = None
    quality_thresholds: dict | None = None
    retargeting: RetargetingSettings = field(default_factory=RetargetingSettings)
    profile_path: str | None = None
    robot_model: str | None = None

    def to_json_dict(self) -> dict:
        """The profile in the flat schema, JSON-ready (load_robot_config reads it back to an
        equal profile, with that file's profile_path): every field but profile_path and
        robot_model, those that are None left out; retargeting as its flat block
        (RetargetingSettings.to_flat_dict: every setting)."""
        raw = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        raw = {k: v for k, v in raw.items() if v is not None and k not in ("profile_path", "robot_model")}
        raw["retargeting"] = self.retargeting.to_flat_dict()
        if "source_target_names" in raw:
            raw["source_target_names"] = list(raw["source_target_names"])
        return copy.deepcopy(raw)


def with_retargeting(profile: RobotProfile, **settings: Any) -> RobotProfile:
    """A new profile whose retargeting settings are the profile's with `settings` (flat keys of
    the retargeting block, e.g. penetration_resolver="none", the CLI's --penetration-resolver)
    replaced, each in its stage (RetargetingSettings.replace_flat). ValueError naming each
    unknown key and the closest known key, as for the profile file's keys, or a value of the
    wrong type."""
    where = f"retargeting settings for robot profile {profile.profile_path}"
    return dataclasses.replace(profile, retargeting=profile.retargeting.replace_flat(settings, where))


def default_profile_path() -> Path:
    """The shipped Unitree G1 profile."""
    return shipped_profiles()["unitree_g1"]


def shipped_profiles() -> dict[str, Path]:
    """{name: path} of the shipped profiles, robot_models/<name>/<name>.json."""
    root = Path(str(importlib.resources.files("robot_models")))
    return {path.stem: path for path in sorted(root.glob("*/*.json")) if path.stem == path.parent.name}


def robot_config_help(default: str = "the shipped Unitree G1 profile") -> str:
    """The --robot-config flag's help: a profile file or a shipped profile's name."""
    return f"Robot profile JSON, or a shipped profile's name ({', '.join(shipped_profiles())}); None: {default}."


def resolve_profile_path(value: str | Path | None) -> Path:
    """The absolute profile file of a --robot-config value: None gives the shipped G1 profile; an
    existing file is itself; else a shipped profile's name (unitree_h1) is its file.
    FileNotFoundError naming the value and the shipped names when it is none of these."""
    if value is None:
        return default_profile_path()
    path = Path(value).expanduser().resolve()
    if path.is_file():
        return path
    shipped = shipped_profiles()
    if str(value) in shipped:
        return shipped[str(value)]
    raise FileNotFoundError(
        f"robot profile not found: {path} (neither a file nor a shipped profile's name: {list(shipped)})"
    )


def resolve_model_path(value: str, base_dir: Path) -> Path:
    """Absolute path of a model-path value (``pkg://package/rel``, absolute, or base_dir-relative).

    Raises FileNotFoundError when the package or the file does not exist.
    """
    if value.startswith(PKG_SCHEME):
        package, _, rel = value[len(PKG_SCHEME) :].partition("/")
        try:
            spec = importlib.util.find_spec(package)
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.submodule_search_locations:
            raise FileNotFoundError(f"{value!r}: no installed Python package named {package!r}")
        root = Path(list(spec.submodule_search_locations)[0])
        path = root / rel
    else:
        path = Path(value).expanduser()
        if not path.is_absolute():
            path = Path(base_dir) / path
    path = path.resolve()
    if not path.exists():
        raise FileNotFoundError(f"{value!r} resolves to {path}, which does not exist")
    return path


def load_robot_config(
    path: str | Path | None = None, source: str | None = None, robot_model: str | Path | None = None
) -> RobotProfile:
    """Load a flat or nested robot profile (JSON) and return it as a RobotProfile.

    path: the profile file or a shipped profile's name (unitree_h1; default: the shipped G1
    profile). source: the nested-schema source
    entry to use (name or type); ignored by flat profiles, which have one mapping.
    robot_model: a URDF or MJCF of the same robot to load instead of the profile's model file
    (a path or ``pkg://``); the profile's mapping and settings are kept, urdf_path becomes this
    file and robot_model records it. Every body the profile names must exist in it.
    Raises FileNotFoundError for a missing profile or model file, ValueError (naming the
    profile file and the key) for invalid JSON or content, or for bodies robot_model lacks.
    """
    path = resolve_profile_path(path)
    text = path.read_text()
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(
            f"robot profile {path}: invalid JSON at line {err.lineno}, column {err.colno}: "
            f"{err.msg}"
        ) from err
    if not isinstance(raw, dict):
        raise ValueError(f"robot profile {path}: the top level must be a JSON object")

    check_profile_keys(raw, path)
    if isinstance(raw.get("robot"), dict):
        entry = _select_source(raw, path, source)
        robot_layers, source_layers = [raw["robot"], raw], [entry, raw["robot"], raw]
    else:
        robot_layers = source_layers = [raw]
    retargeting = raw.get("retargeting") or {}

    def get(*keys: str, layers: list[dict] = robot_layers) -> Any:
        for layer in layers:
            for key in keys:
                if layer.get(key) is not None:
                    return layer[key]
        return None

    def fail(key: str, why: str) -> ValueError:
        return ValueError(f"robot profile {path}: key {key!r} {why}")

    model_value = get("urdf_path", "model_path")
    if model_value is None and robot_model is None:
        raise fail("urdf_path", "is required")
    if robot_model is not None:
        try:
            model_path = resolve_model_path(str(robot_model), Path.cwd())
        except FileNotFoundError as err:
            raise FileNotFoundError(f"robot_model {err}") from err
    elif not isinstance(model_value, str):
        raise fail("urdf_path", "must be a string")
    else:
        try:
            model_path = resolve_model_path(model_value, path.parent)
        except FileNotFoundError as err:
            raise FileNotFoundError(f"robot profile {path}: urdf_path {err}") from err

    mapping = get("joint_mapping", layers=source_layers)
    if mapping is None:
        raise fail("joint_mapping", "is required")
    if not _is_str_dict(mapping) or not mapping:
        raise fail("joint_mapping", "must be a non-empty object of source name -> body name")

    name = get("name")
    if name is None:
        name = path.stem
    if not isinstance(name, str):
        raise fail("name", "must be a string")

    height = get("robot_height")
    if height is not None:
        if isinstance(height, bool) or not isinstance(height, (int, float)) or height <= 0:
            raise fail("robot_height", "must be a positive number or null")
        height = float(height)

    names = get("source_target_names", "smplx_joint_names", layers=source_layers)
    if names is not None:
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise fail("source_target_names", "must be a list of strings")
        unknown = [k for k in mapping if k not in names]
        if unknown:
            raise fail("joint_mapping", f"names targets not in source_target_names: {unknown}")

    optional = {}
    for key in ("height_estimation", "base_orientation", "link_offset_config"):
        value = get(key, layers=robot_layers if key == "link_offset_config" else source_layers)
        if value is not None and not isinstance(value, dict):
            raise fail(key, "must be an object")
        optional[key] = value
    offsets = optional["link_offset_config"]
    if offsets is not None:
        for body, offset in offsets.items():
            if not _is_vec3(offset):
                raise fail("link_offset_config", f"entry {body!r} must be a list of 3 numbers")
        optional["link_offset_config"] = {b: [float(x) for x in o] for b, o in offsets.items()}

    targets = get("target_offsets", layers=source_layers)
    if targets is not None:
        if not isinstance(targets, dict):
            raise fail("target_offsets", "must be an object")
        for target, offset in targets.items():
            if target not in mapping:
                raise fail("target_offsets", f"names {target!r}, which joint_mapping does not map")
            if not _is_vec3(offset):
                raise fail("target_offsets", f"entry {target!r} must be a list of 3 numbers")
        targets = {t: [float(x) for x in o] for t, o in targets.items()}
    optional["target_offsets"] = targets

    for key in ("joint_velocity_limits", "joint_acceleration_limits"):
        value = get(key)
        if value is not None and not _is_limits(value):
            raise fail(key, "must be a positive number or an object of joint name -> positive number")
        optional[key] = value
    thresholds = get("quality_thresholds")
    if thresholds is not None:
        if not isinstance(thresholds, dict):
            raise fail("quality_thresholds", "must be an object")
        try:
            QualityThresholds.from_dict(thresholds)
        except ValueError as err:
            raise fail("quality_thresholds", f"is invalid: {err}") from None
    optional["quality_thresholds"] = thresholds

    if not isinstance(retargeting, dict):
        raise fail("retargeting", "must be an object")
    solver = retargeting.get("solver", {})
    if not isinstance(solver, dict):
        raise fail("retargeting.solver", "must be an object")
    flat_retargeting = {k: v for k, v in retargeting.items() if k != "solver"}
    flat_retargeting.update(solver)
    settings = RetargetingSettings.from_flat(flat_retargeting, f"robot profile {path}, retargeting")

    profile = RobotProfile(
        name=name,
        urdf_path=str(model_path),
        joint_mapping=dict(mapping),
        robot_height=height,
        source_target_names=tuple(names) if names is not None else None,
        **optional,
        retargeting=settings,
        profile_path=str(path),
        robot_model=str(model_path) if robot_model is not None else None,
    )
    if robot_model is not None:
        check_profile_bodies(profile)
    return profile


def check_profile_bodies(profile: RobotProfile) -> None:
    """Raise ValueError listing the bodies a profile names (joint_mapping values,
    link_offset_config keys, retargeting foot_bodies) that its model file lacks."""
    from difflib import get_close_matches

    from .model import body_names, load_robot_model

    bodies = set(body_names(load_robot_model(profile.urdf_path)))
    uses = [(body, f"joint_mapping[{target!r}]") for target, body in profile.joint_mapping.items()]
    uses += [(body, "link_offset_config") for body in profile.link_offset_config or {}]
    uses += [(body, "retargeting.foot_bodies") for body in profile.retargeting.scene.foot_bodies or ()]
    missing = {}
    for body, where in uses:
        if body not in bodies:
            missing.setdefault(body, []).append(where)
    if missing:
        lines = []
        for body, wheres in missing.items():
            close = get_close_matches(body, sorted(bodies), n=1)
            lines.append(f"{body!r} (in {', '.join(wheres)}" + (f"; closest: {close[0]!r})" if close else ")"))
        raise ValueError(
            f"robot model {profile.urdf_path} lacks {len(missing)} body name(s) that robot profile "
            f"{profile.profile_path} uses: " + "; ".join(lines)
        )


def check_profile_keys(raw: dict, path: Path) -> None:
    """Raise ValueError (naming the profile file, the block, the key and the closest known key)
    for a key no schema level knows: top level, robot block, source entries, height_estimation,
    base_orientation, retargeting (and its solver and foot_stabilization blocks)."""
    def check(block: Any, known: tuple | set, level: str) -> None:
        if isinstance(block, dict):
            check_known_keys(block, known, f"robot profile {path}, {level}")

    def check_source_keys(block: dict, level: str) -> None:
        check(block.get("height_estimation"), HEIGHT_ESTIMATION_KEYS, f"{level}height_estimation")
        check(block.get("base_orientation"), BASE_ORIENTATION_KEYS, f"{level}base_orientation")

    own = ROBOT_KEYS + SOURCE_KEYS + NOTE_KEYS + ("retargeting",)
    if isinstance(raw.get("robot"), dict):
        check(raw, own + NESTED_KEYS, "top level")
        check(raw["robot"], ROBOT_KEYS + SOURCE_KEYS + NOTE_KEYS, "robot")
        check_source_keys(raw["robot"], "robot.")
        entries = raw.get("source")
        for i, entry in enumerate([entries] if isinstance(entries, dict) else entries or []):
            if isinstance(entry, dict):
                check(entry, ("name", "type") + SOURCE_KEYS + NOTE_KEYS, f"source[{i}]")
                check_source_keys(entry, f"source[{i}].")
    else:
        check(raw, own, "top level")
    check_source_keys(raw, "")
    retargeting = raw.get("retargeting")
    check(retargeting, RETARGETING_KEYS | {"solver"}, "retargeting")
    if isinstance(retargeting, dict):
        check(retargeting.get("solver"), RETARGETING_KEYS, "retargeting.solver")
        for block in (retargeting, retargeting.get("solver")):
            if isinstance(block, dict):
                check(block.get("foot_stabilization"), FOOT_STABILIZATION_KEYS, "retargeting.foot_stabilization")


def _select_source(raw: dict, path: Path, source: str | None) -> dict:
    """The nested profile's source entry: by ``source``, else ``active_source``, else the first."""
    entries = raw.get("source", [])
    if isinstance(entries, dict):
        entries = [entries]
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ValueError(f"robot profile {path}: key 'source' must be a list of objects")
    wanted = source if source is not None else raw.get("active_source")
    if wanted is None:
        return entries[0] if entries else {}
    for entry in entries:
        if wanted in (entry.get("name"), entry.get("type")):
            return entry
    available = [e.get("name", e.get("type")) for e in entries]
    key = "source" if source is not None else "active_source"
    raise ValueError(
        f"robot profile {path}: {key} {wanted!r} matches no source entry; available: {available}"
    )


def _is_str_dict(value: Any) -> bool:
    return isinstance(value, dict) and all(
        isinstance(k, str) and isinstance(v, str) for k, v in value.items()
    )


def _is_limits(value: Any) -> bool:
    def positive(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0

    if isinstance(value, dict):
        return all(isinstance(k, str) and positive(v) for k, v in value.items())
    return positive(value)


def _is_vec3(value: Any) -> bool:
    return (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
    )
