"""A retargeter's host side, made once and picklable: what preparation and finishing need.

Worker processes receive one RobotSetup (its MuJoCo model as the path of a binary model file,
robot.model.robot_model_file, loaded in a fraction of the time that compiling the robot
description takes) instead of the retargeter's JAX state.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .body.names import SMPLX_BODY_JOINTS
from .motion import as_motion_data
from .prepare import PreparedClip, prepare_clip, solves_object
from .result import RetargetResult
from .robot.contact import build_contact_model, foot_keypoint_heights
from .robot.mapping import KeypointMapping, build_mapping, mapping_problems
from .robot.model import detect_robot_height, joint_info, load_kept_robot_model, neutral_joint_pose
from .scene.terrain import Terrain, load_terrain
from .settings import Resolver, RetargetingSettings


@dataclass(frozen=True)
class RobotSetup:
    """The robot (model, joints, mapping, contact model, foot keypoint heights), the
    retargeting settings and the scene.Terrain (mesh and SDF grid) of a retargeter; called on a clip
    it prepares it (prepare.prepare_clip, with settings.preparation, and the object grid of
    settings.scene when settings.solve keeps the robot out of the clip's object), result_from
    turns solver rows into a RetargetResult (at settings.preparation.framerate, after the
    xyz_nudge post-process with settings.foot_stabilization when that is
    settings.solve.penetration_resolver).

    terrain_scaling and mesh_threads are the preparation's options (the terrain scaled by each
    clip's source-to-robot scale; Delaunay threads, None: all cores)."""

    model: object  # mujoco.MjModel; pickled as a model file (see __getstate__)
    joints: object  # robot.model.JointInfo
    mapping: KeypointMapping
    robot_height: float
    neutral_joints: np.ndarray
    foot_keypoint_heights: dict  # foot target name -> height (m) above the sole, see prepare_clip
    contact: object  # robot.contact.ContactModel
    settings: RetargetingSettings
    source_target_names: tuple[str, ...]
    height_estimation: dict | None
    base_orientation: dict | None
    terrain: Terrain = Terrain.flat()  # the unscaled terrain with the grid of the whole mesh
    terrain_scaling: bool = False
    mesh_threads: int | None = None
    model_file: str | None = None  # the model's binary file (robot.model.robot_model_file), what a pickle carries

    @property
    def feet(self) -> tuple[str, str]:
        return tuple(self.contact.feet)

    def __getstate__(self) -> dict:
        """The fields, the model replaced by the path of its binary file: model_file, or one
        written (mj_saveModel) on the first pickling into a folder removed with this object
        (or, for an unpickled set-up whose model is not loaded yet, the file it came with)."""
        import mujoco

        state = {k: v for k, v in self.__dict__.items() if k not in ("_model_folder", "_model_path")}
        if self.model_file is not None and os.path.isfile(self.model_file):
            return {**state, "model": self.model_file}
        if "model" not in self.__dict__:
            return {**state, "model": self.__dict__["_model_path"]}
        folder = self.__dict__.get("_model_folder")
        if folder is None:
            folder = tempfile.TemporaryDirectory(prefix="omniretarget-robot-")
            mujoco.mj_saveModel(self.model, str(Path(folder.name) / "robot.mjb"), None)
            object.__setattr__(self, "_model_folder", folder)
        return {**state, "model": str(Path(folder.name) / "robot.mjb")}

    def __setstate__(self, state: dict) -> None:
        """The fields; the model is loaded from its binary file where it is first used
        (__getattr__): preparation never uses it, so a worker's first preparations do not
        wait for it (0.13 s for the G1's 78 MB)."""
        for key, value in state.items():
            if key != "model":
                object.__setattr__(self, key, value)
        object.__setattr__(self, "_model_path", state["model"])

    def __getattr__(self, name: str):
        """Only for attributes not set: the model of an unpickled set-up, loaded on first use."""
        path = self.__dict__.get("_model_path")
        if name != "model" or path is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        import mujoco

        model = mujoco.MjModel.from_binary_path(path)
        object.__setattr__(self, "model", model)
        return model

    def __call__(self, motion) -> PreparedClip:
        """Load (if it is a file or a DataSource) and prepare one clip."""
        motion = as_motion_data(motion, target_names=self.source_target_names)
        solves = solves_object(motion, self.settings.solve)
        return prepare_clip(
            motion,
            self.mapping,
            robot_height=self.robot_height,
            neutral_joints=self.neutral_joints,
            foot_keypoint_heights=self.foot_keypoint_heights,
            settings=self.settings.preparation,
            object_grid_nodes=self.settings.scene.object_grid_nodes if solves else None,
            height_estimation=self.height_estimation,
            base_orientation=self.base_orientation,
            mesh_threads=self.mesh_threads,
            terrain=self.terrain,
            terrain_scaling=self.terrain_scaling,
        )

    def finish_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Unit quaternions and joint limits exactly, in float64 (the device works in float32)."""
        qpos = np.array(qpos, dtype=np.float64)
        qpos[..., 3:7] /= np.linalg.norm(qpos[..., 3:7], axis=-1, keepdims=True)
        qpos[..., 7:] = np.clip(qpos[..., 7:], self.joints.lower, self.joints.upper)
        return qpos

    def solved_terrain(self, prepared: PreparedClip):
        """The scene.Terrain a prepared clip is solved against, with its grid: the terrain
        scaled by the clip's problem.terrain_scale (Terrain.flat() on flat ground)."""
        return self.terrain.scaled(prepared.problem.terrain_scale)

    def nudge(self, qpos: np.ndarray, prepared: PreparedClip) -> np.ndarray:
        """post.xyz_nudge of a solved clip (T, nq) on the terrain it was solved against, with
        the profile's foot_stabilization settings: only the base translation moves."""
        from .post import sole_probe_positions, xyz_nudge

        probes = {name: points for name, _, points in self.contact.probes}
        soles = sole_probe_positions(self.model, qpos, probes)
        terrain, framerate = self.solved_terrain(prepared), self.settings.preparation.framerate
        nudged, _ = xyz_nudge(qpos, soles, terrain, self.settings.foot_stabilization, framerate)
        return nudged

    def result_from(self, qpos, diagnostics: dict, prepared: PreparedClip, timings: dict | None = None):
        """A RetargetResult from solver output rows (T, nq) of one clip (after the xyz_nudge
        post-process when that is the penetration resolver)."""
        qpos = self.finish_qpos(qpos)
        if self.settings.solve.penetration_resolver is Resolver.XYZ_NUDGE:
            qpos = self.nudge(qpos, prepared)
        return RetargetResult(
            qpos=qpos,
            framerate=self.settings.preparation.framerate,
            scale=prepared.scale,
            joint_names=self.joints.names,
            diagnostics=dict(diagnostics),
            prepared=prepared,
            timings=dict(timings or {}),
        )


def build_robot_setup(
    robot_urdf_path,
    joint_mapping: dict,
    settings: RetargetingSettings,
    *,
    terrain_mesh_path=None,
    robot_height: float | None = None,
    source_target_names=None,
    height_estimation: dict | None = None,
    base_orientation: dict | None = None,
    link_offset_config: dict | None = None,
    target_offsets: dict | None = None,
) -> RobotSetup:
    """The host side of a retargeter (OmniRetargeter's arguments): the robot model (URDF or
    MJCF, settings.scene's options), its joints, the keypoint mapping (robot.mapping.
    build_mapping; a ValueError naming the mapping's problems), the robot's height (detected
    from the default pose when None), its neutral pose, the contact model, the foot keypoints'
    heights above the sole and the terrain (Terrain.whole of the mesh at terrain_mesh_path,
    Terrain.flat() when None). source_target_names None: the SMPL-X body joints."""
    scene, solve = settings.scene, settings.solve
    model, model_file = load_kept_robot_model(robot_urdf_path, replace_cylinders_with_capsules=scene.replace_cylinders_with_capsules)
    source_target_names = tuple(source_target_names or SMPLX_BODY_JOINTS)
    problems = mapping_problems(model, joint_mapping, source_target_names)
    if problems:
        raise ValueError(f"joint mapping for {robot_urdf_path}: " + "; ".join(problems))
    mapping = build_mapping(dict(joint_mapping), source_target_names, model, link_offset_config, target_offsets)
    contact = build_contact_model(model, scene.foot_bodies)
    hard = solve.penetration_resolver is Resolver.HARD_CONSTRAINT
    terrain = Terrain.flat()
    if terrain_mesh_path is not None:
        terrain = Terrain.whole(
            load_terrain(terrain_mesh_path), spacing=scene.terrain_grid_spacing, max_nodes=scene.terrain_grid_max_nodes
        )
    return RobotSetup(
        model=model,
        joints=joint_info(model),
        mapping=mapping,
        robot_height=float(robot_height) if robot_height else detect_robot_height(model),
        neutral_joints=neutral_joint_pose(model),
        foot_keypoint_heights=foot_keypoint_heights(model, mapping, contact, -solve.penetration_tolerance if hard else None),
        contact=contact,
        settings=settings,
        source_target_names=source_target_names,
        height_estimation=height_estimation,
        base_orientation=base_orientation,
        terrain=terrain,
        model_file=str(model_file),
    )
