"""Inequality constraints g(q) >= 0 of one frame and their augmented-Lagrangian terms.

Constraints (each switched by a 0/1 weight in SolverParams):
- non-penetration, one per collision sphere s:  g = sdf(c_s) - r_s + tol_pen;
- foot sticking, four per sole probe p of a foot in stance:  tol_stick -+ (xy_p - xy_p,prev);
- self-collision, one per sphere pair (i, j) on non-adjacent bodies:
  g = |c_i - c_j| - r_i - r_j + tol_self; only the `SELF_CANDIDATES` closest pairs of a frame
  get Jacobian rows (the others are far from touching).

Augmented Lagrangian for g >= 0 with multipliers mu >= 0 and penalty rho (method of multipliers):

    psi(g, mu) = sum_i (max(0, mu_i - rho g_i)^2 - mu_i^2) / (2 rho),   mu <- max(0, mu - rho g).

Its Gauss-Newton model adds rho G^T diag(active) G to the normal matrix and -G^T max(0, mu - rho g)
to the gradient, where G = dg/dq (M, nv) and active marks mu - rho g > 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel
from .problem import Scene, SolverParams

SELF_CANDIDATES = 24


def scene_distance(scene: Scene, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (...,) above the scene and its unit normal (..., 3) at points (..., 3)."""
    if scene.grid is None:
        up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], points.dtype), points.shape)
        return points[..., 2], up
    from ..scene.sdf import sdf_lookup

    return sdf_lookup(scene.grid, points)


def num_constraints(km: KeypointModel) -> int:
    """M: spheres + 4 per probe + self-collision pairs."""
    return km.num_spheres + 4 * km.probe_foot.shape[0] + km.self_pairs.shape[0]


def evaluate(km: KeypointModel, params: SolverParams, scene: Scene, points, jac, probe_prev, stance):
    """All constraint values g (M,), their switches (M,) and the Jacobian rows G (R, nv) of the
    rows that can be active, with their indices (R,) into the M constraints.

    points (N, 3), jac (N, 3, nv): all tracked points; probe_prev (P, 2) the sole probes' xy on
    the previous frame; stance (2,) 1.0 for a foot in stance.
    """
    k, s = km.num_keypoints, km.num_spheres
    centres, centre_jac = points[k : k + s], jac[k : k + s]
    distance, normal = scene_distance(scene, centres)
    g_pen = distance - km.sphere_radii + params.penetration_tolerance
    jac_pen = jnp.einsum("si,siv->sv", normal, centre_jac)

    probes, probe_jac = points[k + s :, :2], jac[k + s :, :2]
    delta = probes - probe_prev  # (P, 2)
    g_stick = jnp.concatenate([params.sticking_tolerance - delta, params.sticking_tolerance + delta]).reshape(-1)
    jac_stick = jnp.concatenate([-probe_jac, probe_jac]).reshape(-1, jac.shape[-1])
    on_stick = jnp.tile(jnp.repeat(stance[km.probe_foot], 2), 2) * params.use_sticking  # as g_stick

    i, j = km.self_pairs[:, 0], km.self_pairs[:, 1]
    between = centres[i] - centres[j]
    gap = jnp.linalg.norm(between, axis=-1)
    g_self = gap - km.sphere_radii[i] - km.sphere_radii[j] + params.self_collision_tolerance
    count = min(SELF_CANDIDATES, g_self.shape[0])
    _, nearest = jax.lax.top_k(-g_self, count)
    direction = between[nearest] / jnp.maximum(gap[nearest], 1e-9)[:, None]
    jac_self = jnp.einsum("qi,qiv->qv", direction, centre_jac[i[nearest]] - centre_jac[j[nearest]])

    g = jnp.concatenate([g_pen, g_stick, g_self])
    switches = jnp.concatenate([
        jnp.full(g_pen.shape, params.use_penetration),
        on_stick,
        jnp.full(g_self.shape, params.use_self_collision),
    ]).astype(g.dtype)
    rows = jnp.concatenate([jnp.arange(s + g_stick.shape[0]), s + g_stick.shape[0] + nearest])
    jac_rows = jnp.concatenate([jac_pen, jac_stick, jac_self])
    return g, switches, rows, jac_rows


def penalty(g, switches, multipliers, rho):
    """psi(g, mu) summed over the switched-on constraints."""
    excess = jnp.maximum(0.0, multipliers - rho * g)
    return jnp.sum(switches * (jnp.square(excess) - jnp.square(multipliers))) / (2.0 * rho)


def updated_multipliers(g, switches, multipliers, rho):
    """mu <- max(0, mu - rho g) on the switched-on constraints, 0 elsewhere."""
    return switches * jnp.maximum(0.0, multipliers - rho * g)


def violation(g, switches) -> jax.Array:
    """Largest violation of the stated tolerances: max(0, -g) over switched-on constraints."""
    return jnp.max(jnp.concatenate([jnp.zeros(1, g.dtype), switches * jnp.maximum(0.0, -g)]))
