"""Every quality metric of a retargeted clip: evaluate(retargeter, result, terrain) -> report.

An Evaluator holds what does not change between clips of one robot (its collision points, the
self-collision model, the feet and their toes, limits and thresholds), so a dataset
pays for it once. Per clip, with qpos (T, 7 + DOF) and, when the source is known, the
PreparedClip (scaled, grounded source; targets S (T, K, 3); Laplacian square roots C):

- penetration: penetration() of the least terrain distance of each body's collision geometry
  (geometry.body_terrain_distance, (T, B));
- self-penetration: penetration() of the least self-contact distance (T, 1)
  (self_collision.self_contact_distance; its MuJoCo pass also gives the body poses);
- joints: joint_limits() and joint_rates() of qpos[:, 7:];
- with the source: foot_sliding() of the robot toes (toe_point: the midpoint of a foot's two
  foremost sole probes, the OmniRetarget evaluation's robot toe) against the source's foot targets
  (the profile's height_estimation feet: its toes), contact_preservation() of the mapped robot
  points against S, tracking_error() and interaction_energy() of the mapped points against S;
- with a source object (objects.py): penetration() of each body's least distance to the posed
  object (when its mesh is known), contact_preservation() and object_relation() of the mapped
  hand points (HAND_TARGETS) against the source's hands.

The terrain must be in the robot-sized world of the result (for a scaled source, the scaled
terrain); None is flat ground z = 0.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

import mujoco
import numpy as np

from ..robot.collision import foot_sole_probes, toe_probes
from ..robot.profile import RobotProfile
from ..scene.terrain import Terrain
from . import geometry
from .contact import CONTACT_DISTANCE, CONTACT_STEP, SLIDE_STEP, contact_preservation, foot_sliding
from .joints import joint_limits, joint_rates
from .objects import HAND_TARGETS, OBJECT_CONTACT_DISTANCE, body_object_distance, hand_object_distance, object_relation
from .penetration import PENETRATION_TOLERANCE, penetration
from .report import FIGURES, QualityReport
from .self_collision import poses_and_self_contact, self_collision_model
from ..settings import DEFAULT_HEIGHT_ESTIMATION, QualityThresholds
from .thresholds import joint_limit_array
from .tracking import interaction_energy, tracking_error


def toe_point(probes: np.ndarray) -> np.ndarray:
    """(3,) a foot's toe in its body frame: the midpoint of its two sole probes (P, 3) farthest
    forward (+x), or the one probe of a single-probe sole."""
    return probes[toe_probes(probes)].mean(axis=0)


@dataclass(frozen=True)
class EvalSettings:
    """penetration_tolerance: depth (m) that counts as penetration (terrain and self);
    contact_distance: terrain distance (m) of a contact; contact_step, slide_step: metres per
    frame at 30 frames/s of a source foot in contact and of a sliding robot foot;
    surface_spacing: spacing (m) of collision-surface samples on a terrain mesh and for an
    object; object_contact_distance: hand-object distance (m) of a contact."""

    penetration_tolerance: float = PENETRATION_TOLERANCE
    contact_distance: float = CONTACT_DISTANCE
    contact_step: float = CONTACT_STEP
    slide_step: float = SLIDE_STEP
    surface_spacing: float = 0.01
    object_contact_distance: float = OBJECT_CONTACT_DISTANCE


class Evaluator:
    """Quality metrics of one robot's clips.

    retargeter: the OmniRetargeter that made the clips (its model, mapping, joints, source
    foot names and contact model are used); feet: (left, right) foot bodies (default: the
    retargeter's, retargeter.contact.feet: the profile's or robot.contact.foot_bodies);
    velocity_limits, acceleration_limits: None, a number or {joint: number} (rad/s, rad/s^2);
    thresholds: QualityThresholds (default ones).
    """

    def __init__(
        self,
        retargeter,
        feet: tuple[str, str] | None = None,
        velocity_limits=None,
        acceleration_limits=None,
        thresholds: QualityThresholds | None = None,
        settings: EvalSettings | None = None,
    ):
        self.model: mujoco.MjModel = retargeter.model
        self.joints = retargeter.joints
        self.mapping = retargeter.mapping
        height = {**DEFAULT_HEIGHT_ESTIMATION, **(retargeter.height_estimation or {})}
        self.source_feet = tuple(height["feet"][:2])
        self.settings = settings or EvalSettings()
        self.thresholds = thresholds or QualityThresholds()
        self.velocity_limits = joint_limit_array(velocity_limits, self.joints.names, "joint_velocity_limits")
        self.acceleration_limits = joint_limit_array(acceleration_limits, self.joints.names, "joint_acceleration_limits")
        self.support = geometry.collision_surface(self.model)
        self.feet = tuple(feet) if feet else tuple(retargeter.contact.feet)
        probes = foot_sole_probes(self.model, list(self.feet))
        self.foot_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f) for f in self.feet]
        self.toes = [toe_point(probes[f]) for f in self.feet]
        groups = [geometry.welded_group(self.model, f) for f in self.feet]
        self.foot_body_ids = tuple(b for group in groups for b in group)
        self.foot_columns = [np.isin(self.support.bodies, group) for group in groups]
        self.self_collision = self_collision_model(self.model)
        self.keypoint_ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.mapping.body_names]

    @functools.cached_property
    def sampled(self) -> geometry.CollisionSurface:
        """Surface samples for terrain meshes (built on first use)."""
        return geometry.collision_surface(self.model, self.settings.surface_spacing)

    def _body_name(self, body: int) -> str:
        return self.model.body(int(body)).name

    def evaluate(self, result, terrain: Terrain | None = None, clip: str = "clip") -> QualityReport:
        """The report of a RetargetResult (its .prepared gives the source)."""
        return self.evaluate_motion(result.qpos, result.framerate, result.prepared, terrain, clip)

    def evaluate_motion(
        self,
        qpos: np.ndarray,
        framerate: float,
        prepared=None,
        terrain: Terrain | None = None,
        clip: str = "clip",
    ) -> QualityReport:
        """The report of a trajectory qpos (T, 7 + DOF) at framerate; prepared: the clip's
        prepare.PreparedClip (same frames and rate), or None to evaluate without the source."""
        qpos = np.asarray(qpos, dtype=np.float64)
        if qpos.ndim != 2 or qpos.shape[1] != self.model.nq:
            raise ValueError(f"{clip}: qpos must have shape (T, {self.model.nq}) for this robot, got {qpos.shape}")
        if len(qpos) < 3:
            raise ValueError(
                f"{clip}: the quality report needs at least 3 frames (joint accelerations), the motion has {len(qpos)}"
            )
        if prepared is not None and prepared.problem.num_frames != len(qpos):
            raise ValueError(
                f"{clip}: the motion has {len(qpos)} frames, its prepared source {prepared.problem.num_frames}"
            )
        settings = self.settings
        terrain = Terrain.flat() if terrain is None else terrain
        flat = terrain.is_flat
        surface = self.support if flat else self.sampled
        # one MuJoCo pass: body poses and self-contacts (see self_collision.poses_and_self_contact)
        xpos, xmat, self_distance, pairs = poses_and_self_contact(self.self_collision, qpos)
        figures: dict = {name: None for name in FIGURES}
        per_frame: dict = {}

        # terrain penetration and foot clearance
        body_distance = geometry.body_terrain_distance(surface, xpos, xmat, terrain, exact_bodies=self.foot_body_ids)
        terrain_pen = penetration(body_distance, settings.penetration_tolerance)
        deepest = int(np.argmax(terrain_pen.depth))
        figures["penetration_duration"] = terrain_pen.duration
        figures["penetration_max_depth_m"] = terrain_pen.max_depth
        figures["penetration_worst_body"] = self._body_name(surface.bodies[terrain_pen.worst[deepest]])
        per_frame["penetration_depth_m"] = terrain_pen.depth
        per_frame["foot_clearance_m"] = np.stack(
            [body_distance[:, columns].min(axis=1) for columns in self.foot_columns], axis=1
        )

        # self-penetration
        self_pen = penetration(self_distance[:, None], settings.penetration_tolerance)
        figures["self_penetration_duration"] = self_pen.duration
        figures["self_penetration_max_depth_m"] = self_pen.max_depth
        worst_pair = pairs[int(np.argmin(self_distance))]
        if worst_pair[0] >= 0:
            bodies = [self._body_name(self.model.geom_bodyid[g]) for g in worst_pair]
            figures["self_penetration_worst_pair"] = " / ".join(bodies)
        per_frame["self_penetration_depth_m"] = self_pen.depth

        # joints
        joints = qpos[:, 7:]
        limits = joint_limits(joints, self.joints.lower, self.joints.upper)
        rates = joint_rates(joints, framerate, self.velocity_limits, self.acceleration_limits)
        names = self.joints.names
        figures.update(
            joint_limit_violations=limits.violations,
            joint_limit_worst_violation_rad=limits.worst,
            joint_limit_worst_joint=None if limits.worst_joint is None else names[limits.worst_joint],
            joint_limit_margin_min_rad=limits.margin_min,
            joint_speed_peak_rad_s=rates.speed_peak,
            joint_speed_peak_joint=names[rates.speed_peak_joint],
            joint_speed_peak_ratio=rates.speed_ratio if np.isfinite(self.velocity_limits).any() else None,
            joint_speed_violations=rates.speed_violations,
            joint_acceleration_peak_rad_s2=rates.acceleration_peak,
            joint_acceleration_peak_joint=names[rates.acceleration_peak_joint],
            joint_acceleration_peak_ratio=rates.acceleration_ratio if np.isfinite(self.acceleration_limits).any() else None,
            joint_acceleration_violations=rates.acceleration_violations,
        )
        per_frame["joint_limit_margin_rad"] = np.minimum(joints - self.joints.lower, self.joints.upper - joints).min(axis=1)

        # robot feet: toes (T, 2, 3) and their horizontal speed
        toes = np.stack(
            [geometry.body_points(xpos, xmat, b, c[None])[:, 0] for b, c in zip(self.foot_ids, self.toes)],
            axis=1,
        )
        step = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1) * framerate
        per_frame["foot_speed_m_s"] = np.concatenate([np.zeros((1, 2)), step], axis=0)

        scale = None
        if prepared is not None:
            scale = float(prepared.scale)
            motion = prepared.motion
            source_toes = motion.positions[:, motion.indices_of(self.source_feet)]
            sliding = foot_sliding(toes, source_toes, framerate, settings.contact_step, settings.slide_step)
            figures.update(
                foot_sliding_duration=sliding.duration,
                foot_sliding_max_speed_m_s=sliding.max_speed,
                stance_frames_left=sliding.stance_frames[0],
                stance_frames_right=sliding.stance_frames[1],
            )
            per_frame["source_stance"] = sliding.stance
            per_frame["foot_sliding"] = sliding.sliding

            targets = np.asarray(prepared.problem.targets, dtype=np.float64)
            offsets = self.mapping.offsets
            points = xpos[:, self.keypoint_ids] + np.einsum("tkij,kj->tki", xmat[:, self.keypoint_ids], offsets)
            contact = contact_preservation(
                terrain.grid_distance(targets),
                terrain.grid_distance(points),
                settings.contact_distance,
            )
            figures["contact_preservation"] = contact.preservation
            figures["contact_frames"] = contact.contacts
            tracking = tracking_error(points, targets)
            energy = interaction_energy(prepared.problem.frame_laplacian_sqrt(), points, targets)
            figures.update(
                tracking_error_mean_m=tracking.mean,
                tracking_error_max_m=tracking.max,
                laplacian_energy_mean=float(energy.mean()),
                laplacian_energy_max=float(energy.max()),
            )
            per_frame["tracking_error_mean_m"] = tracking.error.mean(axis=1)
            per_frame["tracking_error_max_m"] = tracking.error.max(axis=1)
            per_frame["laplacian_energy"] = energy
            figures["tracking_error_per_point_m"] = dict(zip(self.mapping.target_names, tracking.per_point.tolist()))
            if motion.has_object:
                self._object_figures(motion, xpos, xmat, points, targets, figures, per_frame)

        report_settings = {
            **asdict(settings),
            "terrain": "flat" if flat else "mesh",
            "surface": "support points (exact on flat ground)" if flat else f"surface samples every {surface.spacing} m",
            "surface_error_m": 0.0 if flat else surface.spacing + float(terrain.grid.error_bound),
            "surface_points": int(len(surface.points)),
            "feet": list(self.feet),
            "source_feet": list(self.source_feet),
            "self_collision_pairs": self.self_collision.pair_count,
            "source": prepared is not None,
            "thresholds": asdict(self.thresholds),
        }
        return QualityReport(
            clip=clip,
            frames=len(qpos),
            framerate=float(framerate),
            scale=scale,
            figures=figures,
            per_frame=per_frame,
            settings=report_settings,
            rejected=tuple(self.thresholds.reasons(figures)),
        )


    def _object_figures(self, motion, xpos, xmat, points, targets, figures: dict, per_frame: dict) -> None:
        """Object penetration, hand contact and relation figures (objects.py) into figures and
        per_frame; points, targets: the mapped robot points and source targets (T, K, 3)."""
        settings = self.settings
        track = motion.object_track
        if track is not None:
            distance = body_object_distance(self.sampled, xpos, xmat, track)
            object_pen = penetration(distance, settings.penetration_tolerance)
            figures["object_penetration_duration"] = object_pen.duration
            figures["object_penetration_max_depth_m"] = object_pen.max_depth
            worst = self.sampled.bodies[object_pen.worst[int(np.argmax(object_pen.depth))]]
            figures["object_penetration_worst_body"] = self._body_name(worst)
            per_frame["object_penetration_depth_m"] = object_pen.depth
        hands = [k for k, name in enumerate(self.mapping.target_names) if name in HAND_TARGETS]
        if not hands:
            return
        source_hands, robot_hands = targets[:, hands], points[:, hands]
        contact = contact_preservation(
            hand_object_distance(source_hands, track, motion.object_points),
            hand_object_distance(robot_hands, track, motion.object_points),
            settings.object_contact_distance,
        )
        relation = object_relation(source_hands, robot_hands, contact.source_contact)
        figures["object_contact_preservation"] = contact.preservation
        figures["object_contact_frames"] = contact.contacts
        figures["object_relation_error_mean_m"] = relation.mean
        figures["object_relation_error_max_m"] = relation.max
        per_frame["object_hand_contact"] = contact.source_contact
        per_frame["object_relation_error_m"] = relation.error


def evaluator_from_profile(
    retargeter, profile: RobotProfile, settings: EvalSettings | None = None, feet: tuple[str, str] | None = None
) -> Evaluator:
    """The Evaluator of a retargeter built from a RobotProfile (load_robot_config): its foot
    bodies (feet, else retargeting.foot_bodies, else the retargeter's), joint speed and
    acceleration limits and quality thresholds."""
    return Evaluator(
        retargeter,
        feet=feet or profile.retargeting.scene.foot_bodies,
        velocity_limits=profile.joint_velocity_limits,
        acceleration_limits=profile.joint_acceleration_limits,
        thresholds=QualityThresholds.from_dict(profile.quality_thresholds),
        settings=settings,
    )


def evaluate(retargeter, result, terrain: Terrain | None = None, clip: str = "clip", **options) -> QualityReport:
    """The quality report of one RetargetResult; options: Evaluator's keyword arguments. For
    many clips build one Evaluator and call its evaluate()."""
    return Evaluator(retargeter, **options).evaluate(result, terrain, clip)
