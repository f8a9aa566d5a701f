"""World poses of every robot body along a trajectory, by MuJoCo forward kinematics (host).

For each row q (nq,) of a trajectory, mujoco.mj_kinematics gives every body's world position
x_b (3,) and orientation quaternion r_b (4,) wxyz. The world body (id 0) is left out, so body
i of the output is MuJoCo body i + 1 and the first one is the root: x_0 = q[:3], r_0 = q[3:7].
"""

from __future__ import annotations

import mujoco
import numpy as np


def body_poses(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (T, B, 3) and unit quaternions (T, B, 4) wxyz of the B robot bodies in the
    world frame for configurations qpos (T, nq), B = nbody - 1 (robot.model.body_names(model)[1:] order)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}) for this robot, got {qpos.shape}")
    data = mujoco.MjData(model)
    positions = np.empty((len(qpos), model.nbody - 1, 3))
    quaternions = np.empty((len(qpos), model.nbody - 1, 4))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        positions[t] = data.xpos[1:]
        quaternions[t] = data.xquat[1:]
    quaternions /= np.linalg.norm(quaternions, axis=-1, keepdims=True)
    return positions, quaternions
