"""Inequality constraints g(q) >= 0 of one frame and their augmented-Lagrangian terms.

Constraints (each family switched by a 0/1 weight in SolverParams):
- non-penetration, one per candidate collision sphere s:  g = sdf(c_s) - r_s + tol_pen;
- object non-penetration (a clip with a moving object), one per object candidate sphere s:
  g = c_t sdf_obj(R_t^T (c_s - p_t) / c_t) - r_s + tol_obj, with the object's grid in its own
  frame and its pose (R_t, p_t, c_t) at the frame (use_penetration switches it too);
- foot sticking, four per sole probe p of a foot in stance:  tol_stick -+ (xy_p - xy_p,prev);
- self-collision, one per candidate sphere pair (i, j) on non-adjacent bodies:
  g = |c_i - c_j| - r_i - r_j + tol_self.

Candidates are chosen once per frame, at the previous frame's solution, with one top-k each
(`candidates`), so that the rows of every iteration are few and of static number:
- the Cs = `SPHERE_CANDIDATES` spheres with the smallest clearance sdf(c_s) - r_s, now or at
  the centres extrapolated one frame ahead (of S; G1: 32 of 114). On flat ground the 32nd lowest G1 sphere of the demo clip is never closer than
  20 cm, which no sphere crosses within one frame (1/30 s);
- with a moving object, the Co = `SPHERE_CANDIDATES` spheres nearest the object, at the pose
  of the frame that picks them (the object moves a few millimetres per frame);
- the Cp = `PAIR_CANDIDATES` tested pairs (KeypointModel.self_pairs) with the smallest gaps,
  now or ahead (G1: 48 of Q = 5310 pairs), read from the dense (S, S) gap matrix, all of them
  constrained: a pair that a step of the frame closes fast (climbing seq_1: a pair 9 mm apart,
  39th at the frame before, closing 20 mm in one frame, while 38 pairs rest within 6 mm) is in
  the model from the frame's first step. (Before, 32 of 64 watched pairs were constrained,
  re-picked at every iterate: the same figures on the climbing clips, and 10% more of the
  demo clip's solve, the per-iterate top-k and the multipliers moved with it.)
A sphere constraint is missed only when its sphere was not among the Cs closest at the previous
frame and closes that gap within one frame; a pair constraint likewise among the Cp.

Augmented Lagrangian for g >= 0 with multipliers mu >= 0 and penalty rho (method of multipliers):

    psi(g, mu) = sum_i (max(0, mu_i - rho g_i)^2 - mu_i^2) / (2 rho),   mu <- max(0, mu - rho g).

Its Gauss-Newton model adds rho G^T diag(active) G to the normal matrix and -G^T max(0, mu - rho g)
to the gradient, where G = dg/dq (M, nv) and active marks mu - rho g > 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel, PointKinematics, directional_jacobian
from ..scene.sdf import scaled_sdf_lookup, sdf_lookup
from .layout import point_index, split_points
from .problem import ObjectPose, Scene, SolverParams

SPHERE_CANDIDATES = 32
PAIR_CANDIDATES = 48


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Candidates:
    """The constrained spheres of one frame: spheres (Cs,) and objects (Co,) int32 sphere
    indices (nearest the scene, nearest the moving object; Co = 0 without one); pairs (Cp,),
    int32 flat indices i S + j into the (S, S) pair matrix, closest first."""

    spheres: jax.Array
    objects: jax.Array
    pairs: jax.Array


class Evaluated(NamedTuple):
    """The constraints at one iterate: values g (M,), switches (M,) and rows U (R, nv) of G."""

    g: jax.Array
    switches: jax.Array
    rows: jax.Array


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


def num_sphere_candidates(km: KeypointModel) -> int:
    """Cs: spheres constrained against the scene per frame."""
    return min(SPHERE_CANDIDATES, km.num_spheres)


def num_object_candidates(km: KeypointModel, scene: Scene) -> int:
    """Co: spheres constrained against the moving object per frame (0 without one)."""
    return num_sphere_candidates(km) if scene.object_grid is not None else 0


def num_pair_candidates(km: KeypointModel) -> int:
    """Cp: sphere pairs constrained per frame."""
    return min(PAIR_CANDIDATES, km.self_pairs.shape[0])


def num_constraints(km: KeypointModel, scene: Scene) -> int:
    """M: scene candidates + object candidates + 4 per probe + pair candidates."""
    cs, co, cp = num_sphere_candidates(km), num_object_candidates(km, scene), num_pair_candidates(km)
    return cs + co + 4 * km.probe_foot.shape[0] + cp


def sphere_gaps(km: KeypointModel, centres: jax.Array) -> jax.Array:
    """(S, S) gaps |c_i - c_j| - r_i - r_j of the sphere centres (S, 3). Written out per
    coordinate, one elementwise pass over S^2 entries: on the CPU much cheaper than gathering
    the Q pairs' centres and reducing their differences."""
    d = centres[:, None, :] - centres[None, :, :]
    distance = jnp.sqrt(jnp.square(d[..., 0]) + jnp.square(d[..., 1]) + jnp.square(d[..., 2]))
    return distance - km.sphere_radii[:, None] - km.sphere_radii[None, :]


def candidates(
    km: KeypointModel, scene: Scene, points: jax.Array, previous: jax.Array, object_pose: ObjectPose | None = None
) -> Candidates:
    """The spheres nearest the scene, those nearest the moving object at object_pose (with
    scene.object_grid), and the tested pairs with the smallest gaps, for the next frame.

    points (N, 3): all tracked points at this frame's solution; previous (S, 3): the sphere
    centres at the frame before. A sphere (pair) ranks by the smaller of its clearance (gap) now
    and at the centres extrapolated one frame ahead, 2 c - c_prev: a pair closing fast is taken
    before it is close.
    """
    now = split_points(km, points).spheres
    ahead = 2.0 * now - previous
    nearest = lambda clearance, n: jax.lax.top_k(-clearance, n)[1].astype(jnp.int32)  # noqa: E731
    both = lambda measure: jnp.minimum(measure(now), measure(ahead))  # noqa: E731
    spheres = objects = pairs = jnp.zeros(0, jnp.int32)
    if num_sphere_candidates(km):
        clearance = both(lambda c: scene_distance(scene, c)[0] - km.sphere_radii)
        spheres = nearest(clearance, num_sphere_candidates(km))
    if num_object_candidates(km, scene):
        clearance = both(lambda c: object_distance(scene.object_grid, object_pose, c)[0] - km.sphere_radii)
        objects = nearest(clearance, num_object_candidates(km, scene))
    if num_pair_candidates(km):  # the smaller gap of the two (S, S) matrices, then the Q pairs'
        gaps = jnp.minimum(sphere_gaps(km, now), sphere_gaps(km, ahead)).reshape(-1)[km.self_pairs]
        pairs = km.self_pairs[nearest(gaps, num_pair_candidates(km))]
    return Candidates(spheres, objects, pairs.astype(jnp.int32))


def carried_multipliers(km: KeypointModel, multipliers, old: Candidates, new: Candidates) -> jax.Array:
    """Multipliers (M,) for the candidates new, taken over from those of old: a sphere (pair)
    keeps its multiplier while it stays a constrained candidate, a new one starts at 0."""
    cs, co, cp = old.spheres.shape[0], old.objects.shape[0], old.pairs.shape[0]
    spheres, objects, sticking, pairs = jnp.split(multipliers, [cs, cs + co, multipliers.shape[0] - cp])
    keep = lambda n, o, mu: (n[:, None] == o[None, :]).astype(mu.dtype) @ mu  # noqa: E731
    return jnp.concatenate([
        keep(new.spheres, old.spheres, spheres),
        keep(new.objects, old.objects, objects),
        sticking,
        keep(new.pairs, old.pairs, pairs),
    ])


def evaluate(
    km: KeypointModel,
    params: SolverParams,
    scene: Scene,
    kin: PointKinematics,
    probe_prev,
    stance,
    chosen: Candidates,
    object_pose: ObjectPose | None = None,
):
    """All constraint values g (M,), their switches (M,) and the rows U (R, nv) of their
    Jacobian G = dg/dq, R = M - 2P: the two sides of a probe's band, tol - d and tol + d, share
    the row of d (G = [U_pen; -U_probe; U_probe; U_pair], see jacobian_times and friends).

    kin: the kinematics of all tracked points; probe_prev (P, 2) the sole probes' xy on the
    previous frame; stance (2,) 1.0 for a foot in stance; chosen: this frame's candidates;
    object_pose: the moving object's pose at this frame (with scene.object_grid), or None.
    Every row is a point's Jacobian along one direction (kinematics.directional_jacobian),
    all Cs + Co + 2P + Cp of them in one product: the distance gradient at a candidate sphere
    (scene, then object), the x and y axes at a probe, and for a pair (i, j) the unit vector
    n = (c_i - c_j) / |c_i - c_j| at c_i with ancestors A_i - A_j and no base columns:
    n^T (J(c_i) - J(c_j)) has base columns n - n = 0 and (c_i - c_j) x n = 0, a joint moving
    both spheres adds nothing, and a joint moving only c_j gives -n^T J_j(c_j) = -n^T J_j(c_i)
    (its rotation column a . (r x n) is the same at both centres, r x n being equal).
    """
    s = km.num_spheres
    num_probes = km.probe_foot.shape[0]
    layout = split_points(km, kin.points)
    centres = layout.spheres
    distance, gradient = scene_distance(scene, centres[chosen.spheres])
    g_pen = distance - km.sphere_radii[chosen.spheres] + params.penetration_tolerance
    spheres = chosen.spheres
    if chosen.objects.shape[0]:
        distance, object_gradient = object_distance(scene.object_grid, object_pose, centres[chosen.objects])
        g_obj = distance - km.sphere_radii[chosen.objects] + params.object_penetration_tolerance
        g_pen, gradient = jnp.concatenate([g_pen, g_obj]), jnp.concatenate([gradient, object_gradient])
        spheres = jnp.concatenate([spheres, chosen.objects])
    cs = spheres.shape[0]

    probes = layout.probes[:, :2]
    delta = probes - probe_prev  # (P, 2)
    g_stick = jnp.concatenate([params.sticking_tolerance - delta, params.sticking_tolerance + delta]).reshape(-1)
    on_stick = jnp.tile(jnp.repeat(stance[km.probe_foot], 2), 2) * params.use_sticking  # as g_stick

    i, j = chosen.pairs // max(s, 1), chosen.pairs % max(s, 1)
    between = centres[i] - centres[j]
    gap = jnp.linalg.norm(between, axis=-1)
    g_self = gap - km.sphere_radii[i] - km.sphere_radii[j] + params.self_collision_tolerance
    direction = between / jnp.maximum(gap, 1e-9)[:, None]

    axes_xy = jnp.tile(jnp.eye(3, dtype=centres.dtype)[:2], (num_probes, 1))  # (2P, 3)
    single = cs + 2 * num_probes  # rows of one point
    probe_rows = jnp.repeat(point_index(km, "probes", jnp.arange(num_probes)), 2)
    index = jnp.concatenate([point_index(km, "spheres", spheres), probe_rows, point_index(km, "spheres", i)])
    ancestors = jnp.concatenate([km.ancestors[index[:single]], km.ancestors[index[single:]] - km.ancestors[point_index(km, "spheres", j)]])
    directions = jnp.concatenate([gradient, axes_xy, direction])
    rows = directional_jacobian(km, kin, kin.points[index], ancestors, directions)
    moves_base = (jnp.arange(rows.shape[0]) < single).astype(rows.dtype)[:, None]
    rows = jnp.concatenate([rows[:, :6] * moves_base, rows[:, 6:]], axis=1)

    g = jnp.concatenate([g_pen, g_stick, g_self])
    switches = jnp.concatenate([
        jnp.full(g_pen.shape, params.use_penetration),
        on_stick,
        jnp.full(g_self.shape, params.use_self_collision),
    ]).astype(g.dtype)
    return Evaluated(g, switches, rows)


def _blocks(km: KeypointModel, values: jax.Array):
    """values over the M constraints split as (scene and object spheres, probes' low sides,
    probes' high sides, pairs)."""
    m, two_p = values.shape[0], 2 * km.probe_foot.shape[0]
    cs = m - 2 * two_p - num_pair_candidates(km)
    return jnp.split(values, [cs, cs + two_p, cs + 2 * two_p])


def jacobian_times(km: KeypointModel, rows: jax.Array, dq: jax.Array) -> jax.Array:
    """G dq (M,) from the rows U (R, nv) of evaluate."""
    u = rows @ dq
    cs, two_p = u.shape[0] - 2 * km.probe_foot.shape[0] - num_pair_candidates(km), 2 * km.probe_foot.shape[0]
    return jnp.concatenate([u[:cs], -u[cs : cs + two_p], u[cs:]])


def jacobian_transpose_times(km: KeypointModel, rows: jax.Array, v: jax.Array) -> jax.Array:
    """G^T v (nv,) for v (M,), from the rows U (R, nv) of evaluate."""
    spheres, low, high, pairs = _blocks(km, v)
    return rows.T @ jnp.concatenate([spheres, high - low, pairs])


def row_weights(km: KeypointModel, d: jax.Array) -> jax.Array:
    """w (R,) with G^T diag(d) G = U^T diag(w) U for d (M,): a probe's two sides add."""
    spheres, low, high, pairs = _blocks(km, d)
    return jnp.concatenate([spheres, low + high, pairs])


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
