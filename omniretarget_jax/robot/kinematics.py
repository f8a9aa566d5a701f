"""Forward kinematics of the robot's tracked points and their Jacobians, on the device (MJX).

Configuration q (nq = 7 + DOF): base position (3), base quaternion wxyz (4), joint values (DOF).
Tangent vector dq (nv = 6 + DOF): base translation (3, world), base rotation (3, world frame),
joint increments (DOF). The retraction is

    retract(q, dq) = (p + dq[:3], exp(dq[3:6]) * quat, theta + dq[6:]).

A mapped point k is p_k = x_b + R_b o_k (body b = body_ids[k], body-frame offset o_k). Its
Jacobian columns: base translation I; base rotation -[p_k - p_base]_x; a hinge joint j that is
an ancestor of b: a_j x (p_k - anchor_j); a slide joint j: a_j.
"""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .collision import toe_probes


def import_mjx():
    """`mujoco.mjx`, its import-time stdout notices discarded.

    mujoco-mjx prints `Failed to import warp: ...` (and `mujoco_warp`) on stdout when NVIDIA Warp
    is missing; the JAX backend used here does not need it, and the command line's stdout carries
    only what the project means to say.
    """
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


mjx = import_mjx()


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class KeypointModel:
    """What the solver needs of a robot: its MJX model and the points it tracks.

    The N body-fixed points are, in order: K mapped keypoints, S collision-sphere centres and
    P foot-sole probes. Shapes: DOF joints.
    """

    mjx_model: mjx.Model
    body_ids: jax.Array  # (N,) int32 body of each point
    offsets: jax.Array  # (N, 3) body-frame offset of each point
    ancestors: jax.Array  # (N, DOF) 1.0 where joint j moves point n
    is_hinge: jax.Array  # (DOF,) 1.0 for hinge joints, 0.0 for slide joints
    lower: jax.Array  # (DOF,) joint lower limits
    upper: jax.Array  # (DOF,) joint upper limits
    sphere_radii: jax.Array  # (S,) collision-sphere radii
    probe_foot: jax.Array  # (P,) int32 foot (0 left, 1 right) of each sole probe
    probe_toe: jax.Array  # (P,) 1.0 for a foot's toe probes: its two farthest forward (+x), else 0.0
    self_pairs: jax.Array  # (Q,) int32 flat indices i S + j (i < j) of the sphere pairs tested for self-collision
    num_keypoints: int = field(metadata=dict(static=True), default=0)
    num_spheres: int = field(metadata=dict(static=True), default=0)


def make_keypoint_model(
    model: mujoco.MjModel,
    body_names: list[str],
    offsets: np.ndarray | None = None,
    spheres=None,
    probes: list[tuple[str, int, np.ndarray]] | None = None,
    self_pairs: np.ndarray | None = None,
) -> KeypointModel:
    """Build the KeypointModel for the named bodies (K,) with body-frame offsets (K, 3).

    spheres: robot.collision.RobotSpheres (S spheres) or None; probes: (body name, foot index,
    (P_f, 3) body-frame points) per foot, or None; self_pairs: (Q, 2) sphere index pairs.
    The model's first joint must be a free joint on its root body and the others hinge or
    slide (robot.model.load_robot_model guarantees this).
    """
    if model.njnt < 1 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("the robot model's first joint must be a free joint")
    body_ids = []
    for name in body_names:
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body_id < 0:
            raise ValueError(f"robot body {name!r} is not in the model")
        body_ids.append(body_id)
    if offsets is None:
        offsets = np.zeros((len(body_ids), 3))
    if np.shape(offsets) != (len(body_ids), 3):
        raise ValueError(f"offsets must have shape ({len(body_ids)}, 3) for {len(body_ids)} bodies, got {np.shape(offsets)}")
    point_bodies = list(body_ids)
    point_offsets = [np.asarray(offsets, dtype=float).reshape(-1, 3)]
    radii = np.zeros(0)
    if spheres is not None:
        point_bodies += [int(b) for b in np.asarray(spheres.body_ids)]
        point_offsets.append(np.asarray(spheres.centers, dtype=float).reshape(-1, 3))
        radii = np.asarray(spheres.radii, dtype=float)
    probe_foot, probe_toe = [], []
    for name, foot, points in probes or []:
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body_id < 0:
            raise ValueError(f"foot body {name!r} is not in the model")
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        point_bodies += [body_id] * len(points)
        point_offsets.append(points)
        probe_foot += [foot] * len(points)
        toes = np.zeros(len(points))
        toes[toe_probes(points)] = 1.0
        probe_toe += toes.tolist()
    joints = range(1, model.njnt)
    ancestors = np.zeros((len(point_bodies), model.njnt - 1))
    for k, body_id in enumerate(point_bodies):
        chain = set()
        b = body_id
        while b > 0:
            chain.add(b)
            b = model.body_parentid[b]
        for j in joints:
            ancestors[k, j - 1] = float(model.jnt_bodyid[j] in chain)
    is_hinge = np.array([model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in joints], float)
    limited = np.array([bool(model.jnt_limited[j]) for j in joints], dtype=bool)
    ranges = np.array([model.jnt_range[j] for j in joints]).reshape(-1, 2)
    lower = np.where(limited, ranges[:, 0], -np.inf)
    upper = np.where(limited, ranges[:, 1], np.inf)
    kinematic = _kinematics_only(model)
    pairs = np.sort(np.asarray(self_pairs if self_pairs is not None else [], np.int64).reshape(-1, 2), axis=1)
    put = jax.device_put  # a host array cast on the host: jnp.asarray compiles a copy per shape
    return KeypointModel(
        mjx_model=mjx.put_model(kinematic),
        body_ids=put(np.asarray(point_bodies, dtype=np.int32)),
        offsets=put(np.concatenate(point_offsets, axis=0)),
        ancestors=put(ancestors),
        is_hinge=put(is_hinge),
        lower=put(lower),
        upper=put(upper),
        sphere_radii=put(radii),
        probe_foot=put(np.asarray(probe_foot, dtype=np.int32)),
        probe_toe=put(np.asarray(probe_toe, dtype=float)),
        self_pairs=put((pairs[:, 0] * len(radii) + pairs[:, 1]).astype(np.int32)),
        num_keypoints=len(body_ids),
        num_spheres=len(radii),
    )


def _kinematics_only(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy with contacts off: MJX rejects some geom pairs that kinematics never needs."""
    kinematic = copy.copy(model)
    kinematic.geom_contype[:] = 0
    kinematic.geom_conaffinity[:] = 0
    return kinematic


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class PointKinematics:
    """All N points (N, 3) at a configuration, with what their Jacobians need: the base
    position (3,), the world joint axes a_j (DOF, 3) and their moments about the base
    m_j = a_j x (anchor_j - base) (DOF, 3)."""

    points: jax.Array
    base: jax.Array
    axes: jax.Array
    moments: jax.Array


def point_kinematics(km: KeypointModel, q: jax.Array) -> PointKinematics:
    """PointKinematics of all km's points at configuration q (nq,)."""
    data = mjx.kinematics(km.mjx_model, mjx.make_data(km.mjx_model).replace(qpos=q))
    points = data.xpos[km.body_ids] + jnp.einsum("kij,kj->ki", data.xmat[km.body_ids], km.offsets)
    axes = data.xaxis[1:]  # (DOF, 3)
    moments = jnp.cross(axes, data.xanchor[1:] - q[:3])
    return PointKinematics(points, q[:3], axes, moments)


def directional_jacobian(
    km: KeypointModel, kin: PointKinematics, points: jax.Array, ancestors: jax.Array, directions: jax.Array
) -> jax.Array:
    """Rows n_r^T J(p_r) (R, nv) of the Jacobians of points p_r (R, 3) along directions n_r
    (R, 3); ancestors (R, DOF) are the points' rows of km.ancestors. With r = p - base:

        base translation: n;  base rotation: r x n;
        hinge j: n . (a_j x (p - anchor_j)) = a_j . (r x n) - n . m_j;  slide j: n . a_j,

    so the joint columns are one product [r x n, n] (R, 6) x W (6, DOF), W = [h a^T; (1 - h) a^T
    - h m^T] with h the hinge flags: no (R, 3, nv) Jacobian is formed.
    """
    rotation = jnp.cross(points - kin.base, directions)
    hinge = km.is_hinge[:, None]
    weights = jnp.concatenate([hinge * kin.axes, (1.0 - hinge) * kin.axes - hinge * kin.moments], axis=1)  # (DOF, 6)
    joints = ancestors * (jnp.concatenate([rotation, directions], axis=1) @ weights.T)
    return jnp.concatenate([directions, rotation, joints], axis=1)


def point_jacobian(km: KeypointModel, kin: PointKinematics, points: jax.Array, ancestors: jax.Array) -> jax.Array:
    """Jacobians (R, 3, nv) of points (R, 3) with ancestors (R, DOF): directional_jacobian
    along the three world axes."""
    r = points.shape[0]
    directions = jnp.tile(jnp.eye(3, dtype=points.dtype), (r, 1))  # (3R, 3)
    rows = directional_jacobian(km, kin, jnp.repeat(points, 3, axis=0), jnp.repeat(ancestors, 3, axis=0), directions)
    return rows.reshape(r, 3, -1)


def forward_points(km: KeypointModel, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """All N points (N, 3) and their Jacobian (N, 3, nv) at configuration q (nq,)."""
    kin = point_kinematics(km, q)
    return kin.points, point_jacobian(km, kin, kin.points, km.ancestors)


def forward(km: KeypointModel, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mapped keypoints (K, 3) and their Jacobian (K, 3, nv) at configuration q (nq,)."""
    points, jacobian = forward_points(km, q)
    return points[: km.num_keypoints], jacobian[: km.num_keypoints]


def positions(km: KeypointModel, q: jax.Array) -> jax.Array:
    """Mapped keypoints (K, 3) at configuration q (nq,)."""
    data = mjx.kinematics(km.mjx_model, mjx.make_data(km.mjx_model).replace(qpos=q))
    ids, offsets = km.body_ids[: km.num_keypoints], km.offsets[: km.num_keypoints]
    return data.xpos[ids] + jnp.einsum("kij,kj->ki", data.xmat[ids], offsets)
