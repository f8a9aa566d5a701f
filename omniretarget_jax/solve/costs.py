"""The frame objective as residual terms: each cost gives its residual r, its weight w and its
Jacobian dr/ddq from one definition, so that its value and its Gauss-Newton model agree:

    E(q) = sum_terms e(r),   e(r) = sum r^2 (w None), w sum r^2 (w scalar), sum w r^2 (w (n,)),

and the model E(q + dq) ~ E + 2 b.dq + dq.A dq with b = sum J^T (w r), A = sum J^T diag(w) J.
A term's Jacobian is either dense rows J (n, nv) or the identity on the tangent coordinates
[start, start + n) (rows None), which the normal equations add on their diagonal.

A new cost is one function (CostContext) -> Residual appended to COSTS.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..rotations import quat_conjugate, quat_exp, quat_log, quat_multiply, quat_normalize


def retract(q: jax.Array, dq: jax.Array) -> jax.Array:
    """q (nq,) moved by the tangent vector dq (nv,): base rotation updated in the world frame."""
    quat = quat_normalize(quat_multiply(quat_exp(dq[3:6]), q[3:7]))
    return jnp.concatenate([q[:3] + dq[:3], quat, q[7:] + dq[6:]])


def difference(q: jax.Array, q_ref: jax.Array) -> jax.Array:
    """Tangent vector (nv,) from q_ref to q: retract(q_ref, difference(q, q_ref)) = q."""
    rotation = quat_log(quat_multiply(q[3:7], quat_conjugate(q_ref[3:7])))
    return jnp.concatenate([q[:3] - q_ref[:3], rotation, q[7:] - q_ref[7:]])


class CostContext(NamedTuple):
    """What a cost sees at an iterate: q (nq,), q_prev (nq,) the previous frame's solution,
    keypoints (K, 3) at q and their Jacobian (K, 3, nv), the frame's FrameData, the
    SolverParams and smoothness w_s of this pass (0 on the first frame)."""

    q: jax.Array
    q_prev: jax.Array
    keypoints: jax.Array
    jacobian: jax.Array
    frame: object
    params: object
    smoothness: jax.Array


class Residual(NamedTuple):
    """A residual r (any shape, n entries) with weight w (None: 1; scalar; or r's shape) and
    Jacobian rows (r's shape + (nv,)), or with rows None the identity on the tangent
    coordinates [start, start + n)."""

    value: jax.Array
    weight: jax.Array | None = None
    rows: jax.Array | None = None
    start: int = 0


def interaction_mesh(c: CostContext) -> Residual:
    """r = C (P(q) - S) (K, 3), J = C dP/dq: the interaction-mesh (Laplacian) energy."""
    laplacian = c.frame.laplacian_sqrt
    return Residual(laplacian @ (c.keypoints - c.frame.targets), rows=jnp.einsum("kl,ldv->kdv", laplacian, c.jacobian))


def smoothness(c: CostContext) -> Residual:
    """r = difference(q, q_prev) (nv,), w = w_s, J = I."""
    return Residual(difference(c.q, c.q_prev), c.smoothness, start=0)


def orientation(c: CostContext) -> Residual:
    """r = log(R_base R_target^T) (3,), w = w_o, J ~ I on the base rotation coordinates."""
    return Residual(quat_log(quat_multiply(c.q[3:7], quat_conjugate(c.frame.base_quat_target))), c.params.orientation, start=3)


def joint_prior(c: CostContext) -> Residual:
    """r = theta - c (DOF,), w = w_j (DOF,), J = I on the joint coordinates."""
    return Residual(c.q[7:] - c.params.joint_prior_center, c.params.joint_prior, start=6)


COSTS: tuple[Callable[[CostContext], Residual], ...] = (interaction_mesh, smoothness, orientation, joint_prior)


def term_energy(term: Residual) -> jax.Array:
    """e(r) of one term (see the module docstring)."""
    if term.weight is None:
        return jnp.sum(jnp.square(term.value))
    if jnp.ndim(term.weight) == 0:
        return term.weight * jnp.sum(jnp.square(term.value))
    return jnp.sum(term.weight * jnp.square(term.value))


def energy(terms) -> jax.Array:
    """E = the sum of the terms' energies, in their order."""
    total = term_energy(terms[0])
    for term in terms[1:]:
        total = total + term_energy(term)
    return total


def normal_equations(terms, nv: int):
    """The Gauss-Newton model of the terms: W (R, nv), the dense terms' rows scaled by sqrt(w),
    d (nv,) the coordinate terms' weights and b (nv,), with A = W^T W + diag(d)."""
    dtype = terms[0].value.dtype
    dense, b, diag = [], jnp.zeros(nv, dtype), jnp.zeros(nv, dtype)
    for term in terms:
        value = term.value.reshape(-1)
        weight = None if term.weight is None else jnp.broadcast_to(term.weight, term.value.shape).reshape(-1)
        weighted = value if weight is None else weight * value
        if term.rows is not None:
            rows = term.rows.reshape(-1, nv)
            dense.append(rows if weight is None else rows * jnp.sqrt(weight)[:, None])
            b = b + rows.T @ weighted
        else:
            span = slice(term.start, term.start + value.shape[0])
            diag = diag.at[span].add(1.0 if weight is None else weight)
            b = b.at[span].add(weighted)
    rows = dense[0] if len(dense) == 1 else jnp.concatenate(dense)
    return rows, diag, b
