"""Tracking error of retargeted clips, shared by the robot-profile, make-profile and
robot-model-override tests.

Tracking error: per frame and mapped point, the distance between the robot's point
(robot.kinematics.positions at the solved qpos) and its scaled, grounded source target.
Results are cached per (profile, robot model, clip) for the whole test session, and so is the
solver of each robot in the run's compile cache, so each robot's solver is compiled once however
many test modules use it.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from omniretarget_jax.demo import demo_motion, t_pose
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot.kinematics import positions
from omniretarget_jax.robot.profile import load_robot_config

ROBOT_MODELS = Path(__file__).resolve().parents[1] / "robot_models"
DEMO_SECONDS = 2.0  # 60 frames: the 64-frame bucket of the session G1 retargeter (conftest.py)
STILL_FRAMES = 60  # the T-pose clip in the demo clip's bucket: one compiled solver serves both


def shipped_profiles() -> list[Path]:
    """Every shipped profile, robot_models/<robot>/<robot>.json."""
    return sorted(ROBOT_MODELS.glob("*/*.json"))


G1_PROFILE = str(ROBOT_MODELS / "unitree_g1" / "unitree_g1.json")


def retargeter(profile: str, robot_model: str | None = None):
    """The OmniRetargeter of a profile file (optionally with another model file). The shipped
    G1's is kept for the session (conftest.py's g1_retargeter); of the others the last two are
    kept (each holds its compiled solvers, 0.2-0.4 GB), and one built again loads its solver
    from the run's compile cache."""
    if profile == G1_PROFILE and robot_model is None:
        return _g1_retargeter()
    return _retargeter(profile, robot_model)


@functools.cache
def _g1_retargeter():
    return from_profile(load_robot_config(G1_PROFILE))


@functools.lru_cache(maxsize=2)
def _retargeter(profile: str, robot_model: str | None):
    return from_profile(load_robot_config(profile, robot_model=robot_model))


@functools.cache
def clip_errors(profile: str, clip: str, robot_model: str | None = None):
    """(result, tracking errors (T, K) in metres) of clip "demo" (demo_motion of DEMO_SECONDS)
    or "t_pose" (t_pose of STILL_FRAMES frames; a still pose, so its errors per frame are those
    of the default 30-frame t_pose())."""
    motion = demo_motion(duration=DEMO_SECONDS) if clip == "demo" else t_pose(num_frames=STILL_FRAMES)
    rt = retargeter(profile, robot_model)
    result = rt.retarget(motion)
    return result, tracking_errors(rt, result)


_batch_positions = jax.jit(jax.vmap(positions, in_axes=(None, 0)))  # one program per robot, not op by op


def mapped_points(rt, qpos: np.ndarray) -> np.ndarray:
    """(T, K, 3) the robot's mapped points at qpos (T, nq) (the solver's float32 kinematics)."""
    return np.asarray(_batch_positions(rt.keypoints, jnp.asarray(qpos, jnp.float32)))


def tracking_errors(rt, result) -> np.ndarray:
    """(T, K) distances between the robot's mapped points and the clip's targets."""
    points = mapped_points(rt, result.qpos)
    return np.linalg.norm(points - np.asarray(result.prepared.problem.targets), axis=-1)
