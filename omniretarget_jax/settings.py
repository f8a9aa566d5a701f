"""The settings a robot profile carries, by the stage that reads them: the source's height
estimation (DEFAULT_HEIGHT_ESTIMATION), the solve and its preparation (SolverConfig,
SCENE_KEYS), the xyz_nudge post-process (FootStabilization) and the quality gate
(QualityThresholds: a threshold max_<figure> rejects a clip whose QualityReport figure is
above it, min_<figure> one below it; null switches it off). Plain dataclasses with no
dependency on the stages, so that the profile (robot/profile.py) validates them at load and
every stage reads them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Mapping

from .keys import check_known_keys


# The profile's height_estimation block where it leaves keys out: the source's head and feet
# (toes) and the head top's height above the head joint (m) (motion.estimate_source_height).
DEFAULT_HEIGHT_ESTIMATION = {"head": "Head", "feet": ["L_Foot", "R_Foot"], "head_top_offset": 0.12}


class Resolver(StrEnum):
    """How the robot is kept out of the scene (SolverConfig.penetration_resolver)."""

    HARD_CONSTRAINT = "hard_constraint"
    XYZ_NUDGE = "xyz_nudge"
    NONE = "none"


ResolverName = Literal[tuple(r.value for r in Resolver)]  # a Resolver's value, for command-line flags


@dataclass(frozen=True)
class SolverConfig:
    """Solver settings; defaults are those of the OmniRetarget reference code.

    laplacian_weight is w_i for every interaction-mesh vertex; joint_prior_weights maps joint
    names to prior weights toward the default pose (0 where qpos0 is 0 and within the limits;
    names absent from the robot are ignored); untracked_joint_prior_weight is the prior weight
    of every joint that moves no mapped point at the default pose (robot.mapping.
    untracked_joints: nothing else holds them, so without it they drift to their limits), the
    larger of the two where a joint has both.
    penetration_resolver: "hard_constraint" (the default: non-penetration, foot sticking and
    self-collision constraints in the solve, through an augmented Lagrangian), "none" (the
    interaction-mesh objective and joint limits only; about 3x faster) or "xyz_nudge" (the
    solve of "none", then the base-translation post-process of post.py).
    penetration_tolerance: metres a sphere may reach into the terrain in the solver's SDF; the
    default -0.002 keeps 2 mm of clearance, which absorbs the grid's over-estimate of the
    distance at convex edges (climbing seq_1: 5.3 mm deep at a box edge with 0).
    sticking_tolerance, sticking_contact_distance: a stance foot's sole probes keep their x, y
    within sticking_tolerance (m) of the frame before's: its toe probes always, the others while
    they are within sticking_contact_distance (m) of the scene (a lifting heel is let go).
    stance_speed: a source toe whose horizontal speed is at most this (m/s) is in stance
    (0.3: 1 cm per frame at 30 frames/s, the OmniRetarget evaluation's contact).
    terrain_sample_points: scene points of the interaction mesh on a terrain mesh (reference:
    100), seeded area-weighted samples within terrain_sample_radius (m, horizontal) of a
    frame's keypoints (scene/samples.py); flat ground uses the ground grid instead.
    object_grid_nodes: nodes per axis of a moving object's SDF grid (scene.objects.object_grid),
    used by the robot-object non-penetration constraint of "hard_constraint";
    object_penetration_tolerance: how deep (m) a collision sphere may press into the object
    (a grip squeezes it a little; the hands keep closer to the source's grip).
    terrain_grid_spacing, terrain_grid_max_nodes: the terrain's SDF grid (scene.terrain.
    terrain_grid): node spacing (m), coarsened so that the grid has at most this many nodes.
    """

    laplacian_weight: float = 10.0
    smoothness_weight: float = 0.2
    orientation_weight: float = 1.0
    joint_prior_weights: dict = field(
        default_factory=lambda: {"waist_yaw_joint": 0.2, "waist_roll_joint": 0.2}
    )
    untracked_joint_prior_weight: float = 0.1
    iterations: int = 6
    first_frame_iterations: int = 50
    max_step: float = 0.2
    damping: float = 1e-2
    ground_grid_size: int = 6
    ground_grid_margin: float = 0.3
    topology_interval: int = 16
    framerate: float = 30.0
    penetration_resolver: Resolver = Resolver.HARD_CONSTRAINT
    penetration_tolerance: float = -0.002
    object_penetration_tolerance: float = 0.005
    sticking_tolerance: float = 0.001
    sticking_contact_distance: float = 0.01
    self_collision_tolerance: float = 0.005
    self_collision: bool = True
    foot_sticking: bool = True
    stance_speed: float = 0.3
    constraint_penalty: float = 1000.0
    multiplier_interval: int = 3
    terrain_sample_points: int = 100
    terrain_sample_radius: float = 0.5
    terrain_grid_spacing: float = 0.01
    terrain_grid_max_nodes: int = 8_000_000
    object_grid_nodes: int = 48

    def __post_init__(self):
        try:
            resolver = Resolver(self.penetration_resolver)
        except ValueError:
            choices = ", ".join(r.value for r in Resolver)
            raise ValueError(f"penetration_resolver must be one of {choices}, got {self.penetration_resolver!r}") from None
        object.__setattr__(self, "penetration_resolver", resolver)


# Profile "retargeting" keys that are not SolverConfig fields: the robot model and contact
# model options, the xyz_nudge block, and the reference profiles' collision_detection_threshold
# (candidate margin of their convex programs; this solver has none: accepted and unused).
SCENE_KEYS = {
    "collision_detection_threshold",
    "replace_cylinders_with_capsules",
    "foot_stabilization",
    "foot_bodies",
}
# Every key of a profile's flat "retargeting" block.
RETARGETING_KEYS = frozenset({f.name for f in dataclasses.fields(SolverConfig)} | SCENE_KEYS)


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

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> FootStabilization:
        """Settings from a profile block; unknown keys raise ValueError."""
        values = dict(values or {})
        check_known_keys(values, FOOT_STABILIZATION_KEYS, "foot_stabilization", "settings")
        return cls(**values)


FOOT_STABILIZATION_KEYS = frozenset(f.name for f in dataclasses.fields(FootStabilization))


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
