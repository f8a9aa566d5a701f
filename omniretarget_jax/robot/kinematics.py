"""Forward kinematics of the robot's tracked points and their Jacobians, on the device.

Configuration q (nq = 7 + DOF): base position (3), base quaternion wxyz (4), joint values (DOF).
Tangent vector dq (nv = 6 + DOF): base translation (3, world), base rotation (3, world frame),
joint increments (DOF). The retraction is

    retract(q, dq) = (p + dq[:3], exp(dq[3:6]) * quat, theta + dq[6:]).

A mapped point k is p_k = x_b + R_b o_k (body b = body_ids[k], body-frame offset o_k). Its
Jacobian columns: base translation I; base rotation -[p_k - p_base]_x; a hinge joint j that is
an ancestor of b: a_j x (p_k - anchor_j); a slide joint j: a_j.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ..rotations import quat_to_matrix
from .collision import toe_probes


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class BodyTree:
    """A robot's kinematic tree as frames in depth order, for batched forward kinematics.

    Frame 0 is the world, frame 1 the root body (its pose is the free joint's qpos). Every
    other body is one frame per joint (its first joint's frame in the parent body's last, each
    further joint's in the one before), or one frame with none; its pose is its last frame's.
    A frame f below the root has the pose (R_f, p_f) = (R_g, p_g) o (R_loc, p_loc) in its
    parent frame g, with its joint's value theta = q[qpos_index] - qpos0 (hinge: angle; slide:
    offset) entering as

        R_loc = A + sin(theta) S + (1 - cos(theta)) C
        p_loc = p0 + theta d + sin(theta) s + (1 - cos(theta)) c,

    A the fixed rotation, S = A K and C = A K^2 (K = [axis]_x, hinge), d = A axis (slide),
    s = -S anchor and c = -C anchor (a hinge rotates about its anchor): Rodrigues' formula with
    the constant parts made once. Frames below the root come in levels (level_sizes, depth
    2, 3, ...), parent: the parent's index in the level before. Shapes: G frames below the root.
    """

    fixed_rotation: jax.Array  # (G, 3, 3) A
    sin_rotation: jax.Array  # (G, 3, 3) S
    cos_rotation: jax.Array  # (G, 3, 3) C
    fixed_position: jax.Array  # (G, 3) p0
    slide_position: jax.Array  # (G, 3) d
    sin_position: jax.Array  # (G, 3) s
    cos_position: jax.Array  # (G, 3) c
    qpos_index: jax.Array  # (G,) int32 qpos address of the frame's joint (0 with none)
    qpos0: jax.Array  # (G,) the joint's reference value (0 with none, whose S, C, d, s, c are zero)
    parent: jax.Array  # (G,) int32 parent frame's index in the level before
    body_frame: jax.Array  # (nbody,) int32 each body's frame (0 the world, 1 the root, 2 + g)
    joint_parent: jax.Array  # (DOF,) int32 parent frame of each non-free joint's frame
    joint_anchor: jax.Array  # (DOF, 3) joint anchor in that parent frame, p0 + A anchor
    joint_axis: jax.Array  # (DOF, 3) joint axis in that parent frame, A axis
    level_sizes: tuple = field(metadata=dict(static=True), default=())


# The joint types a BodyTree takes below its free root.
HINGE, SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)


@dataclass(frozen=True)
class _Frame:
    """One frame below the root while a BodyTree is built: its depth, its parent frame's id
    (ids: 0 the world, 1 the root, 2 + position in body order), its joint (-1: none) and its
    fixed pose in the parent (A, p0)."""

    depth: int
    parent: int
    joint: int
    rotation: np.ndarray
    position: np.ndarray


def _frames(model: mujoco.MjModel) -> tuple[list[_Frame], np.ndarray]:
    """The frames below the root in body order (one per joint of a body, or one for a body
    without), and each body's last frame's id (nbody,)."""
    if model.njnt < 1 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("the robot model's first joint must be a free joint")
    root = int(model.jnt_bodyid[0])
    if model.body_parentid[root] != 0 or model.body_jntnum[root] != 1:
        raise ValueError("the free joint must be the only joint of a root body")
    frames: list[_Frame] = []
    body_frame = np.zeros(model.nbody, np.int64)
    body_frame[root] = 1
    depth = {0: 0, 1: 1}
    for body in range(1, model.nbody):
        if body == root:
            continue
        if model.body_parentid[body] == 0:
            raise ValueError(f"body {body} is a second child of the world: one root body only")
        parent = int(body_frame[model.body_parentid[body]])
        rotation = np.zeros(9)
        mujoco.mju_quat2Mat(rotation, np.asarray(model.body_quat[body], float))
        fixed = (rotation.reshape(3, 3), np.asarray(model.body_pos[body], float))
        first, count = int(model.body_jntadr[body]), int(model.body_jntnum[body])
        for joint in range(first, first + count) if count else [-1]:
            if joint >= 0 and model.jnt_type[joint] not in (HINGE, SLIDE):
                raise ValueError(f"joint {joint} is neither hinge nor slide")
            frame = 2 + len(frames)
            depth[frame] = depth[parent] + 1
            frames.append(_Frame(depth[frame], parent, joint, *fixed))
            parent, fixed = frame, (np.eye(3), np.zeros(3))
        body_frame[body] = parent
    return frames, body_frame


def _local_terms(model: mujoco.MjModel, frame: _Frame) -> dict:
    """A frame's constant parts of (R_loc, p_loc) (BodyTree's A, S, C, p0, d, s, c) and its
    joint's qpos address and reference value."""
    skew, slide, anchor, index, reference = np.zeros((3, 3)), np.zeros(3), np.zeros(3), 0, 0.0
    if frame.joint >= 0:
        axis, anchor = np.asarray(model.jnt_axis[frame.joint], float), np.asarray(model.jnt_pos[frame.joint], float)
        index = int(model.jnt_qposadr[frame.joint])
        reference = float(model.qpos0[index])
        if model.jnt_type[frame.joint] == HINGE:
            skew = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        else:
            slide = frame.rotation @ axis
    sin_rotation, cos_rotation = frame.rotation @ skew, frame.rotation @ skew @ skew
    return {
        "fixed_rotation": frame.rotation,
        "sin_rotation": sin_rotation,
        "cos_rotation": cos_rotation,
        "fixed_position": frame.position,
        "slide_position": slide,
        "sin_position": -sin_rotation @ anchor,
        "cos_position": -cos_rotation @ anchor,
        "qpos_index": index,
        "qpos0": reference,
    }


def make_body_tree(model: mujoco.MjModel) -> BodyTree:
    """The BodyTree of a model whose joint 0 is a free joint on its one root body (the only
    child of the world) and every other joint hinge or slide."""
    frames, body_frame = _frames(model)
    order = sorted(range(len(frames)), key=lambda g: frames[g].depth)  # stable: by depth
    new_id = {0: 0, 1: 1, **{2 + g: 2 + position for position, g in enumerate(order)}}
    sizes, level_start, parents = [], {}, []
    for position, g in enumerate(order):
        depth = frames[g].depth
        if not sizes or depth != frames[order[position - 1]].depth:
            sizes.append(0)
            level_start[depth] = position
        sizes[-1] += 1
        parent = new_id[frames[g].parent]
        parents.append(0 if parent == 1 else parent - 2 - level_start[depth - 1])
    terms = [_local_terms(model, frames[g]) for g in order]
    dofs = model.njnt - 1
    joint_parent, joint_anchor, joint_axis = np.zeros(dofs, np.int64), np.zeros((dofs, 3)), np.zeros((dofs, 3))
    for frame in frames:
        if frame.joint >= 1:
            joint_parent[frame.joint - 1] = new_id[frame.parent]
            joint_anchor[frame.joint - 1] = frame.position + frame.rotation @ model.jnt_pos[frame.joint]
            joint_axis[frame.joint - 1] = frame.rotation @ model.jnt_axis[frame.joint]
    dtype = np.asarray(model.body_pos).dtype
    shapes = {name: np.shape(value) for name, value in _local_terms(model, _Frame(2, 1, -1, np.eye(3), np.zeros(3))).items()}

    def column(name: str, kind=dtype) -> jax.Array:
        return jax.device_put(np.asarray([t[name] for t in terms], kind).reshape(len(terms), *shapes[name]))

    put = lambda values, kind: jax.device_put(np.asarray(values, kind))  # noqa: E731
    return BodyTree(
        **{name: column(name) for name in shapes if name != "qpos_index"},
        qpos_index=column("qpos_index", np.int32),
        parent=put(parents, np.int32),
        body_frame=put([new_id[int(f)] for f in body_frame], np.int32),
        joint_parent=put(joint_parent, np.int32),
        joint_anchor=put(joint_anchor, dtype),
        joint_axis=put(joint_axis, dtype),
        level_sizes=tuple(sizes),
    )


def _rotate(rotation: jax.Array, vector: jax.Array) -> jax.Array:
    """rotation (..., 3, 3) times vector (..., 3), written out (elementwise, fused)."""
    return sum(rotation[..., :, k] * vector[..., k, None] for k in range(3))


def _compose(outer: jax.Array, inner: jax.Array) -> jax.Array:
    """The product outer @ inner of rotations (..., 3, 3), written out."""
    return sum(outer[..., :, k, None] * inner[..., None, k, :] for k in range(3))


def body_poses(tree: BodyTree, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """World poses at configuration q (nq,): body positions (nbody, 3) and rotation matrices
    (nbody, 3, 3), joint anchors (DOF, 3) and axes (DOF, 3) (mujoco's xpos, xmat, xanchor,
    xaxis: a joint's in its parent frame, before it moves)."""
    angle = q[tree.qpos_index] - tree.qpos0
    sin, one_minus_cos = jnp.sin(angle), 1.0 - jnp.cos(angle)
    local_rotation = tree.fixed_rotation + sin[:, None, None] * tree.sin_rotation + one_minus_cos[:, None, None] * tree.cos_rotation
    local_position = (
        tree.fixed_position + angle[:, None] * tree.slide_position + sin[:, None] * tree.sin_position + one_minus_cos[:, None] * tree.cos_position
    )
    quat = q[3:7] / jnp.linalg.norm(q[3:7])
    rotations = [jnp.eye(3, dtype=q.dtype)[None], quat_to_matrix(quat)[None]]
    positions = [jnp.zeros((1, 3), q.dtype), q[None, :3]]
    start = 0
    for size in tree.level_sizes:
        level = slice(start, start + size)
        parent = tree.parent[level]
        outer, origin = rotations[-1][parent], positions[-1][parent]
        rotations.append(_compose(outer, local_rotation[level]))
        positions.append(origin + _rotate(outer, local_position[level]))
        start += size
    rotation, position = jnp.concatenate(rotations), jnp.concatenate(positions)
    joint_rotation = rotation[tree.joint_parent]
    anchors = position[tree.joint_parent] + _rotate(joint_rotation, tree.joint_anchor)
    axes = _rotate(joint_rotation, tree.joint_axis)
    return position[tree.body_frame], rotation[tree.body_frame], anchors, axes


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class KeypointModel:
    """What the solver needs of a robot: its kinematic tree and the points it tracks.

    The N body-fixed points are, in order: K mapped keypoints, S collision-sphere centres and
    P foot-sole probes. Shapes: DOF joints.
    """

    tree: BodyTree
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
    tree = make_body_tree(model)  # first: it checks the free root and the joint types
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
    pairs = np.sort(np.asarray(self_pairs if self_pairs is not None else [], np.int64).reshape(-1, 2), axis=1)
    put = jax.device_put  # a host array cast on the host: jnp.asarray compiles a copy per shape
    return KeypointModel(
        tree=tree,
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
    xpos, xmat, anchors, axes = body_poses(km.tree, q)
    points = xpos[km.body_ids] + _rotate(xmat[km.body_ids], km.offsets)
    moments = jnp.cross(axes, anchors - q[:3])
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
    xpos, xmat, _, _ = body_poses(km.tree, q)
    ids, offsets = km.body_ids[: km.num_keypoints], km.offsets[: km.num_keypoints]
    return xpos[ids] + _rotate(xmat[ids], offsets)
