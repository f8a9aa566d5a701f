"""The public retargeter: a robot, a scene (flat ground or a terrain mesh) and retargeting
settings (settings.RetargetingSettings), over many clips.

    OmniRetargeter(robot, mapping, ...).retarget(motion)
        = prepare_clip (host, numpy) -> batch.BatchSolver.launch (the batch engine's: padded to
          a bucket, MIN_LANES lanes, solve_clips on one device, one program per bucket)
          -> RobotSetup.result_from [-> xyz_nudge (host) when penetration_resolver is "xyz_nudge"]
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from typing import Iterator

import jax
import jax.numpy as jnp
import numpy as np

from .motion import as_motion_data, resample
from .batch import BatchSolver, retarget_batch
from .prepare import PreparedClip, solves_object
from .robot.kinematics import KeypointModel, make_keypoint_model
from .robot.mapping import mapping_problems, untracked_joints
from .robot.profile import RobotProfile
from .result import RetargetResult
from .robot_setup import RobotSetup, build_robot_setup
from .scene.terrain import Terrain
from .settings import Resolver, RetargetingSettings
from .solve.buckets import host_array, problem_spec
from .solve.device_rows import bucket_length
from .solve.clip import MIN_LANES, clip_frames, frame_settings, initial_states, pass_frames, solve_frames
from .solve.problem import Scene, solver_params
from .cache import model_digest


class OmniRetargeter:
    """Retargets source motion onto one robot with the interaction-mesh objective.

    robot_urdf_path: URDF or MJCF. terrain_mesh_path: a terrain mesh (.obj, .stl, .ply, .gltf,
    .glb; metres, +Z up, in the source motion's world frame), None for flat ground at z = 0. A
    closed (watertight) mesh is taken as solids standing on the floor z = 0, an open one as the
    floor itself. joint_mapping: source target name -> robot body name. robot_height: metres, detected from
    the default pose when None. retargeting: a RetargetingSettings, or a profile's flat
    retargeting block (RetargetingSettings.from_flat: unknown keys are a ValueError), None for
    the defaults; kept as settings, each stage reading its own (settings.preparation,
    settings.solve, settings.scene, settings.foot_stabilization). link_offset_config: {body:
    [dx, dy, dz]} body-frame offsets of mapped points; target_offsets: {source target: [dx,
    dy, dz]} the offset of one target's point in place of its body's (robot.mapping.
    build_mapping).
    """

    def __init__(
        self,
        robot_urdf_path,
        terrain_mesh_path=None,
        joint_mapping=None,
        robot_height=None,
        source_target_names=None,
        height_estimation=None,
        base_orientation=None,
        retargeting=None,
        link_offset_config=None,
        target_offsets=None,
    ):
        if not joint_mapping:
            raise ValueError("joint_mapping is required: source target name -> robot body name")
        if isinstance(retargeting, RetargetingSettings):
            self.settings = retargeting
        else:
            self.settings = RetargetingSettings.from_flat(retargeting)
        self.robot_path = str(robot_urdf_path)
        self.terrain_path = None if terrain_mesh_path is None else str(terrain_mesh_path)
        self.joint_mapping = dict(joint_mapping)
        self._setup = build_robot_setup(
            robot_urdf_path,
            self.joint_mapping,
            self.settings,
            terrain_mesh_path=terrain_mesh_path,
            robot_height=robot_height,
            source_target_names=source_target_names,
            height_estimation=height_estimation,
            base_orientation=base_orientation,
            link_offset_config=link_offset_config,
            target_offsets=target_offsets,
        )
        setup = self._setup
        self.model, self.joints, self.mapping, self.contact = setup.model, setup.joints, setup.mapping, setup.contact
        self.source_target_names, self.robot_height = setup.source_target_names, setup.robot_height
        self.height_estimation, self.base_orientation = setup.height_estimation, setup.base_orientation
        self.neutral_joints, self.foot_keypoint_heights = setup.neutral_joints, setup.foot_keypoint_heights
        self.terrain = setup.terrain  # the unscaled terrain with the grid of the whole mesh
        self.untracked_joints = untracked_joints(self.model, self.mapping)
        self.keypoints, self.params, self.scene = solver_inputs(setup, self.untracked_joints)
        # retarget()'s device side: one clip at a time on the first device, programs kept on disk
        model = self.model
        self.solver = BatchSolver(self.keypoints, self.params, self.scene, lambda: model_digest(model), devices=jax.local_devices()[:1])

    # -- robot information -------------------------------------------------------------------
    def get_robot_dof(self) -> int:
        """Number of joints, the floating base excluded."""
        return len(self.joints.names)

    def get_joint_names(self) -> list[str]:
        """Joint names in qpos order, the floating base excluded."""
        return list(self.joints.names)

    def validate_joint_mapping(self) -> list[str]:
        """Problems of the mapping: targets the source lacks, bodies the robot lacks ([] if none)."""
        return mapping_problems(self.model, self.joint_mapping, self.source_target_names)

    # -- retargeting -------------------------------------------------------------------------
    def setup(self, enable_terrain_scaling: bool = False) -> RobotSetup:
        """This retargeter's host side (preparation and finishing; robot_setup.
        build_robot_setup), picklable, made once; enable_terrain_scaling: the terrain is scaled
        by each clip's source-to-robot scale."""
        return dataclasses.replace(self._setup, terrain_scaling=True) if enable_terrain_scaling else self._setup

    def prepare(self, motion, framerate: float | None = None, enable_terrain_scaling: bool = False) -> PreparedClip:
        """Host preparation of one clip (see prepare.prepare_clip)."""
        motion = as_motion_data(motion, target_names=self.source_target_names, framerate=framerate)
        return self.setup(enable_terrain_scaling)(motion)

    def clip_solver(self, num_frames: int, with_object: bool = False):
        """The compiled solver of MIN_LANES clips of num_frames' bucket:
        (km, params, scene, problems) -> (qpos, diagnostics); with_object: the problems hold an
        ObjectProblem (prepare.solves_object), a program of its own.

        Compiled ahead of time once per bucket length and kept by self.solver (BatchSolver.
        compiled); across processes the lowered program (solve/programs.py) and the compiled
        one (JAX's cache) are loaded from disk.
        """
        return self.solver.compiled(self.problem_spec(MIN_LANES, num_frames, with_object))

    def problem_spec(self, lanes: int, num_frames: int, with_object: bool = False):
        """The shapes and dtypes (solve.buckets.problem_spec) of `lanes` problems of clips of
        num_frames frames (at the solver rate) padded to their bucket, as the solver receives
        them; with_object: with an ObjectProblem (prepare.solves_object)."""
        nodes = self.settings.scene.object_grid_nodes if with_object else None
        interval = self.settings.preparation.topology_interval
        length = bucket_length(num_frames)
        return problem_spec(lanes, length, len(self.mapping.body_names), self.model.nq, nodes, interval)

    def problem_spec_of(self, motion, lanes: int):
        """problem_spec of `motion` (anything retarget takes), loaded and resampled to the
        solver rate but not prepared: the program's shapes before the clip is prepared."""
        motion = as_motion_data(motion, target_names=self.source_target_names)
        motion = resample(motion, self.settings.preparation.framerate)
        return self.problem_spec(lanes, motion.num_frames, solves_object(motion, self.settings.solve))

    def retarget(
        self, motion, framerate: float | None = None, enable_terrain_scaling: bool = False
    ) -> RetargetResult:
        """Retarget one clip: a MotionData, a DataSource, a (T, J, 3) array or a .npy path.

        enable_terrain_scaling: scale the terrain mesh by the source-to-robot scale about the
        origin, as the motion is (result.prepared.terrain is the terrain solved against).
        The host preparation runs in a thread while the solver for its length compiles.
        """
        started = time.perf_counter()
        motion = as_motion_data(motion, target_names=self.source_target_names, framerate=framerate)
        motion = resample(motion, self.settings.preparation.framerate)  # prepare_clip keeps it as it is
        num_frames = motion.num_frames
        with ThreadPoolExecutor(1) as pool:
            preparing = pool.submit(self.prepare, motion, None, enable_terrain_scaling)
            self.clip_solver(num_frames, solves_object(motion, self.settings.solve))  # while it prepares
            prepared = preparing.result()
        solve_started = time.perf_counter()
        # lanes: see solve.clip.MIN_LANES; the second lane is filler
        qpos, diagnostics, _ = self.solver.launch([prepared], bucket_length(num_frames), MIN_LANES)
        qpos = np.asarray(qpos)[0, :num_frames]
        solved = time.perf_counter()
        diagnostics = {k: np.asarray(v)[0, :num_frames] for k, v in diagnostics.items()}
        timings = {"prepare": solve_started - started, "solve": solved - solve_started, "solve_started": solve_started}
        return self.result_from(qpos, diagnostics, prepared, timings)

    def retarget_batch(self, motions, **options) -> list[RetargetResult]:
        """Retarget many clips in padded, vmapped batches (see batch.retarget_batch)."""
        return retarget_batch(self, motions, **options)

    def result_from(self, qpos, diagnostics: dict, prepared: PreparedClip, timings: dict | None = None) -> RetargetResult:
        """A RetargetResult from solver output rows (T, nq) of one clip (RobotSetup.result_from)."""
        return self.setup().result_from(qpos, diagnostics, prepared, timings)

    def solved_terrain(self, prepared: PreparedClip) -> Terrain:
        """The scene.Terrain a prepared clip is solved against, with its grid: the terrain
        scaled by problem.terrain_scale (RobotSetup.solved_terrain; Terrain.flat() on flat
        ground)."""
        return self.setup().solved_terrain(prepared)

    def retarget_motion(
        self,
        motion,
        base_orientations=None,
        base_translations=None,
        framerate=None,
        visualize_trajectory=False,
        enable_terrain_scaling=False,
    ) -> tuple[float, np.ndarray]:
        """The seed's API: (source_to_robot_scale, (T, 7 + DOF)) at the solver framerate.

        base_orientations (T, 4) wxyz and base_translations (T, 3) are attached to the motion
        as its root orientations and translations. enable_terrain_scaling scales the terrain
        mesh with the motion (flat ground has nothing to scale). visualize_trajectory only warns:
        the viewer is omniretarget_jax.viz.viewer.MotionViewer.from_result(self, self.retarget(motion)).
        """
        motion = as_motion_data(motion, target_names=self.source_target_names, framerate=framerate)
        if base_orientations is not None or base_translations is not None:
            motion = dataclasses.replace(
                motion,
                root_orientations=base_orientations if base_orientations is not None else motion.root_orientations,
                root_translations=base_translations if base_translations is not None else motion.root_translations,
            )
        if visualize_trajectory:
            warnings.warn(
                "visualize_trajectory: retarget_motion shows nothing; view a result with "
                "omniretarget_jax.viz.viewer.MotionViewer.from_result(retargeter, result) or the CLI's --vis",
                stacklevel=2,
            )
        result = self.retarget(motion, enable_terrain_scaling=enable_terrain_scaling)
        return result.scale, result.qpos

    def retarget_stream(
        self, motion, framerate: float | None = None, enable_terrain_scaling: bool = False
    ) -> Iterator[np.ndarray]:
        """Yield the solved configuration (7 + DOF,) of each frame as soon as it is solved.

        The clip is prepared whole first (scale and grounding need every frame); the frames are
        then solved one jitted call each, with the same per-frame solve as retarget(). The
        xyz_nudge post-process needs the whole clip, so with that resolver the frames come out
        after the last one is solved.
        """
        if self.settings.solve.penetration_resolver is Resolver.XYZ_NUDGE:
            yield from self.retarget(motion, framerate, enable_terrain_scaling).qpos
            return
        prepared = self.prepare(motion, framerate, enable_terrain_scaling)
        problem = jax.tree.map(host_array, prepared.problem)  # as to_device casts it, on the host
        params = self.params
        objects = problem.object
        lanes = lambda a: np.stack([a] * MIN_LANES)  # noqa: E731 - see solve.clip.MIN_LANES
        scene = jax.device_put(Scene(
            grid=self.scene.grid,
            scale=problem.terrain_scale,
            object_grid=None if objects is None else jax.tree.map(lanes, objects.grid),  # per lane, see solve_frames
        ))
        first_pose = None if objects is None else jax.tree.map(lambda a: lanes(a[0]), objects.pose)
        states = initial_states(self.keypoints, scene, lanes(problem.q_init), first_pose)
        leaves, structure = jax.tree.flatten((self.keypoints, params, scene))
        # the passes of solve.clip.solve_clips, with its frames and settings
        num_frames = prepared.problem.num_frames
        smoothness, iterations = map(np.asarray, frame_settings(params, num_frames, jnp.float32))
        frames = jax.tree.map(np.asarray, clip_frames(problem))
        for index, t in enumerate(np.asarray(pass_frames(num_frames))):
            frame = jax.tree.map(lambda a: lanes(a[t]), frames)
            lane_iterations = np.full(MIN_LANES, iterations[index])
            states, _ = solve_frames(structure, leaves, frame, states, smoothness[index], lane_iterations)
            if index == 0:
                continue
            yield self.setup().finish_qpos(np.asarray(states.q[0], dtype=np.float64))


def solver_inputs(setup: RobotSetup, untracked: tuple[str, ...]) -> tuple[KeypointModel, object, Scene]:
    """What every compiled solver takes first, from a RobotSetup, on the device: the keypoint
    model (with the contact model's spheres, sole probes and self-collision pairs under
    hard_constraint), the SolverParams (settings.solve, the joints, the prior of the untracked
    joints, the neutral pose) and the Scene (the terrain's grid; None on flat ground)."""
    solve = setup.settings.solve
    hard = solve.penetration_resolver is Resolver.HARD_CONSTRAINT
    contact = setup.contact
    keypoints = make_keypoint_model(
        setup.model,
        list(setup.mapping.body_names),
        setup.mapping.offsets,
        spheres=contact.spheres if hard else None,
        probes=contact.probes if hard else None,
        self_pairs=contact.self_pairs if hard else None,
    )
    # put from the host (jnp.asarray would compile a copy per leaf's shape)
    params = jax.device_put(solver_params(solve, setup.joints.names, untracked, setup.neutral_joints))
    grid = setup.terrain.grid
    return keypoints, params, Scene(grid=None if grid is None else jax.device_put(grid))


def profile_arguments(profile: RobotProfile) -> dict:
    """OmniRetargeter's keyword arguments from a RobotProfile (load_robot_config), on flat ground."""
    return dict(
        robot_urdf_path=profile.urdf_path,
        terrain_mesh_path=None,
        joint_mapping=profile.joint_mapping,
        robot_height=profile.robot_height,
        source_target_names=profile.source_target_names,
        height_estimation=profile.height_estimation,
        base_orientation=profile.base_orientation,
        retargeting=profile.retargeting,
        link_offset_config=profile.link_offset_config,
        target_offsets=profile.target_offsets,
    )


def from_profile(profile: RobotProfile, **overrides) -> OmniRetargeter:
    """An OmniRetargeter built from a RobotProfile (load_robot_config); keyword overrides win."""
    return OmniRetargeter(**{**profile_arguments(profile), **overrides})
