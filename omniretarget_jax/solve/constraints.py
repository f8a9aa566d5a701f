"""Inequality constraints g(q) >= 0 of one frame and their augmented-Lagrangian terms.

Constraints (each family switched by a 0/1 weight in SolverParams):
- non-penetration, one per candidate collision sphere s:  g = sdf(c_s) - r_s + tol_pen;
- foot sticking, four per sole probe p of a foot in stance:  tol_stick -+ (xy_p - xy_p,prev);
- self-collision, one per candidate sphere pair (i, j) on non-adjacent bodies:
  g = |c_i - c_j| - r_i - r_j + tol_self.

Candidates are chosen once per frame, at the previous frame's solution, with one top-k each
(`candidates`), so that the rows of every iteration are few and of static number:
- the Cs = `SPHERE_CANDIDATES` spheres with the smallest clearance sdf(c_s) - r_s (of S; G1:
  32 of 114). On flat ground the 32nd lowest G1 sphere of the demo clip is never closer than
  20 cm, which no sphere crosses within one frame (1/30 s);
- the Cp = `PAIR_CANDIDATES` tested pairs (KeypointModel.self_pairs) with the smallest gaps
  (G1: 32 of Q = 5310 pairs), read from the dense (S, S) gap matrix.
A constraint is missed only when its sphere (pair) was not among the Cs (Cp) closest at the
previous frame and closes that gap within one frame.

Augmented Lagrangian for g >= 0 with multipliers mu >= 0 and penalty rho (method of multipliers):

    psi(g, mu) = sum_i (max(0, mu_i - rho g_i)^2 - mu_i^2) / (2 rho),   mu <- max(0, mu - rho g).

Its Gauss-Newton model adds rho G^T diag(active) G to the normal matrix and -G^T max(0, mu - rho g)
to the gradient, where G = dg/dq (M, nv) and active marks mu - rho g > 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel, PointKinematics, directional_jacobian
from ..scene.sdf import scaled_sdf_lookup
from .problem import Scene, SolverParams

SPHERE_CANDIDATES = 32
PAIR_CANDIDATES = 32


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Candidates:
    """The constrained spheres (Cs,) int32 sphere indices and pairs (Cp,) int32 flat indices
    i S + j into the (S, S) pair matrix, of one frame."""

    spheres: jax.Array
    pairs: jax.Array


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


def num_sphere_candidates(km: KeypointModel) -> int:
    """Cs: spheres constrained per frame."""
    return min(SPHERE_CANDIDATES, km.num_spheres)


def num_pair_candidates(km: KeypointModel) -> int:
    """Cp: sphere pairs constrained per frame."""
    return min(PAIR_CANDIDATES, km.self_pairs.shape[0])


def num_constraints(km: KeypointModel) -> int:
    """M: sphere candidates + 4 per probe + pair candidates."""
    return num_sphere_candidates(km) + 4 * km.probe_foot.shape[0] + num_pair_candidates(km)


def sphere_gaps(km: KeypointModel, centres: jax.Array) -> jax.Array:
    """(S, S) gaps |c_i - c_j| - r_i - r_j of the sphere centres (S, 3). Written out per
    coordinate, one elementwise pass over S^2 entries: on the CPU much cheaper than gathering
    the Q pairs' centres and reducing their differences."""
    d = centres[:, None, :] - centres[None, :, :]
    distance = jnp.sqrt(jnp.square(d[..., 0]) + jnp.square(d[..., 1]) + jnp.square(d[..., 2]))
    return distance - km.sphere_radii[:, None] - km.sphere_radii[None, :]


def candidates(km: KeypointModel, scene: Scene, points: jax.Array) -> Candidates:
    """The spheres nearest the scene and the tested pairs with the smallest gaps at points (N, 3)."""
    k, s = km.num_keypoints, km.num_spheres
    centres = points[k : k + s]
    spheres, pairs = jnp.zeros(0, jnp.int32), jnp.zeros(0, jnp.int32)
    if num_sphere_candidates(km):
        clearance = scene_distance(scene, centres)[0] - km.sphere_radii
        spheres = jax.lax.top_k(-clearance, num_sphere_candidates(km))[1]
    if num_pair_candidates(km):
        gaps = sphere_gaps(km, centres).reshape(-1)[km.self_pairs]  # (Q,)
        pairs = km.self_pairs[jax.lax.top_k(-gaps, num_pair_candidates(km))[1]]
    return Candidates(spheres.astype(jnp.int32), pairs.astype(jnp.int32))


def carried_multipliers(km: KeypointModel, multipliers, old: Candidates, new: Candidates) -> jax.Array:
    """Multipliers (M,) for the candidates new, taken over from those of old: a sphere (pair)
    keeps its multiplier while it stays a candidate, a new candidate starts at 0."""
    cs, cp = num_sphere_candidates(km), num_pair_candidates(km)
    spheres, sticking, pairs = jnp.split(multipliers, [cs, multipliers.shape[0] - cp])
    keep = lambda n, o, mu: (n[:, None] == o[None, :]).astype(mu.dtype) @ mu  # noqa: E731
    return jnp.concatenate([keep(new.spheres, old.spheres, spheres), sticking, keep(new.pairs, old.pairs, pairs)])


def evaluate(km: KeypointModel, params: SolverParams, scene: Scene, kin: PointKinematics, probe_prev, stance, chosen: Candidates):
    """All constraint values g (M,), their switches (M,) and Jacobian G (M, nv).

    kin: the kinematics of all tracked points; probe_prev (P, 2) the sole probes' xy on the
    previous frame; stance (2,) 1.0 for a foot in stance; chosen: this frame's candidates.
    Every row is a point's Jacobian along one direction (kinematics.directional_jacobian),
    all Cs + 2P + 2Cp of them in one product: the scene's gradient at a candidate sphere, the
    x and y axes at a probe, the unit vector between a pair's centres at both of its spheres.
    """
    k, s = km.num_keypoints, km.num_spheres
    cs, num_probes = chosen.spheres.shape[0], km.probe_foot.shape[0]
    centres = kin.points[k : k + s]
    distance, gradient = scene_distance(scene, centres[chosen.spheres])
    g_pen = distance - km.sphere_radii[chosen.spheres] + params.penetration_tolerance

    probes = kin.points[k + s :, :2]
    delta = probes - probe_prev  # (P, 2)
    g_stick = jnp.concatenate([params.sticking_tolerance - delta, params.sticking_tolerance + delta]).reshape(-1)
    on_stick = jnp.tile(jnp.repeat(stance[km.probe_foot], 2), 2) * params.use_sticking  # as g_stick

    i, j = chosen.pairs // max(s, 1), chosen.pairs % max(s, 1)
    between = centres[i] - centres[j]
    gap = jnp.linalg.norm(between, axis=-1)
    g_self = gap - km.sphere_radii[i] - km.sphere_radii[j] + params.self_collision_tolerance
    direction = between / jnp.maximum(gap, 1e-9)[:, None]

    axes_xy = jnp.tile(jnp.eye(3, dtype=centres.dtype)[:2], (num_probes, 1))  # (2P, 3)
    index = jnp.concatenate([k + chosen.spheres, jnp.repeat(jnp.arange(k + s, k + s + num_probes), 2), k + i, k + j])
    directions = jnp.concatenate([gradient, axes_xy, direction, direction])
    rows = directional_jacobian(km, kin, kin.points[index], km.ancestors[index], directions)
    jac_pen, jac_probe, jac_i, jac_j = jnp.split(rows, [cs, cs + 2 * num_probes, cs + 2 * num_probes + i.shape[0]])

    g = jnp.concatenate([g_pen, g_stick, g_self])
    switches = jnp.concatenate([
        jnp.full(g_pen.shape, params.use_penetration),
        on_stick,
        jnp.full(g_self.shape, params.use_self_collision),
    ]).astype(g.dtype)
    return g, switches, jnp.concatenate([jac_pen, -jac_probe, jac_probe, jac_i - jac_j])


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
