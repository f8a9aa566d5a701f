"""World poses of every robot body along a trajectory, by MuJoCo forward kinematics (host).

For each row q (nq,) of a trajectory, mujoco.mj_kinematics gives every body's world position
x_b (3,), orientation quaternion r_b (4,) wxyz and rotation matrix R_b (3, 3). body_frames
indexes them by MuJoCo body id (0 is the world body); body_poses leaves the world body out, so
body i of its output is MuJoCo body i + 1 and the first one is the root: x_0 = q[:3], r_0 = q[3:7].
"""

from __future__ import annotations

import mujoco
import numpy as np


def body_frames(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (T, nbody, 3), unit quaternions wxyz (T, nbody, 4) and rotation matrices
    (T, nbody, 3, 3) of every body, by MuJoCo body id, in the world frame for
    configurations qpos (T, nq)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}) for this robot, got {qpos.shape}")
    data = mujoco.MjData(model)
    xpos = np.empty((len(qpos), model.nbody, 3))
    xquat = np.empty((len(qpos), model.nbody, 4))
    xmat = np.empty((len(qpos), model.nbody, 3, 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        xpos[t] = data.xpos
        xquat[t] = data.xquat
        xmat[t] = data.xmat.reshape(-1, 3, 3)
    xquat /= np.linalg.norm(xquat, axis=-1, keepdims=True)
    return xpos, xquat, xmat


def body_poses(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T, B, 3) and unit quaternions (T, B, 4) wxyz of the B robot bodies in the
    world frame for configurations qpos (T, nq), B = nbody - 1 (robot.model.body_names(model)[1:] order)."""
    xpos, xquat, _ = body_frames(model, qpos)
    return xpos[:, 1:], xquat[:, 1:]
