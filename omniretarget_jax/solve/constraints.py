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
  constrained: a pair that a step of the frame closes fast is in the model from the frame's
  first step (docs/HISTORY.md, constraint candidates).
A sphere constraint is missed only when its sphere was not among the Cs closest at the previous
frame and closes that gap within one frame; a pair constraint likewise among the Cp.

Augmented Lagrangian for g >= 0 with multipliers mu >= 0 and penalty rho (method of multipliers):

    psi(g, mu) = sum_i (max(0, mu_i - rho g_i)^2 - mu_i^2) / (2 rho),   mu <- max(0, mu - rho g).

Each family is a ConstraintFamily (count, candidates, evaluate -> (g, rows), switch); the
solver stacks FAMILIES in their order and derives from their Blocks the products with G and
the multipliers' carry-over. A new constraint is one family appended to FAMILIES.

Its Gauss-Newton model adds rho G^T diag(active) G to the normal matrix and -G^T max(0, mu - rho g)
to the gradient, where G = dg/dq (M, nv) and active marks mu - rho g > 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..robot.kinematics import KeypointModel, PointKinematics, directional_jacobian
from ..scene.sdf import sdf_lookup
from ..scene.terrain import grid_lookup
from .layout import PointLayout, point_index, split_points
from .problem import ObjectPose, Scene, SolverParams

SPHERE_CANDIDATES = 32
PAIR_CANDIDATES = 48


class Evaluated(NamedTuple):
    """The constraints at one iterate: values g (M,), switches (M,) and rows U (R, nv) of G."""

    g: jax.Array
    switches: jax.Array
    rows: jax.Array


class Rows(NamedTuple):
    """R rows of a family's Jacobian, each a point's Jacobian along a direction,
    n_r^T J(p_r) (kinematics.directional_jacobian): points p_r (R, 3), ancestors (R, DOF)
    (the ancestor flags of the moving point, or a difference of two), directions n_r (R, 3)."""

    points: jax.Array
    ancestors: jax.Array
    directions: jax.Array


class ProbesBefore(NamedTuple):
    """The sole probes at the frame before, the same for every iterate of a frame: points
    (P, 3) and their clearance (P,), the scene's signed distance (probes_before)."""

    points: jax.Array
    clearance: jax.Array


def probes_before(scene: Scene, points: jax.Array) -> ProbesBefore:
    """ProbesBefore of the sole probes (P, 3) of the frame before."""
    clearance, _ = scene_distance(scene, points)
    return ProbesBefore(points, clearance)


class Context(NamedTuple):
    """What a family evaluates at an iterate: the robot km, params, scene, the iterate's
    points split (layout: PointLayout of (N, 3)), the sole probes at the frame before
    (probes_prev: ProbesBefore), stance (2,) feet in stance, the object's pose at the frame (or
    None)."""

    km: KeypointModel
    params: SolverParams
    scene: Scene
    layout: PointLayout
    probes_prev: ProbesBefore
    stance: jax.Array
    object_pose: ObjectPose | None


class Block(NamedTuple):
    """A family's place in the stacked constraints (static): size values of g, rows rows of U;
    two_sided: g = [tol - d; tol + d] over d's rows (G = [-U; U], size = 2 rows), else G = U;
    tracked: its multipliers follow its candidates from frame to frame; moves_base: its rows
    have base columns."""

    size: int
    rows: int
    two_sided: bool
    tracked: bool
    moves_base: bool


def scene_distance(scene: Scene, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (S,) above the scene and its gradient (S, 3) at points (S, 3): the
    terrain's grid_lookup (scene.terrain) of scene.grid at scene.scale (flat ground: z)."""
    return grid_lookup(scene.grid, scene.scale, points)


def object_distance(grid, pose: ObjectPose, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (S,) of points (S, 3) to the posed object and its gradient (S, 3):
    d(x) = c sdf(R^T (x - p) / c) through the object's grid (exact derivative of the
    interpolated field, as in scene.terrain.grid_lookup)."""

    def distance(x):
        local = pose.rotation.T @ (x - pose.translation) / pose.scale
        return pose.scale * sdf_lookup(grid, local)[0]

    return jax.vmap(jax.value_and_grad(distance))(points)


def sphere_gaps(radii: jax.Array, centres: jax.Array) -> jax.Array:
    """(..., S, S) gaps |c_i - c_j| - r_i - r_j of the sphere centres (..., S, 3) with radii
    (S,). Written out per coordinate, one elementwise pass over S^2 entries: on the CPU much
    cheaper than gathering the Q pairs' centres and reducing their differences."""
    d = centres[..., :, None, :] - centres[..., None, :, :]
    distance = jnp.sqrt(jnp.square(d[..., 0]) + jnp.square(d[..., 1]) + jnp.square(d[..., 2]))
    return distance - radii[:, None] - radii[None, :]


def _nearest(clearance: jax.Array, n: int) -> jax.Array:
    """The n indices (int32) of the smallest clearances."""
    return jax.lax.top_k(-clearance, n)[1].astype(jnp.int32)


def _sphere_rows(c: Context, chosen: jax.Array, distance: jax.Array, gradient: jax.Array, tolerance) -> tuple[jax.Array, Rows]:
    """Non-penetration of the chosen spheres from their centres' distance (Cs,) and its gradient
    (Cs, 3) to a surface: g = distance - r_s + tolerance, rows at the centres."""
    g = distance - c.km.sphere_radii[chosen] + tolerance
    index = point_index(c.km, "spheres", chosen)
    return g, Rows(c.layout.spheres[chosen], c.km.ancestors[index], gradient)


class SceneSpheres:
    """Non-penetration of the Cs candidate spheres nearest the scene: g = sdf(c_s) - r_s + tol_pen."""

    two_sided, tracked, moves_base = False, True, True

    @staticmethod
    def count(km: KeypointModel, scene: Scene) -> int:
        return min(SPHERE_CANDIDATES, km.num_spheres)

    @staticmethod
    def candidates(km, scene, now, ahead, object_pose) -> jax.Array:
        clearance = lambda c: scene_distance(scene, c)[0] - km.sphere_radii  # noqa: E731
        return _nearest(jnp.minimum(clearance(now), clearance(ahead)), SceneSpheres.count(km, scene))

    @staticmethod
    def evaluate(c: Context, chosen: jax.Array) -> tuple[jax.Array, Rows]:
        distance, gradient = scene_distance(c.scene, c.layout.spheres[chosen])
        return _sphere_rows(c, chosen, distance, gradient, c.params.penetration_tolerance)

    @staticmethod
    def switch(c: Context, size: int) -> jax.Array:
        return jnp.full(size, c.params.use_penetration)


class ObjectSpheres:
    """Non-penetration of the Co candidate spheres nearest the moving object (none without one):
    g = c_t sdf_obj(R_t^T (c_s - p_t) / c_t) - r_s + tol_obj, switched by use_penetration."""

    two_sided, tracked, moves_base = False, True, True

    @staticmethod
    def count(km: KeypointModel, scene: Scene) -> int:
        return min(SPHERE_CANDIDATES, km.num_spheres) if scene.object_grid is not None else 0

    @staticmethod
    def candidates(km, scene, now, ahead, object_pose) -> jax.Array:
        clearance = lambda c: object_distance(scene.object_grid, object_pose, c)[0] - km.sphere_radii  # noqa: E731
        return _nearest(jnp.minimum(clearance(now), clearance(ahead)), ObjectSpheres.count(km, scene))

    @staticmethod
    def evaluate(c: Context, chosen: jax.Array) -> tuple[jax.Array, Rows]:
        distance, gradient = object_distance(c.scene.object_grid, c.object_pose, c.layout.spheres[chosen])
        return _sphere_rows(c, chosen, distance, gradient, c.params.object_penetration_tolerance)

    @staticmethod
    def switch(c: Context, size: int) -> jax.Array:
        return jnp.full(size, c.params.use_penetration)


class Sticking:
    """Foot sticking, four per sole probe p of a foot in stance, tol_stick -+ (xy_p - xy_p,prev):
    g = [tol - d; tol + d] over d (P, 2) flattened, both sides on the rows of d (x, y per probe).
    A stance foot's toe probes are held always, its other probes while they touch: within
    sticking_contact_distance of the scene at the frame before. So a foot flat on the ground
    keeps its place, and one whose heel lifts (the source's toe still, its heel rising) pitches
    about its toe instead of rising whole with its heel held."""

    two_sided, tracked, moves_base = True, False, True

    @staticmethod
    def count(km: KeypointModel, scene: Scene) -> int:
        return 4 * km.probe_foot.shape[0]

    @staticmethod
    def candidates(km, scene, now, ahead, object_pose) -> jax.Array:
        return jnp.zeros(0, jnp.int32)

    @staticmethod
    def evaluate(c: Context, chosen: jax.Array) -> tuple[jax.Array, Rows]:
        probes = c.layout.probes
        num_probes = probes.shape[0]
        delta = probes[:, :2] - c.probes_prev.points[:, :2]  # (P, 2)
        tolerance = c.params.sticking_tolerance
        g = jnp.concatenate([tolerance - delta, tolerance + delta]).reshape(-1)
        index = jnp.repeat(point_index(c.km, "probes", jnp.arange(num_probes)), 2)
        axes_xy = jnp.tile(jnp.eye(3, dtype=probes.dtype)[:2], (num_probes, 1))  # (2P, 3)
        return g, Rows(jnp.repeat(probes, 2, axis=0), c.km.ancestors[index], axes_xy)

    @staticmethod
    def switch(c: Context, size: int) -> jax.Array:
        clearance = c.probes_prev.clearance  # (P,)
        touching = (clearance <= c.params.sticking_contact_distance).astype(clearance.dtype)
        held = c.stance[c.km.probe_foot] * jnp.maximum(c.km.probe_toe, touching)  # (P,)
        return jnp.tile(jnp.repeat(held, 2), 2) * c.params.use_sticking


class SelfPairs:
    """Self-collision of the Cp candidate sphere pairs (i, j) with the smallest gaps:
    g = |c_i - c_j| - r_i - r_j + tol_self. A candidate is the flat index i S + j into the
    (S, S) pair matrix. Its row is n^T (J(c_i) - J(c_j)), n = (c_i - c_j) / |c_i - c_j|, formed
    as the Jacobian of c_i along n with ancestors A_i - A_j and no base columns: the base columns
    are n - n = 0 and (c_i - c_j) x n = 0, a joint moving both spheres adds nothing, and a joint
    moving only c_j gives -n^T J_j(c_j) = -n^T J_j(c_i) (its rotation column a . (r x n) is the
    same at both centres, r x n being equal)."""

    two_sided, tracked, moves_base = False, True, False

    @staticmethod
    def count(km: KeypointModel, scene: Scene) -> int:
        return min(PAIR_CANDIDATES, km.self_pairs.shape[0])

    @staticmethod
    def candidates(km, scene, now, ahead, object_pose) -> jax.Array:
        # the smaller gap of the two (S, S) matrices, then the Q pairs'
        gaps = jnp.minimum(sphere_gaps(km.sphere_radii, now), sphere_gaps(km.sphere_radii, ahead)).reshape(-1)[km.self_pairs]
        return km.self_pairs[_nearest(gaps, SelfPairs.count(km, scene))].astype(jnp.int32)

    @staticmethod
    def evaluate(c: Context, chosen: jax.Array) -> tuple[jax.Array, Rows]:
        km, centres = c.km, c.layout.spheres
        s = max(km.num_spheres, 1)
        i, j = chosen // s, chosen % s
        between = centres[i] - centres[j]
        gap = jnp.linalg.norm(between, axis=-1)
        g = gap - km.sphere_radii[i] - km.sphere_radii[j] + c.params.self_collision_tolerance
        direction = between / jnp.maximum(gap, 1e-9)[:, None]
        ancestors = km.ancestors[point_index(km, "spheres", i)] - km.ancestors[point_index(km, "spheres", j)]
        return g, Rows(centres[i], ancestors, direction)

    @staticmethod
    def switch(c: Context, size: int) -> jax.Array:
        return jnp.full(size, c.params.use_self_collision)


FAMILIES = (SceneSpheres, ObjectSpheres, Sticking, SelfPairs)


def blocks(km: KeypointModel, scene: Scene) -> tuple[Block, ...]:
    """The Block of each of FAMILIES, in order."""
    out = []
    for family in FAMILIES:
        size = family.count(km, scene)
        out.append(Block(size, size // 2 if family.two_sided else size, family.two_sided, family.tracked, family.moves_base))
    return tuple(out)


def num_constraints(km: KeypointModel, scene: Scene) -> int:
    """M: the families' values, stacked."""
    return sum(block.size for block in blocks(km, scene))


def num_pair_candidates(km: KeypointModel) -> int:
    """Cp: sphere pairs constrained per frame."""
    return min(PAIR_CANDIDATES, km.self_pairs.shape[0])


def candidates(
    km: KeypointModel, scene: Scene, points: jax.Array, previous: jax.Array, object_pose: ObjectPose | None = None
) -> tuple[jax.Array, ...]:
    """Each family's candidates for the next frame (int32 indices; empty for a family without
    candidates or constraints): the spheres nearest the scene, those nearest the moving object
    at object_pose (with scene.object_grid), the tested pairs with the smallest gaps.

    points (N, 3): all tracked points at this frame's solution; previous (S, 3): the sphere
    centres at the frame before. A sphere (pair) ranks by the smaller of its clearance (gap) now
    and at the centres extrapolated one frame ahead, 2 c - c_prev: a pair closing fast is taken
    before it is close.
    """
    now = split_points(km, points).spheres
    ahead = 2.0 * now - previous
    return tuple(
        family.candidates(km, scene, now, ahead, object_pose) if block.size and block.tracked else jnp.zeros(0, jnp.int32)
        for family, block in zip(FAMILIES, blocks(km, scene))
    )


def _split(values: jax.Array, sizes) -> list[jax.Array]:
    """values split into consecutive parts of the given sizes."""
    offsets, total = [], 0
    for size in sizes[:-1]:
        total += size
        offsets.append(total)
    return jnp.split(values, offsets)


def carried_multipliers(layout: tuple[Block, ...], multipliers, old, new) -> jax.Array:
    """Multipliers (M,) for the candidates new, taken over from those of old: a sphere (pair)
    keeps its multiplier while it stays a constrained candidate, a new one starts at 0; an
    untracked family's multipliers stay as they are."""
    keep = lambda n, o, mu: (n[:, None] == o[None, :]).astype(mu.dtype) @ mu  # noqa: E731
    parts = _split(multipliers, [block.size for block in layout])
    return jnp.concatenate([
        keep(n, o, mu) if block.tracked else mu for block, mu, o, n in zip(layout, parts, old, new)
    ])


def evaluate(
    km: KeypointModel,
    params: SolverParams,
    scene: Scene,
    kin: PointKinematics,
    probe_prev: ProbesBefore,
    stance,
    chosen,
    object_pose: ObjectPose | None = None,
) -> Evaluated:
    """All constraint values g (M,), their switches (M,) and the rows U (R, nv) of their
    Jacobian G = dg/dq: each family of FAMILIES evaluated and stacked in order, every row in one
    kinematics.directional_jacobian product, base columns zero where the family has none; a
    two-sided family's values share its rows (see jacobian_times).

    kin: the kinematics of all tracked points; probe_prev: the sole probes of the previous
    frame (ProbesBefore, made once per frame by probes_before); stance (2,) 1.0 for a foot in stance; chosen: this frame's candidates
    (candidates); object_pose: the moving object's pose at this frame, or None.
    """
    context = Context(km, params, scene, split_points(km, kin.points), probe_prev, stance, object_pose)
    values, switches, specs, moves_base = [], [], [], []
    for family, block, indices in zip(FAMILIES, blocks(km, scene), chosen):
        if block.size == 0:
            continue
        g, rows = family.evaluate(context, indices)
        values.append(g)
        switches.append(family.switch(context, block.size))
        specs.append(rows)
        moves_base.append(jnp.full(block.rows, float(block.moves_base)))
    dtype, nv = kin.points.dtype, km.lower.shape[0] + 6
    if not values:
        return Evaluated(jnp.zeros(0, dtype), jnp.zeros(0, dtype), jnp.zeros((0, nv), dtype))
    points, ancestors, directions = (jnp.concatenate(parts) for parts in zip(*specs))
    rows = directional_jacobian(km, kin, points, ancestors, directions)
    base = jnp.concatenate(moves_base).astype(rows.dtype)[:, None]
    rows = jnp.concatenate([rows[:, :6] * base, rows[:, 6:]], axis=1)
    g = jnp.concatenate(values)
    return Evaluated(g, jnp.concatenate(switches).astype(g.dtype), rows)


def jacobian_times(layout: tuple[Block, ...], rows: jax.Array, dq: jax.Array) -> jax.Array:
    """G dq (M,) from the rows U (R, nv) of evaluate."""
    u = _split(rows @ dq, [block.rows for block in layout])
    return jnp.concatenate([jnp.concatenate([-part, part]) if block.two_sided else part for block, part in zip(layout, u)])


def jacobian_transpose_times(layout: tuple[Block, ...], rows: jax.Array, v: jax.Array) -> jax.Array:
    """G^T v (nv,) for v (M,), from the rows U (R, nv) of evaluate."""
    return rows.T @ _row_values(layout, v, lambda low, high: high - low)


def row_weights(layout: tuple[Block, ...], d: jax.Array) -> jax.Array:
    """w (R,) with G^T diag(d) G = U^T diag(w) U for d (M,): a two-sided row's sides add."""
    return _row_values(layout, d, lambda low, high: low + high)


def _row_values(layout: tuple[Block, ...], values: jax.Array, combine) -> jax.Array:
    """values (M,) mapped onto the rows (R,): a two-sided family's halves combined."""
    parts = _split(values, [block.size for block in layout])
    return jnp.concatenate([
        combine(*jnp.split(part, 2)) if block.two_sided else part for block, part in zip(layout, parts)
    ])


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
