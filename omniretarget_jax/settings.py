"""The settings a robot profile carries, by the stage that reads them: the source's height
estimation (DEFAULT_HEIGHT_ESTIMATION); the retargeting settings (RetargetingSettings: the
host preparation's PreparationSettings, the device solve's SolveSettings, the robot model and
scene grids' SceneSettings, and the xyz_nudge post-process's FootStabilization), read from the
profile's one flat ``retargeting`` block; and the quality gate (QualityThresholds: a threshold
max_<figure> rejects a clip whose QualityReport figure is above it, min_<figure> one below it;
null switches it off). Plain dataclasses with no dependency on the stages, so that the profile
(robot/profile.py) validates them at load and every stage reads its own.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Mapping

from .keys import check_known_keys


# The profile's height_estimation block where it leaves keys out: the source's head and feet
# (toes) and the head top's height above the head joint (m) (motion.estimate_source_height).
DEFAULT_HEIGHT_ESTIMATION = {"head": "Head", "feet": ["L_Foot", "R_Foot"], "head_top_offset": 0.12}


class Resolver(StrEnum):
    """How the robot is kept out of the scene (SolveSettings.penetration_resolver)."""

    HARD_CONSTRAINT = "hard_constraint"
    XYZ_NUDGE = "xyz_nudge"
    NONE = "none"


ResolverName = Literal[tuple(r.value for r in Resolver)]  # a Resolver's value, for command-line flags


def check_field_types(settings: Any) -> None:
    """Raise ValueError naming the first field of a settings dataclass whose value is not of
    its annotated type: float accepts any real number, int an integer (bool neither), bool
    only a bool, dict[str, float] an object of names to numbers, tuple[str, ...] names, and a
    union any of its members."""
    hints = typing.get_type_hints(type(settings))
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if not _fits(value, hints[f.name]):
            raise ValueError(f"{f.name} must be {_describe(hints[f.name])}, got {value!r}")


def _fits(value: Any, hint: Any) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, arg) for arg in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if origin is dict:
        return isinstance(value, dict) and all(_fits(k, args[0]) and _fits(v, args[1]) for k, v in value.items())
    if origin is tuple:
        return isinstance(value, tuple) and all(_fits(v, args[0]) for v in value)
    return isinstance(value, hint)


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(arg) for arg in args)
    if origin is dict:
        return f"an object of {_describe(args[0])} -> {_describe(args[1])}"
    if origin is tuple:
        return f"a list of {_describe(args[0])}"
    return {type(None): "null", bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


@dataclass(frozen=True)
class PreparationSettings:
    """What the host preparation of a clip reads (prepare.prepare_clip); defaults are those of
    the OmniRetarget reference code but where said.

    framerate: the solver's rate (frames/s); every clip is resampled to it, and results are
    at it.
    stance_speed: a source toe whose horizontal speed is at most this (m/s) is in stance
    (0.3: 1 cm per frame at 30 frames/s, the OmniRetarget evaluation's contact); it decides the
    grounding's stance feet and ClipProblem.stance (foot sticking).
    laplacian_weight: w_i of every interaction-mesh vertex, in the Laplacian energy matrices
    the preparation builds (mesh.clip_laplacian_sqrt).
    ground_grid_size, ground_grid_margin: flat ground's scene points of the interaction mesh,
    a size x size grid at z = 0 over the keypoints' xy box grown by margin (m) (mesh.
    ground_grid; reference: 15).
    topology_interval: frames per topology block: the middle frame of each block is
    tetrahedralised and its Laplacian serves the block (1: every frame, as the reference).
    terrain_sample_points: scene points of the interaction mesh on a terrain mesh (reference:
    100), seeded area-weighted samples within terrain_sample_radius (m, horizontal) of a
    frame's keypoints (scene/samples.py); flat ground uses the ground grid instead.
    """

    framerate: float = 30.0
    stance_speed: float = 0.3
    laplacian_weight: float = 10.0
    ground_grid_size: int = 6
    ground_grid_margin: float = 0.3
    topology_interval: int = 16
    terrain_sample_points: int = 100
    terrain_sample_radius: float = 0.5

    def __post_init__(self):
        check_field_types(self)


@dataclass(frozen=True)
class SolveSettings:
    """What the device solve reads (solve.problem.solver_params turns them into the traced
    SolverParams); defaults are those of the OmniRetarget reference code but where said.

    smoothness_weight: w_s in w_s |q - q_prev|^2; orientation_weight: w_o of the base
    orientation toward the source's estimate. joint_prior_weights maps joint names to prior
    weights toward the default pose (names absent from the robot are ignored);
    untracked_joint_prior_weight (finite, >= 0) is the prior weight of every joint that moves
    no mapped point at the default pose (robot.mapping.untracked_joints: nothing else holds
    them, so without it they drift to their limits), the larger of the two where a joint has
    both.
    iterations, first_frame_iterations: Gauss-Newton iterations per frame and on the first
    frame; max_step: bound on |dq| per iteration; damping: smallest Levenberg-Marquardt damping.
    penetration_resolver: "hard_constraint" (the default: non-penetration, foot sticking and
    self-collision constraints in the solve, through an augmented Lagrangian), "none" (the
    interaction-mesh objective and joint limits only; about 3x faster) or "xyz_nudge" (the
    solve of "none", then the base-translation post-process of post.py, FootStabilization).
    penetration_tolerance: metres a sphere may reach into the terrain in the solver's SDF; the
    default -0.002 keeps 2 mm of clearance, which absorbs the grid's over-estimate of the
    distance at convex edges (climbing seq_1: 5.3 mm deep at a box edge with 0).
    object_penetration_tolerance: how deep (m) a collision sphere may press into a clip's
    moving object (a grip squeezes it a little; the hands keep closer to the source's grip).
    sticking_tolerance, sticking_contact_distance: a stance foot's sole probes keep their x, y
    within sticking_tolerance (m) of the frame before's: its toe probes always, the others while
    they are within sticking_contact_distance (m) of the scene (a lifting heel is let go).
    self_collision_tolerance: metres two spheres of non-adjacent bodies may overlap.
    self_collision, foot_sticking: switch those constraint families on within
    "hard_constraint". constraint_penalty: rho of the augmented Lagrangian.
    multiplier_interval: the multipliers are updated every this many iterations within a
    frame, and after its last iteration.
    """

    smoothness_weight: float = 0.2
    orientation_weight: float = 1.0
    joint_prior_weights: dict[str, float] = field(
        default_factory=lambda: {"waist_yaw_joint": 0.2, "waist_roll_joint": 0.2}
    )
    untracked_joint_prior_weight: float = 0.1
    iterations: int = 6
    first_frame_iterations: int = 50
    max_step: float = 0.2
    damping: float = 1e-2
    penetration_resolver: Resolver = Resolver.HARD_CONSTRAINT
    penetration_tolerance: float = -0.002
    object_penetration_tolerance: float = 0.005
    sticking_tolerance: float = 0.001
    sticking_contact_distance: float = 0.01
    self_collision_tolerance: float = 0.005
    self_collision: bool = True
    foot_sticking: bool = True
    constraint_penalty: float = 1000.0
    multiplier_interval: int = 3

    def __post_init__(self):
        try:
            resolver = Resolver(self.penetration_resolver)
        except ValueError:
            choices = ", ".join(r.value for r in Resolver)
            raise ValueError(f"penetration_resolver must be one of {choices}, got {self.penetration_resolver!r}") from None
        object.__setattr__(self, "penetration_resolver", resolver)
        check_field_types(self)
        weight = self.untracked_joint_prior_weight
        if not math.isfinite(weight) or weight < 0.0:
            raise ValueError(f"untracked_joint_prior_weight must be finite and >= 0, got {weight}")


@dataclass(frozen=True)
class SceneSettings:
    """What builds the robot model, its contact model and the scene's SDF grids (the
    retargeter's set-up, and the object grid of a clip's preparation).

    terrain_grid_spacing, terrain_grid_max_nodes: the terrain's SDF grid (scene.terrain.
    terrain_grid): node spacing (m) of the unscaled terrain, coarsened so that the grid has at
    most this many nodes. object_grid_nodes: nodes per axis of a moving object's SDF grid
    (scene.objects.object_grid), used by the robot-object non-penetration constraint of
    "hard_constraint". replace_cylinders_with_capsules: every cylinder geom of the robot model
    becomes a capsule (robot.model.load_robot_model). foot_bodies: the (left, right) foot body
    names of the contact model, None to find them (robot.contact.foot_bodies).
    collision_detection_threshold: the reference profiles' candidate margin (m) of their convex
    programs; this solver has none, so it is accepted and unused.
    """

    terrain_grid_spacing: float = 0.01
    terrain_grid_max_nodes: int = 8_000_000
    object_grid_nodes: int = 48
    replace_cylinders_with_capsules: bool = False
    foot_bodies: tuple[str, ...] | None = None
    collision_detection_threshold: float | None = None

    def __post_init__(self):
        if isinstance(self.foot_bodies, list):
            object.__setattr__(self, "foot_bodies", tuple(self.foot_bodies))
        check_field_types(self)


@dataclass(frozen=True)
class FootStabilization:
    """Settings of the xyz_nudge post-process (profile block retargeting.foot_stabilization).

    enabled: run it at all; clearance: sole probes' lowest signed distance after the lift (m);
    contact_clearance: a foot this close to the terrain (m) may be in stance; vertical_speed:
    largest vertical speed of a stance foot (m/s); min_stance_frames: shortest stance run;
    smoothing_window: frames of the moving windows (odd; an even value w acts as w + 1);
    max_correction: largest lift and largest xy shift of the base (m); lift_iterations:
    fixed-point steps of the lift on a terrain grid.
    """

    enabled: bool = True
    clearance: float = 0.01
    contact_clearance: float = 0.04
    vertical_speed: float = 0.18
    min_stance_frames: int = 3
    smoothing_window: int = 5
    max_correction: float = 0.08
    lift_iterations: int = 10

    def __post_init__(self):
        check_field_types(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None, where: str = "foot_stabilization") -> FootStabilization:
        """Settings from a profile block (None: the defaults); an unknown key or a value of the
        wrong type raises ValueError naming where and the key (and the closest known key)."""
        if values is not None and not isinstance(values, Mapping):
            raise ValueError(f"{where}: must be an object, got {values!r}")
        values = dict(values or {})
        check_known_keys(values, FOOT_STABILIZATION_KEYS, where, "settings")
        try:
            return cls(**values)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None


FOOT_STABILIZATION_KEYS = frozenset(f.name for f in dataclasses.fields(FootStabilization))


@dataclass(frozen=True)
class RetargetingSettings:
    """A profile's retargeting settings, one dataclass per stage that reads them: preparation
    (PreparationSettings, the host preparation), solve (SolveSettings, the device solve), scene
    (SceneSettings, the robot model, contact model and SDF grids) and foot_stabilization
    (FootStabilization, the xyz_nudge post-process).

    On disk they are one flat block, the profile's ``retargeting`` object: every stage's field
    names side by side (RETARGETING_KEYS) and the foot_stabilization object. from_flat sorts
    such a block into the stages, replace_flat changes some of its keys, to_flat_dict writes it
    back.
    """

    preparation: PreparationSettings = field(default_factory=PreparationSettings)
    solve: SolveSettings = field(default_factory=SolveSettings)
    scene: SceneSettings = field(default_factory=SceneSettings)
    foot_stabilization: FootStabilization = field(default_factory=FootStabilization)

    def __post_init__(self):
        check_field_types(self)

    @classmethod
    def from_flat(cls, values: Mapping[str, Any] | None, where: str = "retargeting") -> RetargetingSettings:
        """The settings of a flat retargeting block (None or {}: the defaults). ValueError for
        an unknown key (naming where, the key and the closest known key) or a value of the
        wrong type (naming where and the key)."""
        return cls().replace_flat(values, where)

    def replace_flat(self, values: Mapping[str, Any] | None, where: str = "retargeting") -> RetargetingSettings:
        """These settings with the flat keys of values replaced, each in its stage
        (dataclasses.replace); a foot_stabilization value (an object, or a FootStabilization)
        replaces the whole block. ValueError as for from_flat."""
        values = dict(values or {})
        check_known_keys(values, RETARGETING_KEYS, where, "settings")
        changes = {}
        for stage in STAGES:
            given = {key: value for key, value in values.items() if KEY_STAGES.get(key) == stage}
            if given:
                try:
                    changes[stage] = dataclasses.replace(getattr(self, stage), **given)
                except ValueError as err:
                    raise ValueError(f"{where}: {err}") from None
        if "foot_stabilization" in values:
            value = values["foot_stabilization"]
            if not isinstance(value, FootStabilization):
                value = FootStabilization.from_dict(value, f"{where}.foot_stabilization")
            changes["foot_stabilization"] = value
        return dataclasses.replace(self, **changes)

    def to_flat_dict(self) -> dict:
        """The flat retargeting block, JSON-ready (from_flat reads it back to equal settings):
        every stage's fields (Resolver as its name, tuples as lists; those that are None left
        out) and foot_stabilization as an object."""
        flat = {}
        for stage in STAGES:
            settings = getattr(self, stage)
            for f in dataclasses.fields(settings):
                value = getattr(settings, f.name)
                if isinstance(value, Resolver):
                    value = value.value
                elif isinstance(value, (tuple, dict)):
                    value = list(value) if isinstance(value, tuple) else dict(value)
                if value is not None:
                    flat[f.name] = value
        flat["foot_stabilization"] = dataclasses.asdict(self.foot_stabilization)
        return flat


# The stages of RetargetingSettings whose fields are flat keys of the retargeting block.
STAGES = {"preparation": PreparationSettings, "solve": SolveSettings, "scene": SceneSettings}
# Every flat key of the retargeting block -> the RetargetingSettings field holding it.
KEY_STAGES = {f.name: stage for stage, cls in STAGES.items() for f in dataclasses.fields(cls)}
# Every key of a profile's flat "retargeting" block.
RETARGETING_KEYS = frozenset(KEY_STAGES) | {"foot_stabilization"}


@dataclass(frozen=True)
class QualityThresholds:
    """Reject a clip when a figure passes its threshold (None: not checked)."""

    max_penetration_duration: float | None = 0.05
    max_penetration_max_depth_m: float | None = 0.05
    max_self_penetration_max_depth_m: float | None = 0.02
    max_foot_sliding_duration: float | None = 0.10
    min_contact_preservation: float | None = 0.80
    max_object_penetration_max_depth_m: float | None = 0.05
    min_object_contact_preservation: float | None = 0.80
    max_joint_limit_worst_violation_rad: float | None = 0.01
    max_joint_speed_peak_ratio: float | None = 1.0
    max_joint_acceleration_peak_ratio: float | None = 1.0
    max_tracking_error_max_m: float | None = 0.15

    @classmethod
    def from_dict(cls, values: Mapping | None) -> QualityThresholds:
        """Thresholds from a profile block; unknown keys and non-numbers raise ValueError."""
        values = dict(values or {})
        known = [f.name for f in dataclasses.fields(cls)]
        check_known_keys(values, known, "quality_thresholds", "keys")
        for key, value in values.items():
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise ValueError(f"quality_thresholds {key!r} must be a number or null, got {value!r}")
        return cls(**{k: None if v is None else float(v) for k, v in values.items()})

    def reasons(self, figures: Mapping) -> list[str]:
        """Why figures (name -> value) fail: one line per threshold passed ([] if none)."""
        out = []
        for f in dataclasses.fields(self):
            limit = getattr(self, f.name)
            bound, figure = f.name.split("_", 1)
            value = figures.get(figure)
            if limit is None or value is None:
                continue
            if (bound == "max" and value > limit) or (bound == "min" and value < limit):
                out.append(f"{figure} {value:.4g} {'>' if bound == 'max' else '<'} {limit:g}")
        return out
