"""The frame objective's residual terms (solve/costs.py): each term's Jacobian against central
finite differences of its residual through retract, and the energy and normal equations built
from the terms against their dense definitions, on the small test humanoid in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from omniretarget_jax.robot.kinematics import make_keypoint_model, point_jacobian, point_kinematics
from omniretarget_jax.solve import costs
from omniretarget_jax.solve.frame import FrameData
from omniretarget_jax.solve.layout import split_points

FD_STEP = 1e-6


def _float64(a):
    a = jnp.asarray(a)
    return a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a


@jax.jit
def _terms(km, params, frame, q, q_prev, smoothness):
    kin = point_kinematics(km, q)
    keypoints, ancestors = split_points(km, kin.points).keypoints, split_points(km, km.ancestors).keypoints
    context = costs.CostContext(q, q_prev, keypoints, point_jacobian(km, kin, keypoints, ancestors), frame, params, smoothness)
    return [cost(context) for cost in costs.COSTS]


def _dense(term, nv):
    """A term's Jacobian as a dense (n, nv) matrix."""
    n = np.size(term.value)
    if term.rows is not None:
        return np.asarray(term.rows).reshape(n, nv)
    return np.eye(nv)[term.start : term.start + n]


def test_cost_terms_match_central_differences_and_build_the_normal_equations(small_retargeter):
    """Interaction mesh and joint prior exactly; smoothness and orientation (identity Jacobian,
    the Gauss-Newton approximation of the log map) within 1e-3 at 1e-3 rad from their reference;
    E = sum of the terms' energies and (W, d, b) of normal_equations = sum J^T diag(w) J, J^T w r."""
    rt = small_retargeter
    with jax.enable_x64(True):
        km = make_keypoint_model(rt.model, list(rt.mapping.body_names), rt.mapping.offsets)
        params = jax.tree.map(_float64, rt.params)
        rng = np.random.default_rng(5)
        nq, k = rt.model.nq, km.num_keypoints
        q = np.zeros(nq)
        q[3:7] = [np.cos(0.2), 0.0, 0.0, np.sin(0.2)]
        q[7:] = np.clip(rng.normal(0.0, 0.4, nq - 7), np.asarray(km.lower) + 1e-3, np.asarray(km.upper) - 1e-3)
        q = jnp.asarray(q)
        nearby = costs.retract(q, jnp.asarray(rng.normal(0.0, 1e-3, nq - 1)))
        params = type(params)(**{**vars(params), "joint_prior": jnp.asarray(rng.uniform(0.1, 1.0, nq - 7))})
        frame = FrameData(
            targets=jnp.asarray(rng.normal(0.0, 0.3, (k, 3))),
            laplacian_sqrt=jnp.asarray(rng.normal(0.0, 1.0, (k, k))),
            base_quat_target=nearby[3:7],
            stance=jnp.zeros(2),
        )
        smoothness = jnp.asarray(0.3)
        terms = _terms(km, params, frame, q, nearby, smoothness)
        nv = nq - 1
        steps = np.eye(nv) * FD_STEP
        plus = [_terms(km, params, frame, costs.retract(q, jnp.asarray(h)), nearby, smoothness) for h in steps]
        minus = [_terms(km, params, frame, costs.retract(q, jnp.asarray(-h)), nearby, smoothness) for h in steps]
        energy = float(costs.energy(terms))
        rows, diag, b = (np.asarray(a) for a in costs.normal_equations(terms, nv))
    a_model, b_model, e_model = np.zeros((nv, nv)), np.zeros(nv), 0.0
    for index, (cost, term) in enumerate(zip(costs.COSTS, terms)):
        fd = np.stack(
            [(np.ravel(p[index].value) - np.ravel(m[index].value)) / (2 * FD_STEP) for p, m in zip(plus, minus)], axis=1
        )
        jacobian = _dense(term, nv)
        tolerance = 1e-6 if cost in (costs.interaction_mesh, costs.joint_prior) else 1e-3
        np.testing.assert_allclose(jacobian, fd, atol=tolerance * max(1.0, np.abs(fd).max()), err_msg=cost.__name__)
        w = np.ones(np.size(term.value)) if term.weight is None else np.broadcast_to(np.ravel(term.weight), np.size(term.value))
        r = np.ravel(term.value)
        a_model += jacobian.T @ (w[:, None] * jacobian)
        b_model += jacobian.T @ (w * r)
        e_model += float(np.sum(w * r**2))
    np.testing.assert_allclose(energy, e_model, rtol=1e-12)
    np.testing.assert_allclose(rows.T @ rows + np.diag(diag), a_model, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(b, b_model, rtol=1e-10, atol=1e-10)
