"""Inequality constraints g(q) >= 0 of one frame and their augmented-Lagrangian terms.

Constraints (each family switched by a 0/1 weight in SolverParams):
- non-penetration, one per collision sphere s:  g = sdf(c_s) - r_s + tol_pen;
- object non-penetration (a clip with a moving object), one per sphere:
  g = c_t sdf_obj(R_t^T (c_s - p_t) / c_t) - r_s + tol_obj, with the object's grid in its own
  frame and its pose (R_t, p_t, c_t) at the frame (use_penetration switches it too);
- foot sticking, four per sole probe p of a foot in stance:  tol_stick -+ (xy_p - xy_p,prev);
- self-collision, one per candidate sphere pair (i, j) on non-adjacent bodies:
  g = |c_i - c_j| - r_i - r_j + tol_self. The C = `SELF_CANDIDATES` candidates of a frame are
  the pairs with the smallest gaps at the previous frame's solution (`self_candidates`): one
  top-k over all Q pairs per frame instead of one per iteration (G1: Q = 5310 pairs of 114
  spheres). A pair is missed only when C other pairs are closer than it at the previous frame
  and it closes that gap within one frame (1/30 s).

Augmented Lagrangian for g >= 0 with multipliers mu >= 0 and penalty rho (method of multipliers):

    psi(g, mu) = sum_i (max(0, mu_i - rho g_i)^2 - mu_i^2) / (2 rho),   mu <- max(0, mu - rho g).

Its Gauss-Newton model adds rho G^T diag(active) G to the normal matrix and -G^T max(0, mu - rho g)
to the gradient, where G = dg/dq (M, nv) and active marks mu - rho g > 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel
from ..scene.sdf import scaled_sdf_lookup, sdf_lookup
from .problem import ObjectPose, Scene, SolverParams

SELF_CANDIDATES = 32


def scene_distance(scene: Scene, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (S,) above the scene and its gradient (S, 3) at points (S, 3): flat
    ground analytically (z, (0, 0, 1)), a terrain by its grid scaled by scene.scale.

    The gradient is the exact derivative of the interpolated distance (not its normalised
    direction): near the terrain's edges the trilinear field's gradient is shorter than 1 and
    turns from cell to cell, and a Gauss-Newton model built on the unit normal there predicts
    decreases that the merit does not show, so every step would be rejected.
    """
    if scene.grid is None:
        up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], points.dtype), points.shape)
        return points[..., 2], up
    distance = lambda p: scaled_sdf_lookup(scene.grid, p, scene.scale)[0]  # noqa: E731
    return jax.vmap(jax.value_and_grad(distance))(points)


def object_distance(grid, pose: ObjectPose, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (S,) of points (S, 3) to the posed object and its gradient (S, 3):
    d(x) = c sdf(R^T (x - p) / c) through the object's grid (exact derivative of the
    interpolated field, as in scene_distance)."""

    def distance(x):
        local = pose.rotation.T @ (x - pose.translation) / pose.scale
        return pose.scale * sdf_lookup(grid, local)[0]

    return jax.vmap(jax.value_and_grad(distance))(points)


def num_candidates(km: KeypointModel) -> int:
    """C: self-collision pairs constrained per frame."""
    return min(SELF_CANDIDATES, km.self_pairs.shape[0])


def num_constraints(km: KeypointModel, scene: Scene) -> int:
    """M: spheres (twice with a moving object) + 4 per probe + self-collision candidates."""
    objects = km.num_spheres if scene.object_grid is not None else 0
    return km.num_spheres + objects + 4 * km.probe_foot.shape[0] + num_candidates(km)


def self_candidates(km: KeypointModel, points: jax.Array) -> jax.Array:
    """(C,) int32 indices into km.self_pairs of the pairs with the smallest gaps at points (N, 3)."""
    k, s = km.num_keypoints, km.num_spheres
    centres = points[k : k + s]
    i, j = km.self_pairs[:, 0], km.self_pairs[:, 1]
    gap = jnp.linalg.norm(centres[i] - centres[j], axis=-1) - km.sphere_radii[i] - km.sphere_radii[j]
    return jax.lax.top_k(-gap, num_candidates(km))[1].astype(jnp.int32)


def carried_multipliers(km: KeypointModel, multipliers, old, new) -> jax.Array:
    """Multipliers (M,) for the candidate pairs new (C,), taken over from those of old (C,):
    a pair keeps its multiplier while it stays a candidate, a new candidate starts at 0."""
    c = num_candidates(km)
    head, tail = multipliers[: multipliers.shape[0] - c], multipliers[multipliers.shape[0] - c :]
    same = (new[:, None] == old[None, :]).astype(multipliers.dtype)  # (C, C)
    return jnp.concatenate([head, same @ tail])


def evaluate(km: KeypointModel, params: SolverParams, scene: Scene, points, jac, probe_prev, stance, candidates, object_pose=None):
    """All constraint values g (M,), their switches (M,) and Jacobian G (M, nv).

    points (N, 3), jac (N, 3, nv): all tracked points; probe_prev (P, 2) the sole probes' xy on
    the previous frame; stance (2,) 1.0 for a foot in stance; candidates (C,) the self-collision
    pairs of this frame (self_candidates); object_pose: the moving object's ObjectPose at this
    frame (with scene.object_grid), or None. Row Jacobians are multiply-and-sum rather than
    batched dot products, which XLA's CPU backend runs one tiny product at a time.
    """
    k, s = km.num_keypoints, km.num_spheres
    centres, centre_jac = points[k : k + s], jac[k : k + s]
    distance, gradient = scene_distance(scene, centres)
    g_pen = distance - km.sphere_radii + params.penetration_tolerance
    jac_pen = jnp.sum(gradient[:, :, None] * centre_jac, axis=1)  # (S, nv)
    if scene.object_grid is not None:
        distance, gradient = object_distance(scene.object_grid, object_pose, centres)
        g_obj = distance - km.sphere_radii + params.object_penetration_tolerance
        g_pen = jnp.concatenate([g_pen, g_obj])
        jac_pen = jnp.concatenate([jac_pen, jnp.sum(gradient[:, :, None] * centre_jac, axis=1)])

    probes, probe_jac = points[k + s :, :2], jac[k + s :, :2]
    delta = probes - probe_prev  # (P, 2)
    g_stick = jnp.concatenate([params.sticking_tolerance - delta, params.sticking_tolerance + delta]).reshape(-1)
    jac_stick = jnp.concatenate([-probe_jac, probe_jac]).reshape(-1, jac.shape[-1])
    on_stick = jnp.tile(jnp.repeat(stance[km.probe_foot], 2), 2) * params.use_sticking  # as g_stick

    pairs = km.self_pairs[candidates]  # (C, 2)
    i, j = pairs[:, 0], pairs[:, 1]
    between = centres[i] - centres[j]
    gap = jnp.linalg.norm(between, axis=-1)
    g_self = gap - km.sphere_radii[i] - km.sphere_radii[j] + params.self_collision_tolerance
    direction = between / jnp.maximum(gap, 1e-9)[:, None]
    jac_self = jnp.sum(direction[:, :, None] * (centre_jac[i] - centre_jac[j]), axis=1)  # (C, nv)

    g = jnp.concatenate([g_pen, g_stick, g_self])
    switches = jnp.concatenate([
        jnp.full(g_pen.shape, params.use_penetration),
        on_stick,
        jnp.full(g_self.shape, params.use_self_collision),
    ]).astype(g.dtype)
    return g, switches, jnp.concatenate([jac_pen, jac_stick, jac_self])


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
