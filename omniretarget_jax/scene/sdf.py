"""Signed-distance grid of a terrain mesh (built on the host) and its JAX trilinear lookup.

Library: libigl (``igl.signed_distance``, pseudonormal sign). It gives exact point-to-triangle
distances through an AABB tree in C++ (a 3 x 3 x 2 m region at 2 cm, 2.25 M points, takes about
1 s on 2 cores) and a robust sign from angle-weighted face/edge/vertex pseudonormals, which is
also defined for open surfaces. trimesh's exact ``nearest.signed_distance`` needs rtree (not a
dependency), gathers candidate triangles per point in Python, and takes its sign from ray
containment, which is meaningless for open terrains.

Sign: positive on the side the face normals point to (above a floor, outside a closed box),
negative behind the faces. With ``ground_plane=True`` the grid holds the SDF of the union of the
mesh and the half-space z <= 0 (``min(mesh_sdf, z)``): boxes standing on an implicit floor.

Resolution and error: values are exact at the grid nodes (spacing h, default 2 cm). The exact
SDF f is 1-Lipschitz, and trilinear interpolation is a convex combination of the 8 corner values
with weights w_i, so |I(p) - f(p)| <= sum_i w_i |c_i - p| <= sqrt(sum_i w_i |c_i - p|^2)
= h * sqrt(sum_axes t_a (1 - t_a)) <= h * sqrt(3) / 2 (1.73 cm at h = 2 cm). Where f is linear
over a cell (the 8 corners and the point are closest to one planar face) trilinear interpolation
is exact, so on floors, treads and box tops the error is float32 rounding only; the bound is
approached only at edges and corners of the terrain and on the medial axis inside solids.

Outside the grid box: the point is clamped to the box (q = clamp(p)) and the distance is
extrapolated linearly along the normal there, d(p) = d(q) + n(q) . (p - q), n(p) = n(q); this is
exact for a plane (a floor continues beyond the box) and continuous across the box faces.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import igl
import numpy as np

from ..pytrees import pytree_dataclass

if TYPE_CHECKING:
    import jax
    import trimesh

SQRT3_HALF = float(np.sqrt(3.0) / 2.0)


@pytree_dataclass
@dataclass(frozen=True)
class SdfGrid:
    """A signed-distance grid: values[i, j, k] = sdf(origin + spacing * (i, j, k)).

    origin: (3,) float32 world position of node (0, 0, 0);
    spacing: () float32 node spacing h (m);
    values: (Nx, Ny, Nz) float32 signed distances (m), Nx, Ny, Nz >= 2.
    """

    origin: jax.Array | np.ndarray
    spacing: jax.Array | np.ndarray
    values: jax.Array | np.ndarray

    @property
    def upper(self) -> np.ndarray:
        """(3,) world position of the last node."""
        shape = np.asarray(np.shape(self.values)) - 1
        return np.asarray(self.origin) + np.asarray(self.spacing) * shape

    @property
    def error_bound(self) -> float:
        """Largest |interpolated - exact| inside the grid: spacing * sqrt(3) / 2."""
        return float(self.spacing) * SQRT3_HALF


def region_of_interest(
    points: np.ndarray, margin: float = 0.3, spacing: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """(lower (3,), upper (3,)): the bounding box of points (..., 3) grown by margin, snapped
    outward to multiples of spacing."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.size == 0:
        raise ValueError("region_of_interest needs at least one point")
    lower = np.floor((pts.min(axis=0) - margin) / spacing) * spacing
    upper = np.ceil((pts.max(axis=0) + margin) / spacing) * spacing
    return lower, upper


def mesh_signed_distance(
    mesh: trimesh.Trimesh, points: np.ndarray, chunk: int = 1_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (N,) and closest surface points (N, 3) of points (N, 3), host side.

    Sign by pseudonormal: positive on the side the face normals point to. Vertices are
    merged and zero-area faces dropped first (pseudonormals need shared edges).
    """
    import trimesh
    clean = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    clean.update_faces(clean.nondegenerate_faces())
    if len(clean.faces) == 0:
        raise ValueError("the mesh has no faces of nonzero area")
    vertices = np.ascontiguousarray(clean.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(clean.faces, dtype=np.int64)
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    dist = np.empty(len(pts))
    closest = np.empty((len(pts), 3))
    for start in range(0, len(pts), chunk):
        block = pts[start : start + chunk]
        s, _, c, _ = igl.signed_distance(
            block, vertices, faces, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
        )
        dist[start : start + chunk] = s
        closest[start : start + chunk] = c
    return dist, closest


def build_sdf_grid(
    mesh: trimesh.Trimesh,
    lower: np.ndarray,
    upper: np.ndarray,
    spacing: float = 0.02,
    ground_plane: bool = False,
) -> SdfGrid:
    """Signed-distance grid of mesh over the box [lower, upper] (3,) with node spacing (m).

    The grid starts at lower and has ceil((upper - lower) / spacing) + 1 nodes per axis (at
    least 2), so it covers upper. ground_plane: take the union with the half-space z <= 0.
    """
    lower = np.asarray(lower, dtype=np.float64).reshape(3)
    upper = np.asarray(upper, dtype=np.float64).reshape(3)
    if not spacing > 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    if np.any(upper <= lower):
        raise ValueError(f"empty grid region: lower {lower.tolist()}, upper {upper.tolist()}")
    if len(mesh.faces) == 0:
        raise ValueError("cannot build a signed-distance grid of a mesh with no faces")
    counts = np.maximum(np.ceil((upper - lower) / spacing - 1e-9).astype(int) + 1, 2)
    axes = [lower[a] + spacing * np.arange(counts[a]) for a in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dist, _ = mesh_signed_distance(mesh, nodes)
    if ground_plane:
        dist = np.minimum(dist, nodes[:, 2])
    return SdfGrid(
        origin=lower.astype(np.float32),
        spacing=np.asarray(spacing, dtype=np.float32),
        values=dist.reshape(tuple(counts)).astype(np.float32),
    )


def _trilinear(grid: SdfGrid, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Trilinear value (...,) and gradient (..., 3) at points (..., 3) inside the grid box."""
    import jax.numpy as jnp
    values = jnp.asarray(grid.values)
    spacing = jnp.asarray(grid.spacing, dtype=values.dtype)
    shape = jnp.asarray(values.shape)
    u = (points - jnp.asarray(grid.origin, dtype=values.dtype)) / spacing
    cell = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, shape - 2)
    t = u - cell
    i, j, k = cell[..., 0], cell[..., 1], cell[..., 2]
    tx, ty, tz = t[..., 0], t[..., 1], t[..., 2]
    c = [[[values[i + a, j + b, k + d] for d in (0, 1)] for b in (0, 1)] for a in (0, 1)]
    # interpolate along z, then y, then x, keeping the partial derivatives
    cz = [[c[a][b][0] + tz * (c[a][b][1] - c[a][b][0]) for b in (0, 1)] for a in (0, 1)]
    dz = [[c[a][b][1] - c[a][b][0] for b in (0, 1)] for a in (0, 1)]
    cy = [cz[a][0] + ty * (cz[a][1] - cz[a][0]) for a in (0, 1)]
    dyz = [dz[a][0] + ty * (dz[a][1] - dz[a][0]) for a in (0, 1)]
    dy = [cz[a][1] - cz[a][0] for a in (0, 1)]
    value = cy[0] + tx * (cy[1] - cy[0])
    grad_x = cy[1] - cy[0]
    grad_y = dy[0] + tx * (dy[1] - dy[0])
    grad_z = dyz[0] + tx * (dyz[1] - dyz[0])
    grad = jnp.stack([grad_x, grad_y, grad_z], axis=-1) / spacing
    return value, grad


def _normalize(v: jax.Array, fallback: jax.Array) -> jax.Array:
    import jax.numpy as jnp
    norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
    safe = jnp.where(norm > 1e-12, norm, 1.0)
    return jnp.where(norm > 1e-12, v / safe, fallback)


def sdf_lookup(grid: SdfGrid, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (...,) and unit normal (..., 3) at world points (..., 3).

    Inside the grid box: trilinear interpolation of the node values, normal = normalised
    gradient of that trilinear field ((0, 0, 1) where the gradient vanishes). Outside: the
    point is clamped to the box and the distance extrapolated along the normal there.
    Pure JAX: jit, vmap and grad work; the grid may be numpy or jax arrays.
    """
    import jax.numpy as jnp
    values = jnp.asarray(grid.values)
    points = jnp.asarray(points, dtype=values.dtype)
    lower = jnp.asarray(grid.origin, dtype=values.dtype)
    upper = lower + jnp.asarray(grid.spacing, dtype=values.dtype) * (jnp.asarray(values.shape) - 1)
    inside = jnp.clip(points, lower, upper)
    value, grad = _trilinear(grid, inside)
    up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], dtype=values.dtype), grad.shape)
    normal = _normalize(grad, up)
    distance = value + jnp.sum(normal * (points - inside), axis=-1)
    return distance, normal


def scaled_sdf_lookup(grid: SdfGrid, points: jax.Array, scale) -> tuple[jax.Array, jax.Array]:
    """Signed distance (...,) and unit normal (..., 3) of the grid's terrain scaled by scale
    (> 0) about the world origin, at points (..., 3).

    Scaling a solid by s scales its distances by s: sdf_s(p) = s * sdf(p / s), with normal
    n_s(p) = n(p / s). The trilinear field and its extrapolation scale the same way, so this is
    exactly sdf_lookup(scaled_grid(grid, s), p) (up to float rounding) without a copy of the
    values: one grid serves every scale, and the scale can be traced data.
    """
    import jax.numpy as jnp
    scale = jnp.asarray(scale, dtype=jnp.asarray(grid.values).dtype)
    distance, normal = sdf_lookup(grid, jnp.asarray(points) / scale)
    return scale * distance, normal


def scaled_grid(grid: SdfGrid, scale: float) -> SdfGrid:
    """The grid of the terrain scaled by scale (> 0) about the origin: origin, spacing and
    values times scale (host arrays)."""
    scale = np.float32(scale)
    return SdfGrid(
        origin=np.asarray(grid.origin, np.float32) * scale,
        spacing=np.asarray(np.asarray(grid.spacing, np.float32) * scale),
        values=np.asarray(grid.values, np.float32) * scale,
    )
