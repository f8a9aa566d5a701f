"""The per-frame solve: damped Gauss-Newton on the tangent space, joint limits held exactly.

Energy of configuration q at one frame (mesh.py gives C, S):

    E(q) = |C (P(q) - S)|^2 + w_s |q - q_prev|^2 + w_o |log(R(q) R_t^T)|^2 + sum_j w_j theta_j^2

Each iteration linearises P(q + dq) ~ P(q) + J dq, solves (A + lambda I) dq = -b over the free
coordinates (a joint at a limit whose gradient pushes outward is held), scales dq to |dq| <=
max_step, retracts, clips the joints into their limits and keeps the step only if E decreased
(else lambda grows tenfold; it shrinks
tenfold after a kept step, never below `damping`). So E never increases and the limits hold exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel, forward
from ..rotations import quat_conjugate, quat_exp, quat_log, quat_multiply, quat_normalize
from .problem import SolverParams


def retract(q: jax.Array, dq: jax.Array) -> jax.Array:
    """q (nq,) moved by the tangent vector dq (nv,): base rotation updated in the world frame."""
    quat = quat_normalize(quat_multiply(quat_exp(dq[3:6]), q[3:7]))
    return jnp.concatenate([q[:3] + dq[:3], quat, q[7:] + dq[6:]])


def difference(q: jax.Array, q_ref: jax.Array) -> jax.Array:
    """Tangent vector (nv,) from q_ref to q: retract(q_ref, difference(q, q_ref)) = q."""
    rotation = quat_log(quat_multiply(q[3:7], quat_conjugate(q_ref[3:7])))
    return jnp.concatenate([q[:3] - q_ref[:3], rotation, q[7:] - q_ref[7:]])


def frame_energy(points, q, q_prev, targets, laplacian_sqrt, base_quat_target, params, smoothness):
    """E(q) for mapped points (K, 3) at q; smoothness is w_s (0 on the first frame)."""
    laplacian = jnp.sum(jnp.square(laplacian_sqrt @ (points - targets)))
    smooth = jnp.sum(jnp.square(difference(q, q_prev)))
    orientation = jnp.sum(jnp.square(quat_log(quat_multiply(q[3:7], quat_conjugate(base_quat_target)))))
    prior = jnp.sum(params.joint_prior * jnp.square(q[7:]))
    return laplacian + smoothness * smooth + params.orientation * orientation + prior


def solve_frame(
    km: KeypointModel,
    params: SolverParams,
    targets: jax.Array,
    laplacian_sqrt: jax.Array,
    base_quat_target: jax.Array,
    q_start: jax.Array,
    q_prev: jax.Array,
    smoothness: jax.Array,
    iterations: jax.Array,
) -> tuple[jax.Array, dict]:
    """Solve one frame from q_start (nq,); returns q (nq,) and diagnostics.

    Diagnostics: energy_initial, energy (final), accepted (steps kept).
    """

    def energy(points, q):
        return frame_energy(points, q, q_prev, targets, laplacian_sqrt, base_quat_target, params, smoothness)

    num_joints = q_start.shape[0] - 7
    nv = num_joints + 6

    def step(i, carry):
        q, e, points, jac, lam, accepted, e_initial = carry
        jl = jnp.einsum("kl,ldv->kdv", laplacian_sqrt, jac).reshape(-1, nv)
        rl = (laplacian_sqrt @ (points - targets)).reshape(-1)
        diff = difference(q, q_prev)
        orient = quat_log(quat_multiply(q[3:7], quat_conjugate(base_quat_target)))
        diag = smoothness * jnp.ones(nv)
        diag = diag.at[3:6].add(params.orientation).at[6:].add(params.joint_prior)
        a = jl.T @ jl + jnp.diag(diag)
        b = jl.T @ rl + smoothness * diff
        b = b.at[3:6].add(params.orientation * orient).at[6:].add(params.joint_prior * q[7:])
        theta = q[7:]
        held = ((theta <= km.lower) & (b[6:] > 0)) | ((theta >= km.upper) & (b[6:] < 0))
        free = jnp.concatenate([jnp.ones(6, bool), ~held]).astype(a.dtype)
        a_free = a * free[:, None] * free[None, :] + jnp.diag(1.0 - free) + lam * jnp.eye(nv)
        dq = -jnp.linalg.solve(a_free, b * free)
        norm = jnp.linalg.norm(dq)
        dq = dq * jnp.minimum(1.0, params.max_step / jnp.maximum(norm, 1e-12)) * (i > 0)
        q_new = retract(q, dq)
        q_new = q_new.at[7:].set(jnp.clip(q_new[7:], km.lower, km.upper))
        points_new, jac_new = forward(km, q_new)
        e_new = energy(points_new, q_new)
        better = (e_new < e * (1.0 - 1e-5)) | (i == 0)
        pick = lambda new, old: jnp.where(better, new, old)  # noqa: E731
        return (
            pick(q_new, q),
            pick(e_new, e),
            pick(points_new, points),
            pick(jac_new, jac),
            jnp.where(better, jnp.maximum(lam * 0.1, params.damping), lam * 10.0),
            accepted + (better & (i > 0)).astype(jnp.int32),
            jnp.where(i == 0, e_new, e_initial),
        )

    # Iteration 0 only evaluates q_start (dq = 0), so forward() appears once in the program.
    num_points = targets.shape[0]
    dtype = q_start.dtype
    carry = (
        q_start,
        jnp.asarray(jnp.inf, dtype),
        jnp.zeros((num_points, 3), dtype),
        jnp.zeros((num_points, 3, nv), dtype),
        jnp.asarray(params.damping, dtype),
        jnp.int32(0),
        jnp.asarray(0.0, dtype),
    )
    q, e, *_, accepted, e_initial = jax.lax.fori_loop(0, iterations + 1, step, carry)
    return q, {"energy_initial": e_initial, "energy": e, "accepted": accepted}
