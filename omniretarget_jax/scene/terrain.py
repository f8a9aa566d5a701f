"""Terrain meshes: loading, atomic export, and the Terrain value (its distances and scaling).

Coordinates are taken as stored in the file (metres, +Z up); no axis conversion is applied, so
a glTF exported +Y up must be rotated before use.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..files import write_atomic
from .sdf import (
    SdfGrid,
    build_sdf_grid,
    mesh_signed_distance,
    region_of_interest,
    scaled_grid,
    scaled_sdf_lookup,
    sdf_lookup,
)

if TYPE_CHECKING:
    import jax
    import trimesh

TERRAIN_SUFFIXES = (".obj", ".stl", ".ply", ".gltf", ".glb")


def load_terrain(path: str | Path) -> trimesh.Trimesh:
    """Load a terrain mesh (.obj, .stl, .ply, .gltf, .glb); a scene is concatenated into one
    mesh with its node transforms applied.

    Raises FileNotFoundError for a missing file and ValueError (naming the file) for an
    unsupported suffix, an unreadable file, or a mesh without vertices or faces.
    """
    import trimesh
    path = Path(path).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"terrain mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in TERRAIN_SUFFIXES:
        raise ValueError(
            f"terrain mesh {path}: unsupported file type {suffix!r}; expected one of "
            f"{', '.join(TERRAIN_SUFFIXES)}"
        )
    try:
        loaded = trimesh.load(str(path), file_type=suffix[1:], force="mesh")
    except Exception as err:
        raise ValueError(f"terrain mesh {path} could not be read: {err}") from err
    if not isinstance(loaded, trimesh.Trimesh):
        kind = type(loaded).__name__
        raise ValueError(f"terrain mesh {path} holds no triangle mesh (got {kind})")
    if len(loaded.vertices) == 0 or len(loaded.faces) == 0:
        raise ValueError(
            f"terrain mesh {path} is empty: {len(loaded.vertices)} vertices, "
            f"{len(loaded.faces)} faces"
        )
    if not np.all(np.isfinite(loaded.vertices)):
        raise ValueError(f"terrain mesh {path} has non-finite vertex coordinates")
    return loaded


def write_terrain(mesh: trimesh.Trimesh, path: str | Path) -> Path:
    """Write mesh to path (format from the suffix, one of TERRAIN_SUFFIXES) atomically: to a
    temporary file in the same folder, then renamed over path. Returns the path.

    A .gltf file embeds its buffers; .obj is written without materials.
    """
    path = Path(path).expanduser()
    suffix = path.suffix.lower()
    if suffix not in TERRAIN_SUFFIXES:
        raise ValueError(
            f"cannot write terrain {path}: unsupported file type {suffix!r}; expected one of "
            f"{', '.join(TERRAIN_SUFFIXES)}"
        )
    if suffix == ".gltf":
        data = mesh.export(file_type="gltf", embed_buffers=True)["model.gltf"]
    else:
        data = mesh.export(file_type=suffix[1:])
    if isinstance(data, str):
        data = data.encode("utf-8")
    write_atomic(path, lambda stream: stream.write(data))
    return path


SUPPORT_REACH = 0.1  # metres a surface may lie above a point and still be its support


def _support(mesh: trimesh.Trimesh | None, points: np.ndarray, ground_plane: bool, reach: float, chunk: int = 4096) -> np.ndarray:
    """Terrain.support of mesh (None: flat ground) with or without the floor z = 0."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    floor = 0.0 if ground_plane or mesh is None else -np.inf
    support = np.full(len(points), floor)
    if mesh is not None:
        up = np.asarray(mesh.face_normals)[:, 2] > 1e-3  # walls (vertical faces) hold nothing up
        triangles = np.asarray(mesh.triangles, dtype=np.float64)[up]  # (F, 3, 3)
        for start in range(0, len(points), chunk):
            part = points[start : start + chunk]
            lower, upper = part[:, :2].min(axis=0), part[:, :2].max(axis=0)
            near = (triangles[..., :2].max(axis=1) >= lower).all(axis=1) & (triangles[..., :2].min(axis=1) <= upper).all(axis=1)
            tops = _heights_over(triangles[near], part[:, :2])  # (n, F'), -inf off a triangle
            tops = np.where(tops <= part[:, 2:3] + reach, tops, -np.inf)
            support[start : start + chunk] = np.maximum(support[start : start + chunk], tops.max(axis=1, initial=-np.inf))
    return np.where(np.isfinite(support), support, np.nan)


def _heights_over(triangles: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N, F) z of each triangle (F, 3, 3) at each xy (N, 2) (barycentric test in the xy
    plane), -inf where xy is outside it."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    v0, v1 = (b - a)[:, :2], (c - a)[:, :2]
    v2 = xy[:, None, :] - a[None, :, :2]  # (N, F, 2)
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    u = (v2[..., 0] * v1[:, 1] - v2[..., 1] * v1[:, 0]) / det
    v = (v0[:, 0] * v2[..., 1] - v0[:, 1] * v2[..., 0]) / det
    inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
    z = a[:, 2] + u * (b - a)[:, 2] + v * (c - a)[:, 2]
    return np.where(inside, z, -np.inf)


def terrain_grid(
    mesh: trimesh.Trimesh,
    ground_plane: bool,
    spacing: float = 0.02,
    margin: float = 0.3,
    max_nodes: int = 8_000_000,
) -> SdfGrid:
    """One SDF grid of a whole terrain: its bounding box (with the floor z = 0 when
    ground_plane) grown by margin, at spacing h, coarsened to h' = h * c when the box would
    need more than max_nodes nodes (c the smallest factor that fits, node count ~ V / h'^3).

    Interpolation error inside the box: at most h' * sqrt(3) / 2 (at edges and corners; exact
    on planar parts, see sdf.py), 1.73 cm at h' = 2 cm, 0.87 cm at 1 cm. Outside the box the
    lookup extrapolates along the normal at the box face, which is exact for the floor that
    continues around the terrain (margin > 0 keeps the terrain's edges off the box faces).
    """
    if not (spacing > 0 and margin >= 0 and max_nodes >= 8):
        raise ValueError(
            f"terrain grid needs spacing > 0, margin >= 0, max_nodes >= 8; got {spacing}, {margin}, {max_nodes}"
        )
    lower, upper = np.array(mesh.bounds[0], float), np.array(mesh.bounds[1], float)
    if ground_plane:
        lower[2], upper[2] = min(lower[2], 0.0), max(upper[2], 0.0)
    lower, upper = lower - margin, upper + margin
    h = float(spacing)
    while np.prod(np.ceil((upper - lower) / h) + 1) > max_nodes:
        h *= 1.05
    lower, upper = region_of_interest(np.stack([lower, upper]), 0.0, h)
    return build_sdf_grid(mesh, lower, upper, h, ground_plane=ground_plane)


@dataclass(frozen=True, eq=False)
class Terrain:
    """The scene's ground, in metres, +Z up: flat (mesh None: the plane z = 0) or a mesh.

    mesh: the terrain mesh at this scale, or None for flat ground;
    grid: the SdfGrid of mesh at this scale (None for flat ground, or where no grid was built);
    ground_plane: whether the floor z <= 0 is part of the terrain (solids on a floor): the
    distance is then min(sdf_mesh(p), z);
    scale: the factor about the world origin this terrain is at relative to the mesh as
    loaded (scaled gives the terrain at another one).

    Distances of points p (N, 3): distance (exact, host, libigl), grid_distance (the grid's
    trilinear field, host), lookup (the grid in JAX, with its gradient; the solver's
    grid_lookup of the unscaled grid with a traced scale is the same function), and support
    (the surface's height straight below).
    """

    mesh: trimesh.Trimesh | None = None
    grid: SdfGrid | None = None
    ground_plane: bool = True
    scale: float = 1.0

    def __post_init__(self):
        if self.mesh is None and self.grid is not None:
            raise ValueError("Terrain: an SDF grid needs its mesh (flat ground has neither)")

    @property
    def is_flat(self) -> bool:
        return self.mesh is None

    @classmethod
    def flat(cls) -> Terrain:
        """Flat ground z = 0."""
        return cls()

    @classmethod
    def whole(
        cls,
        mesh: trimesh.Trimesh,
        ground_plane: bool | None = None,
        spacing: float = 0.02,
        max_nodes: int = 8_000_000,
    ) -> Terrain:
        """A mesh terrain with the grid of the whole mesh (terrain_grid); ground_plane None:
        True for a closed (watertight) mesh, taken as solids standing on the floor z = 0, False
        for an open surface, taken as the floor itself."""
        if ground_plane is None:
            ground_plane = bool(mesh.is_watertight)
        return cls(mesh, terrain_grid(mesh, ground_plane, spacing, max_nodes=max_nodes), ground_plane)

    @classmethod
    def from_mesh(
        cls,
        mesh: trimesh.Trimesh,
        points: np.ndarray,
        margin: float = 0.3,
        spacing: float = 0.02,
        ground_plane: bool | None = None,
    ) -> Terrain:
        """A mesh terrain whose grid covers the bounding box of points (..., 3) (the motion's
        keypoints) grown by margin, at the given node spacing; ground_plane None as in whole.
        """
        if ground_plane is None:
            ground_plane = bool(mesh.is_watertight)
        lower, upper = region_of_interest(points, margin, spacing)
        grid = build_sdf_grid(mesh, lower, upper, spacing, ground_plane=ground_plane)
        return cls(mesh=mesh, grid=grid, ground_plane=ground_plane)

    def without_grid(self) -> Terrain:
        """This terrain without its grid (what the exact distance and support need)."""
        return dataclasses.replace(self, grid=None)

    def scaled(self, factor: float) -> Terrain:
        """This terrain scaled by factor (> 0) about the world origin: mesh vertices (float64)
        times factor, the grid by scaled_grid (origin, spacing, values times float32(factor)),
        scale times factor. Flat ground is itself at every scale; factor 1 gives self."""
        factor = float(factor)
        if not np.isfinite(factor) or factor <= 0:
            raise ValueError(f"terrain scale factor must be a positive number, got {factor}")
        if self.is_flat or factor == 1.0:
            return self
        mesh = self.mesh.copy()
        mesh.vertices = np.asarray(self.mesh.vertices, dtype=np.float64) * factor
        grid = None if self.grid is None else scaled_grid(self.grid, factor)
        return Terrain(mesh, grid, self.ground_plane, self.scale * factor)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (N,) of points (..., 3) (host, libigl): z on flat ground,
        sdf_mesh(p), or min(sdf_mesh(p), z) with the ground plane."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.is_flat:
            return points[:, 2].copy()
        distance, _ = mesh_signed_distance(self.mesh, points)
        return np.minimum(distance, points[:, 2]) if self.ground_plane else distance

    def support(self, points: np.ndarray, reach: float = SUPPORT_REACH) -> np.ndarray:
        """z (N,) of the terrain surface straight below points (..., 3): the highest
        upward-facing triangle over each point's xy whose height there is at most the point's
        z + reach (a sole a little inside a box top stands on it; a box top far above, e.g. a
        wall's, is not its support), and the floor z = 0 with the ground plane or on flat
        ground; NaN where there is none.

        A vertical query, unlike the signed distance: a point beside or inside a wall gets the
        floor below it, not the wall's face. O(points x faces) in chunks of points.
        """
        return _support(self.mesh, points, self.ground_plane, reach)

    def grid_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (...,) of points (..., 3) from the grid's trilinear field (float32
        lookup, float64 out; z on flat ground). Within grid.error_bound of distance.

        Looked up by one jitted sdf_lookup over chunks of LOOKUP_CHUNK points (the last one
        padded), so it compiles once per grid shape, not once per array shape. ValueError for a
        mesh terrain without a grid.
        """
        import jax
        points = np.asarray(points)
        if self.is_flat:
            return points[..., 2]
        if self.grid is None:
            raise ValueError("Terrain.grid_distance: this terrain has no SDF grid (use distance)")
        flat = points.reshape(-1, 3).astype(np.float32)
        padded = np.zeros((-(-len(flat) // LOOKUP_CHUNK) * LOOKUP_CHUNK, 3), np.float32)
        padded[: len(flat)] = flat
        # the grid on the device once: a numpy grid (tens of MB) passed to each call is copied
        # by each, and the calls run asynchronously, so hundreds of copies would be held at once
        grid = jax.device_put(self.grid)
        chunks = [_grid_distance()(grid, padded[i : i + LOOKUP_CHUNK]) for i in range(0, len(padded), LOOKUP_CHUNK)]
        distance = np.concatenate([np.asarray(c, dtype=np.float64) for c in chunks])[: len(flat)]
        return distance.reshape(points.shape[:-1])

    def lookup(self, points: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Signed distance (S,) and its gradient (S, 3) at points (S, 3) in JAX: grid_lookup of
        this terrain's grid (at its scale, so looked up at scale 1). ValueError for a mesh
        terrain without a grid."""
        import jax.numpy as jnp
        if not self.is_flat and self.grid is None:
            raise ValueError("Terrain.lookup: this terrain has no SDF grid")
        return grid_lookup(self.grid, 1.0, jnp.asarray(points))


def grid_lookup(grid: SdfGrid | None, scale, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance (S,) and its gradient (S, 3) at points (S, 3) of the terrain whose
    unscaled grid is grid, scaled by scale about the origin: d(p) = s * f(p / s), f the
    grid's trilinear field (scaled_sdf_lookup), so the scale can be traced data; grid None is
    flat ground (z, (0, 0, 1)). Pure JAX (the solver's scene distance).

    The gradient is the exact derivative of the interpolated distance (not its normalised
    direction): near the terrain's edges the trilinear field's gradient is shorter than 1 and
    turns from cell to cell, and a Gauss-Newton model built on the unit normal there predicts
    decreases that the merit does not show, so every step would be rejected.
    """
    import jax
    import jax.numpy as jnp
    if grid is None:
        up = jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], points.dtype), points.shape)
        return points[..., 2], up
    distance = lambda p: scaled_sdf_lookup(grid, p, scale)[0]  # noqa: E731
    return jax.vmap(jax.value_and_grad(distance))(points)


LOOKUP_CHUNK = 8192  # points per call of Terrain.grid_distance's jitted lookup


@functools.cache
def _grid_distance():
    """sdf_lookup's distance (grid, points (S, 3)) -> (S,), jitted on first use."""
    import jax
    return jax.jit(lambda grid, points: sdf_lookup(grid, points)[0])
