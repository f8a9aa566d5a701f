"""Sphere model of a robot's collision geometry, foot sole probes, and self-collision pairs.

Collision geoms: geoms on robot bodies (not the world body, no planes) whose contype or
conaffinity is nonzero. This is how both conventions mark them: the Menagerie G1 MJCF puts
collision geoms in group 3 (class "collision", contype 1) and visuals in group 2 (contype 0);
MuJoCo's URDF import puts <collision> in group 0 (contype 1) and <visual> in group 1
(contype 0). A model where no geom collides falls back to group 3.

Sphere rules (geom frame; every sphere is then expressed in its body's frame):
- sphere: itself.
- every other geom is a convex solid G: box; cylinder and capsule along local z; mesh as its
  convex hull (MuJoCo collides meshes by their convex hull); ellipsoid as the hull of 400 of its
  surface points; any other kind as its bounding box. With e = the median of G's three extents
  (its size: a cylinder's diameter, a box's middle side), tol_G = max(tolerance, 0.1 e)
  (defaults 5 mm and 10 %) and bulge_G = max(min_bulge, 0.5 * bulge * e) (defaults 5 mm and
  0.5, i.e. a quarter of the size), G is covered greedily by spheres B(c, d_G(c) + bulge_G)
  whose centres c lie inside G, d_G(c) being the distance from c to G's boundary:
  1. sample G's surface so that every surface point is within tol_G / 2 of a sample;
  2. candidates: a grid of interior points (through G's centre, spacing a quarter of G's
     thinnest extent);
  3. repeatedly take the candidate that comes within tol_G / 2 of the most uncovered
     samples, until none is left; samples no candidate reaches (sharp corners) get spheres of
     radius bulge_G of their own.
  Guarantees: every point of G is within tol_G of the union of its spheres (coverage), and no
  sphere reaches more than bulge_G outside G (bulge), because B(c, d_G(c)) lies inside G.
  A long cylinder or capsule comes out as a row of spheres along its axis (plus smaller ones
  at a cylinder's rims), a box as larger spheres inside and smaller ones at its corners.
- Feet: spheres bulge below a flat sole by up to bulge_G; terrain contact of the feet is better
  taken at the sole probes (exact points of the sole).

Sole probes of a foot: the lowest points of the foot's collision geometry at the default pose
(qpos0 with neutral joints): among the candidate extreme points of its geoms (box corners,
hull vertices, the lowest points of spheres and capsule ends, points of cylinder rims), those
within ``band`` (5 mm) of the lowest, reduced to the extreme ones along the four diagonals
+-x +-y of the foot's body frame (the corners of the sole).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from ..cache import kept, model_digest
from ..pytrees import pytree_dataclass
from .model import neutral_joint_pose

if TYPE_CHECKING:
    import jax


# geom types as plain ints (mujoco's enum does not compare equal to numpy ints from its left)
SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX, MESH, PLANE = (
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
        mujoco.mjtGeom.mjGEOM_MESH,
        mujoco.mjtGeom.mjGEOM_PLANE,
    )
)


@pytree_dataclass
@dataclass(frozen=True)
class RobotSpheres:
    """Spheres covering a robot's collision geoms.

    body_ids: (S,) int32 body of each sphere; centers: (S, 3) body-frame centres;
    radii: (S,) radii (m); geom_ids: (S,) int32 the geom each sphere covers.
    """

    body_ids: jax.Array | np.ndarray
    centers: jax.Array | np.ndarray
    radii: jax.Array | np.ndarray
    geom_ids: jax.Array | np.ndarray

    @property
    def count(self) -> int:
        return int(np.shape(self.radii)[0])


def collision_geom_ids(model: mujoco.MjModel) -> list[int]:
    """Ids of the collision geoms on robot bodies (see the module docstring)."""
    robot = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] != 0 and model.geom_type[g] != PLANE
    ]
    colliding = [g for g in robot if model.geom_contype[g] or model.geom_conaffinity[g]]
    if not colliding:
        colliding = [g for g in robot if model.geom_group[g] == 3]
    if not colliding:
        raise ValueError("the robot model has no collision geoms (contype/conaffinity or group 3)")
    return colliding


def default_pose_data(model: mujoco.MjModel) -> mujoco.MjData:
    """MjData after mj_kinematics at the default pose: qpos0 with neutral (clipped) joints."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[7:] = neutral_joint_pose(model)
    mujoco.mj_kinematics(model, data)
    return data


# ---------------------------------------------------------------------------------------------
# convex solids in their geom frame


@dataclass(frozen=True)
class Solid:
    """A convex solid in its geom frame: kind, parameters, axis-aligned bounds (2, 3)."""

    kind: str  # "box" | "cylinder" | "capsule" | "hull"
    size: np.ndarray  # box: half extents (3,); cylinder/capsule: (radius, half length)
    planes: np.ndarray | None  # hull: (F, 4) rows (n, b) with n . x + b <= 0 inside
    points: np.ndarray | None  # hull: (V, 3) vertices
    bounds: np.ndarray
    triangles: np.ndarray | None = None  # hull: (F, 3) indices into points of its facets


def hull_solid(points: np.ndarray) -> Solid:
    """The convex hull of points (N, 3) as a solid."""
    hull = ConvexHull(points)
    used = np.zeros(len(points), dtype=bool)
    used[hull.simplices] = True  # hull.vertices (np.unique of the simplices), without sorting
    vertices = points[used]
    triangles = (np.cumsum(used) - 1)[hull.simplices]
    bounds = np.stack([vertices.min(axis=0), vertices.max(axis=0)])
    return Solid("hull", np.zeros(3), hull.equations, vertices, bounds, triangles)


def geom_solid(model: mujoco.MjModel, g: int) -> Solid:
    """The convex solid of a non-sphere geom, in its geom frame."""
    kind, size = int(model.geom_type[g]), np.asarray(model.geom_size[g], dtype=np.float64)
    if kind == BOX:
        return Solid("box", size.copy(), None, None, np.stack([-size, size]))
    if kind in (CYLINDER, CAPSULE):
        r, h = size[0], size[1]
        z = h + (r if kind == CAPSULE else 0.0)
        half = np.array([r, r, z])
        name = "cylinder" if kind == CYLINDER else "capsule"
        return Solid(name, np.array([r, h]), None, None, np.stack([-half, half]))
    if kind == MESH and model.geom_dataid[g] >= 0:
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        return hull_solid(np.asarray(model.mesh_vert[start : start + count], dtype=np.float64))
    if kind == ELLIPSOID:
        return hull_solid(unit_sphere_points(400) * size)
    aabb = np.asarray(model.geom_aabb[g], dtype=np.float64)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    return hull_solid(aabb[:3] + aabb[3:] * signs)


def unit_sphere_points(n: int) -> np.ndarray:
    """(n, 3) Fibonacci points on the unit sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5**0.5) * i
    rho = np.sqrt(1.0 - z**2)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=-1)


def _inner_distance(solid: Solid, x: np.ndarray) -> np.ndarray:
    """(N,) distance from points x (N, 3) to the solid's boundary; negative outside (for box,
    cylinder and capsule the exact signed distance inside; for hulls the plane bound)."""
    if solid.kind == "box":
        return np.min(solid.size - np.abs(x), axis=-1)
    if solid.kind == "cylinder":
        r, h = solid.size
        return np.minimum(r - np.linalg.norm(x[:, :2], axis=-1), h - np.abs(x[:, 2]))
    if solid.kind == "capsule":
        r, h = solid.size
        axis_point = np.zeros_like(x)
        axis_point[:, 2] = np.clip(x[:, 2], -h, h)
        return r - np.linalg.norm(x - axis_point, axis=-1)
    heights = x @ solid.planes[:, :3].T  # (N, F) n . x; one product of these shapes and
    heights += solid.planes[:, 3]  # layouts, as BLAS rounds by them; + b in place
    return -np.max(heights, axis=-1)  # the min of -(n . x + b)


def _triangle_samples(vertices: np.ndarray, triangles: np.ndarray, spacing: float) -> np.ndarray:
    """(N, 3) distinct points, rounded to 7 decimals (_rounded_unique), of barycentric grids on
    the triangles (F, 3) (indices into vertices (V, 3)) such that every point of a triangle is
    within spacing of one (sub-triangles with longest edge <= spacing * sqrt(3)). The grids'
    corners are the triangles' vertices; their other points, of triangle (a, b, c), are
    (w0 a + w1 b) + w2 c, coordinate by coordinate."""
    used = np.zeros(len(vertices), dtype=bool)
    used[triangles] = True
    corners = vertices.T[:, triangles]  # (3, F, 3): coordinate, triangle, corner
    edges = np.empty((3, len(triangles)))  # squared length of the edge into each corner
    for k in range(3):
        edge = corners[:, :, k] - corners[:, :, k - 1]
        edges[k] = (edge[0] ** 2 + edge[1] ** 2) + edge[2] ** 2
    splits = np.maximum(1, np.ceil(np.sqrt(edges.max(axis=0)) / (spacing * np.sqrt(3.0))))
    split = np.flatnonzero(splits > 1)  # the others have no points but their corners
    split = split[np.argsort(splits[split], kind="stable")]
    corners, groups = corners[:, split, None], np.bincount(splits[split].astype(int))
    out, first = [vertices[used].T], 0  # (3, M) coordinates of the points
    for n, count in enumerate(groups):
        if count:
            tri = corners[:, first : first + count]  # (3, F_n, 1, 3)
            w = _barycentric(n)  # (B, 3)
            points = w[:, 0] * tri[..., 0]  # (3, F_n, B)
            points += w[:, 1] * tri[..., 1]
            points += w[:, 2] * tri[..., 2]
            out.append(points.reshape(3, -1))
            first += count
    return _rounded_unique(np.concatenate(out, axis=1).T)


@functools.cache
def _barycentric(n: int) -> np.ndarray:
    """(B, 3) barycentric weights (1 - u - v, u, v), u = i / n, v = j / n, of the points i + j <=
    n of a triangle's grid but its corners."""
    i, j = np.nonzero(np.tri(n + 1, dtype=bool)[::-1])  # i + j <= n
    keep = (i < n) & (j < n) & (i + j > 0)
    u, v = i[keep] / n, j[keep] / n
    w = np.stack([1.0 - u - v, u, v], axis=-1)
    w.flags.writeable = False
    return w


def surface_samples(
    solid: Solid, spacing: float, triangles: np.ndarray | None = None
) -> np.ndarray:
    """(N, 3) points on the solid's surface, every surface point within ~spacing of one.

    triangles: (F, 3) indices into a hull's points of a triangulation of its surface (the
    cover passes the solid's own); default that of ConvexHull(solid.points), which can
    triangulate flat faces differently (the metrics' surface samples).
    """
    if solid.kind == "box":
        e = solid.size
        out = []
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            nu = max(1, int(np.ceil(2 * e[u] / (spacing * np.sqrt(2.0)))))
            nv = max(1, int(np.ceil(2 * e[v] / (spacing * np.sqrt(2.0)))))
            gu, gv = np.meshgrid(np.linspace(-e[u], e[u], nu + 1), np.linspace(-e[v], e[v], nv + 1))
            for sign in (-1.0, 1.0):
                face = np.zeros((gu.size, 3))
                face[:, u], face[:, v], face[:, axis] = gu.ravel(), gv.ravel(), sign * e[axis]
                out.append(face)
        return np.concatenate(out)
    if solid.kind in ("cylinder", "capsule"):
        r, h = solid.size
        step = spacing * np.sqrt(2.0)
        n_around = max(8, int(np.ceil(2 * np.pi * r / step)))
        angle = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
        z = np.linspace(-h, h, max(1, int(np.ceil(2 * h / step))) + 1)
        ga, gz = np.meshgrid(angle, z)
        side = np.stack([r * np.cos(ga.ravel()), r * np.sin(ga.ravel()), gz.ravel()], axis=-1)
        if solid.kind == "cylinder":
            rho = np.linspace(0.0, r, max(1, int(np.ceil(r / step))) + 1)
            caps = []
            for radius in rho:
                n = max(1, int(np.ceil(2 * np.pi * radius / step)))
                t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
                ring = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(n)], axis=-1)
                for sign in (-1.0, 1.0):
                    caps.append(ring + [0.0, 0.0, sign * h])
            return np.concatenate([side] + caps)
        n_cap = max(50, int(np.ceil(4 * np.pi * r**2 / step**2)))
        ball = unit_sphere_points(n_cap) * r
        ball[:, 2] += np.where(ball[:, 2] >= 0, h, -h)
        return np.concatenate([side, ball])
    if triangles is None:
        triangles = ConvexHull(solid.points).simplices
    return _triangle_samples(solid.points, triangles, spacing)


def _rounded_unique(points: np.ndarray) -> np.ndarray:
    """np.unique(np.round(points, 7), axis=0) of points (N, 3), but for signs of zero (-0.0
    may come out +0.0): the distinct rounded rows, sorted by x, then y, then z, found by
    sorting integer keys, (x, y) then (rank of (x, y), z) rather than rows as records or by
    np.lexsort (docs/HISTORY.md)."""
    scaled = points * 1e7
    np.rint(scaled, out=scaled)  # np.round(points, 7) is scaled / 1e7
    low = scaled.min(axis=0)
    k = np.empty(scaled.shape, dtype=np.int64, order="F")  # integers from low, by column
    np.subtract(scaled, low, out=k, casting="unsafe")
    high = k.max(axis=0)
    if float(high[0] + 1) * float(high[1] + 1) >= 2.0**63:  # beyond 300 m by 300 m
        return np.unique(scaled / 1e7, axis=0)
    xy = k[:, 0] * (high[1] + 1) + k[:, 1]
    order = np.argsort(xy)
    xy = xy[order]
    rank = np.concatenate([[0], np.cumsum(xy[1:] != xy[:-1])])
    key = rank * (high[2] + 1) + k[order, 2]
    second = np.argsort(key)
    order, key = order[second], key[second]
    out = k[order[np.concatenate([[True], key[1:] != key[:-1]])]].astype(float)
    out += low
    out /= 1e7
    return out


def _contained(centers: np.ndarray, radii: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(C, ceil(N / 64)) uint64: bit i of row j (np.packbits order) is set where point i (points
    (N, 3)) lies in sphere j (centers (C, 3), radii (C,)): |c|^2 + |p|^2 - 2 c . p <= r^2."""
    sq = (
        np.sum(centers**2, axis=1)[:, None]
        + np.sum(points**2, axis=1)[None, :]
        - 2.0 * centers @ points.T
    )
    bits = np.zeros((len(centers), -(-len(points) // 64) * 8), dtype=np.uint8)
    bits[:, : -(-len(points) // 8)] = np.packbits(sq <= (radii**2)[:, None], axis=1)
    return bits.view(np.uint64)


def _popcount_table(words: np.ndarray) -> np.ndarray:
    """Number of set bits of each element of words (unsigned integers), as uint8: for numpy < 2,
    which lacks np.bitwise_count."""
    table = np.array([bin(b).count("1") for b in range(256)], dtype=np.uint8)
    return table[words[..., None].view(np.uint8)].sum(axis=-1, dtype=np.uint8)


_popcount = getattr(np, "bitwise_count", _popcount_table)


def _greedy(
    centers: np.ndarray, radii: np.ndarray, samples: np.ndarray, covered: np.ndarray
) -> list[int]:
    """Indices of candidate spheres (centers (C, 3), radii (C,)) chosen greedily, most newly
    contained samples (N, 3) first, until no candidate contains an uncovered sample.
    covered (N,) bool is updated in place."""
    open_ids = np.flatnonzero(~covered)
    points = samples if len(open_ids) == len(samples) else samples[open_ids]
    contains = _contained(centers, radii, points)  # (C, words): bits of the open samples
    alive = np.packbits(np.arange(contains.shape[1] * 64) < len(open_ids)).view(np.uint64)
    counts = _popcount(contains).sum(axis=1, dtype=np.int64)  # newly contained samples
    chosen = []
    while counts.size and counts.max() > 0:
        best = int(np.argmax(counts))
        newly = contains[best] & alive
        alive &= ~newly
        counts -= _popcount(contains & newly).sum(axis=1, dtype=np.int64)  # each leaves once
        chosen.append(best)
    dead = np.unpackbits(alive.view(np.uint8), count=len(open_ids)) == 0
    covered[open_ids[dead]] = True
    return chosen


def _cover(
    solid: Solid, bulge: float, min_bulge: float, tolerance: float, relative_tolerance: float
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy sphere cover of a convex solid: centres (M, 3) and radii (M,), geom frame."""
    lo, hi = solid.bounds
    half_tol = 0.5 * max(tolerance, relative_tolerance * float(np.median(hi - lo)))
    samples = surface_samples(solid, half_tol, solid.triangles)
    step = max(float(np.min(hi - lo)) / 4.0, half_tol)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    axes = [mid[a] + step * np.arange(-(half[a] // step), half[a] // step + 1) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    depth = _inner_distance(solid, grid)
    grid, depth = grid[depth > 0], depth[depth > 0]
    extra = max(min_bulge, bulge * 0.5 * float(np.median(hi - lo)))
    covered = np.zeros(len(samples), dtype=bool)
    chosen = _greedy(grid, depth + extra + half_tol, samples, covered)
    centers, radii = grid[chosen], depth[chosen] + extra
    if not covered.all():  # corners no grid sphere reaches: spheres on the samples themselves
        rest = samples[~covered]
        picked = _greedy(rest, np.full(len(rest), extra + half_tol), samples, covered)
        centers = np.concatenate([centers, rest[picked]])
        radii = np.concatenate([radii, np.full(len(picked), extra)])
    return centers, radii


def _geom_spheres(
    model: mujoco.MjModel,
    g: int,
    bulge: float,
    min_bulge: float,
    tolerance: float,
    relative_tolerance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Spheres of geom g in its body's frame: centres (M, 3), radii (M,)."""
    if model.geom_type[g] == SPHERE:
        local, radii = np.zeros((1, 3)), np.array([float(model.geom_size[g][0])])
    else:
        solid = geom_solid(model, g)
        local, radii = _cover(solid, bulge, min_bulge, tolerance, relative_tolerance)
    return geom_to_body(model, g, local), radii


def geom_to_body(model: mujoco.MjModel, g: int, local: np.ndarray) -> np.ndarray:
    """Points local (M, 3) of geom g's frame in its body's frame: geom_pos + R(geom_quat) local."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g])
    return model.geom_pos[g] + local @ rot.reshape(3, 3).T


def per_geom_points(model: mujoco.MjModel, geoms, points_of) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(body ids (N,), points (N, 3), radii (N,), geom ids (N,)) of geoms, in their order:
    geom g's points and radii from points_of(g) -> ((n, 3) in its body's frame, (n,) or one
    radius for all)."""
    bodies, points, radii, geom_ids = [], [], [], []
    for g in geoms:
        p, r = points_of(g)
        points.append(p)
        radii.append(np.broadcast_to(r, len(p)))
        bodies.append(np.full(len(p), model.geom_bodyid[g]))
        geom_ids.append(np.full(len(p), g))
    return np.concatenate(bodies), np.concatenate(points), np.concatenate(radii), np.concatenate(geom_ids)


def robot_spheres(
    model: mujoco.MjModel,
    tolerance: float = 0.005,
    relative_tolerance: float = 0.1,
    bulge: float = 0.5,
    min_bulge: float = 0.005,
    visual_bodies: tuple[str, ...] = (),
) -> RobotSpheres:
    """Spheres covering every collision geom of model (rules in the module docstring), kept on
    disk per model and settings (cache.kept).

    visual_bodies: names of bodies whose non-colliding geoms (visual meshes) are covered too,
    for models whose collision geometry of a body is too sparse (the Menagerie G1's feet are 4
    small spheres each).
    """
    if not (tolerance > 0 and bulge >= 0 and min_bulge > 0):
        raise ValueError(
            f"tolerance and min_bulge must be positive and bulge >= 0, got {tolerance}, "
            f"{min_bulge}, {bulge}"
        )
    geoms = list(collision_geom_ids(model))
    for name in visual_bodies:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise ValueError(f"robot body {name!r} is not in the model")
        geoms += [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == body
            and g not in geoms
            and model.geom_type[g] != PLANE
        ]

    def derive() -> dict[str, np.ndarray]:
        spheres = lambda g: _geom_spheres(model, g, bulge, min_bulge, tolerance, relative_tolerance)  # noqa: E731
        body_ids, centers, radii, geom_ids = per_geom_points(model, sorted(geoms), spheres)
        return dict(body_ids=body_ids.astype(np.int32), centers=centers, radii=radii, geom_ids=geom_ids.astype(np.int32))

    key = (model_digest(model), sorted(geoms), tolerance, relative_tolerance, bulge, min_bulge)
    return RobotSpheres(**kept("robot_spheres", key, derive, sources=[__file__]))


def sphere_world_centers(data: mujoco.MjData, spheres: RobotSpheres) -> np.ndarray:
    """(S, 3) world centres of the spheres for data after mj_kinematics."""
    body = np.asarray(spheres.body_ids)
    rot = data.xmat[body].reshape(-1, 3, 3)
    return data.xpos[body] + np.einsum("sij,sj->si", rot, np.asarray(spheres.centers))


# ---------------------------------------------------------------------------------------------
# sole probes


def rigid_root(model: mujoco.MjModel, body: int) -> int:
    """The body that a body is welded to: itself if it has a joint or hangs from the world."""
    while model.body_jntnum[body] == 0 and model.body_parentid[body] != 0:
        body = int(model.body_parentid[body])
    return body


def _extreme_points(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """(N, 3) world points of geom g among which its lowest points are (default pose)."""
    kind, size = int(model.geom_type[g]), model.geom_size[g]
    center, rot = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
    down_local = rot.T @ np.array([0.0, 0.0, -1.0])
    if kind == SPHERE:
        local = size[0] * down_local[None]
    elif kind == CAPSULE:
        local = np.array([[0.0, 0.0, -size[1]], [0.0, 0.0, size[1]]]) + size[0] * down_local
    elif kind == CYLINDER:
        t = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
        ring = np.stack([size[0] * np.cos(t), size[0] * np.sin(t), np.zeros_like(t)], axis=-1)
        local = np.concatenate([ring - [0, 0, size[1]], ring + [0, 0, size[1]]])
    elif kind == BOX:
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        local = signs * size
    else:
        local = geom_solid(model, g).points
    return center + local @ rot.T


def toe_probes(probes: np.ndarray) -> np.ndarray:
    """Indices of a foot's toe probes among its sole probes (P, 3) in its body frame: the two
    farthest forward (+x), or the one probe of a single-probe sole."""
    return np.argsort(-np.asarray(probes)[:, 0])[:2]


def foot_sole_probes(
    model: mujoco.MjModel, foot_body_names: list[str] | tuple[str, ...], band: float = 0.005
) -> dict[str, np.ndarray]:
    """name -> (P, 3) body-frame sole probe points of each foot (rules in the module docstring).

    A foot's geometry is that of its collision geoms on the body and on bodies welded to it.
    Raises ValueError for an unknown body or a foot without collision geoms.
    """
    data = default_pose_data(model)
    colliding = collision_geom_ids(model)
    probes = {}
    for name in foot_body_names:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise ValueError(f"foot body {name!r} is not in the model")
        root = rigid_root(model, body)
        geoms = [g for g in colliding if rigid_root(model, int(model.geom_bodyid[g])) == root]
        if not geoms:
            raise ValueError(f"foot body {name!r} has no collision geoms to find its sole from")
        world = np.concatenate([_extreme_points(model, data, g) for g in geoms])
        sole = world[world[:, 2] <= world[:, 2].min() + band]
        rot = data.xmat[body].reshape(3, 3)
        local = (sole - data.xpos[body]) @ rot
        picks = []
        for sx in (1.0, -1.0):
            for sy in (1.0, -1.0):
                picks.append(int(np.argmax(sx * local[:, 0] + sy * local[:, 1])))
        probes[name] = local[sorted(set(picks))]
    return probes


# ---------------------------------------------------------------------------------------------
# self-collision


def adjacent_body_pairs(model: mujoco.MjModel, joints: int = 1) -> set[tuple[int, int]]:
    """Pairs (a, b), a < b, of robot bodies that may not be tested for self-collision: bodies
    welded together (no joint between them) and bodies whose welded groups are at most `joints`
    joints apart along the kinematic chain (1: parent and child; 2: also grandparent and
    grandchild, e.g. the G1's pelvis and hip-roll link, whose motor housings touch whenever the
    hip pitches)."""
    root = [rigid_root(model, b) if b else 0 for b in range(model.nbody)]

    def ancestors(group: int) -> list[int]:
        """The welded group itself, then its parent group, ..., `joints` groups up."""
        chain = [group]
        for _ in range(joints):
            parent = model.body_parentid[chain[-1]]
            if not parent:
                break
            chain.append(root[parent])
        return chain

    up = {group: ancestors(group) for group in set(root[1:])}
    pairs = set()
    for a in range(1, model.nbody):
        for b in range(a + 1, model.nbody):
            ra, rb = root[a], root[b]
            if ra in up[rb] or rb in up[ra]:
                pairs.add((a, b))
    return pairs


def self_collision_pairs(
    spheres: RobotSpheres, model: mujoco.MjModel, margin: float = 0.0, joints: int = 2
) -> np.ndarray:
    """(M, 2) int32 sphere index pairs (i < j) on bodies that are not adjacent_body_pairs(model,
    joints) and whose spheres are separated by more than margin at the default pose (pairs
    overlapping at rest are left out).
    """
    data = default_pose_data(model)
    centers = sphere_world_centers(data, spheres)
    radii = np.asarray(spheres.radii)
    body = np.asarray(spheres.body_ids)
    adjacent = adjacent_body_pairs(model, joints)
    i, j = np.triu_indices(len(radii), k=1)
    gap = np.linalg.norm(centers[i] - centers[j], axis=-1) - radii[i] - radii[j]
    lo, hi = np.minimum(body[i], body[j]), np.maximum(body[i], body[j])
    allowed = np.array([a != b and (a, b) not in adjacent for a, b in zip(lo, hi)], dtype=bool)
    keep = allowed & (gap > margin)
    return np.stack([i[keep], j[keep]], axis=-1).astype(np.int32)
