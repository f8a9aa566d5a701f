"""SMPL-X skeleton forward kinematics in JAX: joint positions and orientations, no mesh.

Rest joints depend linearly on the shape: J(betas) = J_regressor @ (v_template + shapedirs @
betas) (+ exprdirs @ expression), so the regressor is applied once on the host to v_template and
to the blend shapes, and the device only computes joint_template + joint_shapedirs @ betas (55, 3).

Pose: per joint a local axis-angle rotation (..., 55, 3) in SMPL-X order: root (0), body 1-21,
jaw 22, eyes 23-24, left hand 25-39, right hand 40-54. Each joint rotates its subtree about its
own rest position; the root rotates about the pelvis rest joint J0, and `trans` is added after,
so the world pelvis is J0(betas) + trans. Hand poses are taken as full axis-angle rotations as
given (no PCA, no hand mean added: AMASS's convention).

Frames: the rest skeleton lives in the SMPL-X body frame (+Y up); the root rotation maps it to
the world frame of the motion (AMASS: +Z up), so outputs are in that world frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from omniretarget_jax.body.smplx_model import SmplxModel
from omniretarget_jax.rotations import quat_exp, quat_multiply, quat_normalize

NUM_BODY_JOINTS = 21  # pose_body joints 1..21 (the root excluded)
NUM_HAND_JOINTS = 15


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SmplxSkeleton:
    """Shape-dependent rest skeleton of an SMPL-X model (a pytree; parents are static).

    joint_template (55, 3), joint_shapedirs (55, 3, S), joint_exprdirs (55, 3, E),
    parents: 55 ints, -1 for the root, each parent before its child.
    """

    joint_template: jax.Array
    joint_shapedirs: jax.Array
    joint_exprdirs: jax.Array
    parents: tuple[int, ...] = field(metadata=dict(static=True))

    @property
    def num_betas(self) -> int:
        return int(self.joint_shapedirs.shape[-1])

    @property
    def num_expression_coeffs(self) -> int:
        return int(self.joint_exprdirs.shape[-1])


def skeleton_from_model(model: SmplxModel) -> SmplxSkeleton:
    """Apply the model's J_regressor (dense or scipy sparse) to v_template and blend shapes."""

    def regress(values: np.ndarray) -> np.ndarray:
        """(V, 3, K) or (V, 3) -> (55, 3, K) or (55, 3)."""
        flat = values.reshape(values.shape[0], -1)
        joints = np.asarray(model.j_regressor @ flat, dtype=np.float64)
        return joints.reshape((joints.shape[0],) + values.shape[1:])

    return SmplxSkeleton(
        joint_template=jnp.asarray(regress(model.v_template)),
        joint_shapedirs=jnp.asarray(regress(model.shapedirs)),
        joint_exprdirs=jnp.asarray(regress(model.exprdirs)),
        parents=tuple(int(p) for p in model.parents),
    )


def rodrigues(rotvec: jax.Array) -> jax.Array:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3); smooth at zero angle.

    R = I + a K + b K^2 with K the cross-product matrix of rotvec, a = sin(t)/t and
    b = (1 - cos(t))/t^2 (their Taylor series near t = 0).
    """
    x, y, z = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    angle_sq = x * x + y * y + z * z
    small = angle_sq < 1e-12
    safe_sq = jnp.where(small, 1.0, angle_sq)
    angle = jnp.sqrt(safe_sq)
    a = jnp.where(small, 1.0 - angle_sq / 6.0, jnp.sin(angle) / angle)
    b = jnp.where(small, 0.5 - angle_sq / 24.0, (1.0 - jnp.cos(angle)) / safe_sq)
    zero = jnp.zeros_like(x)
    k = jnp.stack(
        [
            jnp.stack([zero, -z, y], axis=-1),
            jnp.stack([z, zero, -x], axis=-1),
            jnp.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )
    eye = jnp.eye(3, dtype=k.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def full_pose(
    root_orient: jax.Array,
    pose_body: jax.Array,
    pose_jaw: jax.Array | None = None,
    pose_eye: jax.Array | None = None,
    pose_hand: jax.Array | None = None,
) -> jax.Array:
    """Local axis-angle rotations (..., 55, 3) from the SMPL-X pose parts (zeros where None).

    root_orient (..., 3), pose_body (..., 63), pose_jaw (..., 3), pose_eye (..., 6): left then
    right eye, pose_hand (..., 90): left hand (45) then right hand (45).
    """
    root_orient = jnp.asarray(root_orient)
    batch = root_orient.shape[:-1]

    def part(values, size: int) -> jax.Array:
        if values is None:
            return jnp.zeros(batch + (size, 3), dtype=root_orient.dtype)
        return jnp.asarray(values).reshape(batch + (size, 3))

    return jnp.concatenate(
        [
            root_orient.reshape(batch + (1, 3)),
            part(pose_body, NUM_BODY_JOINTS),
            part(pose_jaw, 1),
            part(pose_eye, 2),
            part(pose_hand, 2 * NUM_HAND_JOINTS),
        ],
        axis=-2,
    )


def _fit(values: jax.Array | None, length: int, dtype) -> jax.Array:
    """values (N,) as (length,): the first `length`, zero-padded (shapes are static)."""
    if values is None:
        return jnp.zeros((length,), dtype=dtype)
    values = jnp.asarray(values, dtype=dtype).reshape(-1)[:length]
    return jnp.pad(values, (0, length - values.shape[0]))


@jax.jit
def rest_joints(
    skeleton: SmplxSkeleton, betas: jax.Array | None = None, expression: jax.Array | None = None
) -> jax.Array:
    """Rest joints (55, 3) in the body frame: J_regressor @ shaped rest mesh.

    betas (N,) and expression (M,) are cut or zero-padded to the model's component counts.
    """
    dtype = skeleton.joint_template.dtype
    joints = skeleton.joint_template + skeleton.joint_shapedirs @ _fit(
        betas, skeleton.num_betas, dtype
    )
    if skeleton.num_expression_coeffs:
        joints = joints + skeleton.joint_exprdirs @ _fit(
            expression, skeleton.num_expression_coeffs, dtype
        )
    return joints


@jax.jit
def forward_kinematics(
    skeleton: SmplxSkeleton,
    pose: jax.Array,
    betas: jax.Array | None = None,
    trans: jax.Array | None = None,
    expression: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """World joint positions (..., 55, 3) and orientations, unit quaternions wxyz (..., 55, 4).

    pose (..., 55, 3): local axis-angle rotations (see full_pose); betas (N,), expression (M,):
    shared by all frames; trans (..., 3): added to every joint after the root rotation.
    Joint j > 0, in index order (parents come first): R_j = R_parent @ exp(pose_j),
    p_j = p_parent + R_parent @ (J_j - J_parent); the root stays at p_0 = J_0 (it rotates about
    its rest joint).
    """
    pose = jnp.asarray(pose, dtype=skeleton.joint_template.dtype)
    flat = pose.reshape((-1,) + pose.shape[-2:])  # (B, 55, 3)
    rest = rest_joints(skeleton, betas, expression)  # (55, 3)
    parents = jnp.asarray(skeleton.parents)
    rots = rodrigues(flat)  # (B, 55, 3, 3): local, then world once a joint's step has run
    quats = quat_exp(flat)  # (B, 55, 4): likewise
    positions = jnp.broadcast_to(rest, flat.shape)  # (B, 55, 3)

    def step(carry, joint):
        positions, rots, quats = carry
        parent = parents[joint]
        bone = rest[joint] - rest[parent]  # (3,) in the parent's rest frame
        positions = positions.at[:, joint].set(positions[:, parent] + rots[:, parent] @ bone)
        rots = rots.at[:, joint].set(rots[:, parent] @ rots[:, joint])
        quats = quats.at[:, joint].set(quat_multiply(quats[:, parent], quats[:, joint]))
        return (positions, rots, quats), None

    joints = jnp.arange(1, len(skeleton.parents))
    (positions, _, quats), _ = jax.lax.scan(step, (positions, rots, quats), joints)
    positions = positions.reshape(pose.shape)
    quats = quat_normalize(quats).reshape(pose.shape[:-1] + (4,))
    if trans is not None:
        positions = positions + jnp.asarray(trans, dtype=positions.dtype)[..., None, :]
    return positions, quats


def world_orientations(pose: jax.Array, parents) -> jax.Array:
    """World orientations wxyz (..., K, 4) of the first K = len(parents) joints of a pose.

    pose (..., >= K, 3) local axis-angle rotations; parents (K,) with -1 for the root, each
    parent before its child. Needs no body model: orientations depend only on the tree.
    """
    return _world_orientations(jnp.asarray(pose), tuple(int(p) for p in parents))


@partial(jax.jit, static_argnums=1)
def _world_orientations(pose: jax.Array, parents: tuple[int, ...]) -> jax.Array:
    pose = pose[..., : len(parents), :]
    quats = quat_exp(pose.reshape((-1,) + pose.shape[-2:]))  # (B, K, 4)
    parent_of = jnp.asarray(parents)

    def step(quats, joint):
        update = quat_multiply(quats[:, parent_of[joint]], quats[:, joint])
        return quats.at[:, joint].set(update), None

    quats, _ = jax.lax.scan(step, quats, jnp.arange(1, len(parents)))
    return quat_normalize(quats).reshape(pose.shape[:-1] + (4,))
