"""Self-penetration between non-adjacent robot bodies, by MuJoCo's collision detection on the
robot's own collision geoms.

Pairs: every two collision geoms (robot.collision.collision_geom_ids) on bodies that are not
adjacent (robot.collision.adjacent_body_pairs: welded together, or parent and child across one
joint), leaving out the pairs that already overlap at the default pose (a property of the
model, not of the motion). Per frame, mujoco.mj_collision reports the penetrating pairs and
their signed distance (negative: depth along the contact normal); MuJoCo collides meshes as
their convex hulls, so a concave mesh's depth can be overstated. The frame's self-contact
distance is the least of them, 0 when no pair touches.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import mujoco
import numpy as np

from ..robot.collision import adjacent_body_pairs, collision_geom_ids, default_pose_data


@dataclass(frozen=True)
class SelfCollisionModel:
    """A copy of the robot model in which exactly the collision geoms collide, and the geom
    pairs (a < b) that count: allowed (G, G) bool over geom ids."""

    model: mujoco.MjModel
    allowed: np.ndarray

    @property
    def pair_count(self) -> int:
        return int(np.triu(self.allowed).sum())


def _contacts(data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Geom pairs (C, 2) (a < b) and signed distances (C,) of the penetrating contacts."""
    geoms = np.sort(np.asarray(data.contact.geom, dtype=np.int64).reshape(-1, 2), axis=1)
    dist = np.asarray(data.contact.dist, dtype=np.float64).reshape(-1)
    return geoms[dist < 0], dist[dist < 0]


def self_collision_model(model: mujoco.MjModel) -> SelfCollisionModel:
    """The self-collision model of a robot (rules in the module docstring)."""
    colliding = copy.copy(model)
    geoms = collision_geom_ids(model)
    colliding.geom_contype[:] = 0
    colliding.geom_conaffinity[:] = 0
    colliding.geom_contype[geoms] = 1
    colliding.geom_conaffinity[geoms] = 1
    colliding.geom_margin[:] = 0.0
    colliding.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    adjacent = adjacent_body_pairs(model)
    body = model.geom_bodyid
    allowed = np.zeros((model.ngeom, model.ngeom), dtype=bool)
    for i, a in enumerate(geoms):
        for b in geoms[i + 1 :]:
            pair = (min(body[a], body[b]), max(body[a], body[b]))
            allowed[a, b] = allowed[b, a] = body[a] != body[b] and pair not in adjacent
    rest = default_pose_data(model)
    rest_data = mujoco.MjData(colliding)
    rest_data.qpos[:] = rest.qpos
    mujoco.mj_kinematics(colliding, rest_data)
    mujoco.mj_collision(colliding, rest_data)
    touching, _ = _contacts(rest_data)
    allowed[touching[:, 0], touching[:, 1]] = allowed[touching[:, 1], touching[:, 0]] = False
    return SelfCollisionModel(colliding, allowed)


def self_contact_distance(checker: SelfCollisionModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of qpos (T, nq): the least signed distance (T,) of the counted geom pairs
    (<= 0; 0 when none touches) and that pair's geom ids (T, 2) (-1 when none)."""
    _, _, distance, pairs = poses_and_self_contact(checker, qpos)
    return distance, pairs


def poses_and_self_contact(
    checker: SelfCollisionModel, qpos: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One pass of MuJoCo over qpos (T, nq), one mj_kinematics per frame serving both: the
    world positions (T, nbody, 3) and rotation matrices (T, nbody, 3, 3) of every body (as
    robot.bodies.body_frames; the self-collision model's kinematics are the robot's) and
    self_contact_distance's (T,) distances and (T, 2) geom pairs."""
    qpos = np.asarray(qpos, dtype=np.float64)
    model = checker.model
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}), got {qpos.shape}")
    data = mujoco.MjData(model)
    frames = len(qpos)
    xpos = np.empty((frames, model.nbody, 3))
    xmat = np.empty((frames, model.nbody, 9))
    distance = np.zeros(frames)
    pairs = np.full((frames, 2), -1, dtype=np.int64)
    allowed = checker.allowed
    for t in range(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        xpos[t] = data.xpos
        xmat[t] = data.xmat
        mujoco.mj_collision(model, data)
        if not data.ncon:  # most frames: no contact at all
            continue
        geoms, dist = _contacts(data)
        counted = allowed[geoms[:, 0], geoms[:, 1]]
        if counted.any():
            deepest = np.argmin(np.where(counted, dist, np.inf))
            distance[t], pairs[t] = dist[deepest], geoms[deepest]
    return xpos, xmat.reshape(frames, model.nbody, 3, 3), distance, pairs
