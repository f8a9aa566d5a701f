"""Host preparation of one clip: resample, scale, ground, interaction mesh, initial guess.

    MotionData --resample--> solver rate --scale s = h_robot / h_source--> robot size
               --ground--> stance feet on the support below them (a robust shift)
               --Delaunay per frame--> C (T, K, K)

Grounding: the foot targets are the source targets of the robot's points on its feet, each
with h_k, the height of its robot point above the ground when the robot stands on that foot at
its default pose (robot.contact.foot_keypoint_heights: above its lowest sole probe; with the
hard constraints, above its lowest collision-sphere bottom, plus the spheres' clearance). The
clip is shifted vertically so that the feet stand on the support under them (motion.ground):
per frame, the gap of the lowest stance foot's sole point (h_k under its target) above the
surface straight below it (a vertical query, scene.terrain.Terrain.support: beside a wall it is
the floor), and one robust shift over the frames, the GROUND_PERCENTILE-th percentile of those
gaps (not the minimum, which one frame with a foot in a wall or low on a box would decide). A
robot standing on its feet then reaches its stance foot targets. Frames whose sole points end
more than DEEP_SOLE (5 cm) inside the scene are named in a warning. PreparedClip.ground_offset
is that shift, subtracted from every z; on flat ground the gaps are z - h_k.

On a terrain mesh the terrain is scaled by s too when terrain scaling is on (else it is taken
as robot-sized already), the sole points' gaps are above its surface straight below them, and
the scene points of the interaction mesh are terrain samples near each frame's keypoints
instead of the flat-ground grid. A clip's object (MotionData.object_points, object_track) is
resampled, scaled and grounded with the body; its points join every frame's interaction mesh
as scene points, after the ground grid or the terrain samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import mesh
from .motion import MotionData, estimate_source_height, ground, resample, scale
from .robot.mapping import KeypointMapping
from .scene.samples import terrain_samples_per_frame
from .scene.terrain import Terrain
from .scene.objects import object_grid
from .settings import DEFAULT_HEIGHT_ESTIMATION, PreparationSettings, Resolver, SolveSettings
from .solve.problem import ClipProblem, ObjectPose, ObjectProblem

DEFAULT_BASE_ORIENTATION = {"pelvis": "Pelvis", "left_hip": "L_Hip", "right_hip": "R_Hip", "spine": "Spine3"}


@dataclass(frozen=True)
class PreparedClip:
    """A clip ready for the solver, and what preparing it found.

    problem: unpadded ClipProblem (numpy); motion: the resampled, scaled, grounded source;
    ground_offset: metres subtracted from every z of the scaled source by the grounding (see
    the module docstring); terrain: the scene.Terrain as solved against, without its grid
    (scaled by problem.terrain_scale; Terrain.flat() on flat ground); scene_points: (T, S, 3)
    the interaction mesh's scene points on a terrain (each frame's are those of its topology frame, see
    PreparationSettings.topology_interval), else None.
    """

    problem: ClipProblem
    motion: MotionData
    scale: float
    source_height: float
    ground_offset: float
    terrain: Terrain = Terrain.flat()
    scene_points: np.ndarray | None = None


def base_orientation_targets(
    positions: np.ndarray, pelvis: int, left_hip: int, right_hip: int, spine: int
) -> np.ndarray:
    """Base quaternions (T, 4) wxyz from the source: up = spine - pelvis, right = R_hip - L_hip,
    forward = up x right; columns of R are (forward, left, up)."""
    up = positions[:, spine] - positions[:, pelvis]
    right = positions[:, right_hip] - positions[:, left_hip]
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    forward = np.cross(up, right)
    forward = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    left = np.cross(up, forward)
    return matrix_to_quaternion(np.stack([forward, left, up], axis=-1))


def matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz, w >= 0, of rotation matrices (..., 3, 3). Row a of the
    symmetric table 4 q_a q (4 w^2 = 1 + trace, 4 x^2 = 1 + 2 R_xx - trace, 4 w x = R_zy - R_yz,
    4 x y = R_xy + R_yx, ...) is q times 4 q_a: q is the row of the largest diagonal entry
    4 q_a^2, normalised (no division by a small component)."""
    r = np.asarray(matrices, dtype=np.float64)
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    wx, wy, wz = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]  # 4 w x, ...
    xy, xz, yz = r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1]  # 4 x y, ...
    ww = 1.0 + trace
    xx, yy, zz = (1.0 + 2.0 * r[..., i, i] - trace for i in range(3))  # 4 x^2, 4 y^2, 4 z^2
    table = np.stack(
        [
            np.stack([ww, wx, wy, wz], axis=-1),
            np.stack([wx, xx, xy, xz], axis=-1),
            np.stack([wy, xy, yy, yz], axis=-1),
            np.stack([wz, xz, yz, zz], axis=-1),
        ],
        axis=-2,
    )  # (..., 4, 4)
    largest = np.argmax(np.stack([ww, xx, yy, zz], axis=-1), axis=-1)
    best = np.take_along_axis(table, largest[..., None, None], axis=-2)[..., 0, :]
    quaternions = best / np.linalg.norm(best, axis=-1, keepdims=True)
    return quaternions * np.where(quaternions[..., :1] < 0, -1.0, 1.0)


def stance_flags(motion: MotionData, feet: list[str], speed: float) -> np.ndarray:
    """(T, 2) 1.0 where the source's left / right foot target's horizontal speed since the frame
    before, |xy_t - xy_{t-1}| * framerate, is at most speed (m/s) (0.0 on frame 0): that foot is
    in stance (the OmniRetarget evaluation: a toe that lifts or lands moves vertically and stays
    in stance while it does not move horizontally)."""
    toes = motion.positions[:, [motion.index_of(name) for name in feet[:2]], :2]  # (T, 2, 2)
    moved = np.linalg.norm(np.diff(toes, axis=0), axis=-1) * motion.framerate  # (T-1, 2)
    return np.concatenate([np.zeros((1, 2)), (moved <= speed).astype(float)], axis=0)


def yaw_only(quat_wxyz: np.ndarray) -> np.ndarray:
    """The heading part (4,) wxyz of a base orientation: rotation about +Z only."""
    w, x, y, z = quat_wxyz / np.linalg.norm(quat_wxyz)
    yaw = np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))  # of R(q) e_x
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def solves_object(motion: MotionData, solve: SolveSettings) -> bool:
    """Whether the solve keeps the robot out of the clip's object: the clip has an object mesh
    and pose (MotionData.object_track) and the resolver is "hard_constraint"."""
    return motion.object_track is not None and solve.penetration_resolver is Resolver.HARD_CONSTRAINT


def object_problem(motion: MotionData, object_grid_nodes: int | None) -> ObjectProblem | None:
    """The ObjectProblem of the (scaled, grounded) motion's object: the grid of its mesh in its
    own frame (object_grid_nodes per axis, SceneSettings.object_grid_nodes) and its pose per
    frame; None when the motion has no object track or object_grid_nodes is None."""
    if motion.object_track is None or object_grid_nodes is None:
        return None
    track = motion.object_track
    return ObjectProblem(
        grid=object_grid(track.mesh, object_grid_nodes),
        pose=ObjectPose(track.rotations, track.translations, track.scales),
    )


def prepare_clip(
    motion: MotionData,
    mapping: KeypointMapping,
    *,
    robot_height: float,
    neutral_joints: np.ndarray,
    foot_keypoint_heights: dict[str, float],
    settings: PreparationSettings,
    object_grid_nodes: int | None,
    height_estimation: dict | None = None,
    base_orientation: dict | None = None,
    mesh_threads: int | None = None,
    terrain: Terrain | None = None,
    terrain_scaling: bool = False,
) -> PreparedClip:
    """Everything the solver needs for one clip, as numpy arrays (see ClipProblem).

    foot_keypoint_heights: foot target name -> h_k (m), the height of its robot point above the
    ground with the robot standing (robot.contact.foot_keypoint_heights), where grounding puts
    the stance foot targets (see the module docstring).
    settings: the preparation's settings (TypeError for settings of another type).
    object_grid_nodes: nodes per axis of the SDF grid of the clip's object, when the solve
    keeps the robot out of it (solves_object; SceneSettings.object_grid_nodes); None: the
    problem has no ObjectProblem.
    mesh_threads: threads for the per-frame Delaunay (default: one per core).
    terrain: the scene.Terrain (None or Terrain.flat(): flat ground z = 0); only its mesh and
    ground plane are used (its grid is not scaled); terrain_scaling: scale it by the
    source-to-robot factor about the origin.
    """
    if not isinstance(settings, PreparationSettings):
        raise TypeError(f"prepare_clip takes PreparationSettings, got {type(settings).__name__}")
    height_cfg = {**DEFAULT_HEIGHT_ESTIMATION, **(height_estimation or {})}
    base_cfg = {**DEFAULT_BASE_ORIENTATION, **(base_orientation or {})}
    motion = resample(motion, settings.framerate)
    source_height = estimate_source_height(
        motion, height_cfg["head"], height_cfg["feet"], height_cfg.get("head_top_offset", 0.12)
    )
    factor = float(robot_height) / float(source_height)
    terrain = Terrain.flat() if terrain is None else terrain.without_grid()
    terrain_scale = factor if not terrain.is_flat and terrain_scaling else 1.0
    feet, foot_heights = list(foot_keypoint_heights), list(foot_keypoint_heights.values())
    if terrain.is_flat:
        motion, offset = ground(scale(motion, factor), feet, foot_heights, stance_speed=settings.stance_speed)
        scene_points = None
    else:
        terrain = terrain.scaled(terrain_scale)
        motion, offset = ground(
            scale(motion, factor),
            feet,
            foot_heights,
            support=terrain.support,
            distance=terrain.distance,
            stance_speed=settings.stance_speed,
        )
    keypoint_index = [motion.index_of(name) for name in mapping.target_names]
    keypoints = motion.positions[:, keypoint_index]  # (T, K, 3)
    if not terrain.is_flat:
        # drawn for the frames that are tetrahedralised (mesh.topology_frames), each frame
        # given the points of its block's topology frame
        scene_points = terrain_samples_per_frame(
            terrain.mesh,
            keypoints,
            settings.terrain_sample_points,
            radius=settings.terrain_sample_radius,
            seed=0,
            ground_plane=terrain.ground_plane,
            frames=mesh.topology_frames(len(keypoints), settings.topology_interval),
        )
        scene_points = np.repeat(scene_points, settings.topology_interval, axis=0)[: len(keypoints)]
    laplacian_sqrt = mesh.clip_laplacian_sqrt(
        keypoints,
        settings.laplacian_weight,
        settings.ground_grid_size,
        settings.ground_grid_margin,
        workers=mesh_threads,
        topology_interval=settings.topology_interval,
        scene_points=scene_points,
        object_points=motion.object_points,
    )
    base_targets = base_orientation_targets(
        motion.positions, *(motion.index_of(base_cfg[k]) for k in ("pelvis", "left_hip", "right_hip", "spine"))
    )
    pelvis = motion.positions[0, motion.index_of(base_cfg["pelvis"])]
    q_init = np.concatenate([pelvis, yaw_only(base_targets[0]), np.asarray(neutral_joints, float)])
    problem = ClipProblem(
        targets=keypoints,
        # float32, as the device solves it: the largest array of a prepared clip (300 frames of
        # G1: 470 of 750 kB in float64), which batch workers send to the lead and back
        laplacian_sqrt=laplacian_sqrt.astype(np.float32),  # (B, K, K), one per topology block
        base_quat_target=base_targets,
        stance=stance_flags(motion, list(height_cfg["feet"]), settings.stance_speed),
        valid=np.ones(motion.num_frames, bool),
        q_init=q_init,
        terrain_scale=np.float64(terrain_scale),
        object=object_problem(motion, object_grid_nodes),
        topology_interval=settings.topology_interval,
    )
    return PreparedClip(problem, motion, factor, float(source_height), float(offset), terrain, scene_points)
