"""The interaction mesh and its Laplacian energy, prepared on the host.

Per frame, the mesh vertices are the K mapped source keypoints followed by S scene points
(the ground grid, then the points of a moving object when the clip has one).
Their topology is the Delaunay tetrahedralisation (scipy); the graph is the union of the six
edges of every tetrahedron. With uniform weights the Laplacian coordinate of vertex i is

    delta_i = v_i - (1 / |N(i)|) * sum_{j in N(i)} v_j,     i.e.  delta = L @ V.

The robot mesh is the same vertex list with keypoint k replaced by the robot point P_k; the
scene points are shared. So the residual is L[:, :K] @ (P - P_src) and the energy

    E(P) = sum_i w_i |delta_i(robot) - delta_i(source)|^2 = sum_d (P_d - S_d)^T H (P_d - S_d),
    H = L_K^T W L_K  (K, K),

where S = P_src are the scaled source keypoints and d runs over x, y, z. The solver only needs
a square root C of H (H = C^T C), so that E = |C (P - S)|^2: a (K, K) matrix per frame instead
of the whole (V, V) Laplacian.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import Delaunay

from .cores import usable_cores


# Qhull options of the tetrahedralisation. "QJ" joggles the input by about 1e-11 of its extent
# instead of merging the degenerate facets that the coplanar ground grid creates: the result is
# the Delaunay tetrahedralisation of the joggled points (every vertex kept, ties between
# cospherical points broken by the joggle, deterministically: Qhull's fixed default seed), and
# is cheaper than merging (docs/HISTORY.md). Joggled Delaunay needs
# five points: four or fewer (one tetrahedron at most) take scipy's default options.
QHULL_OPTIONS = "QJ"


# The six edges (vertex pairs) of a tetrahedron.
TETRAHEDRON_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def delaunay_simplices(vertices: np.ndarray) -> np.ndarray:
    """The M Delaunay tetrahedra (M, 4) (vertex indices) of (V, 3) vertices."""
    options = QHULL_OPTIONS if len(vertices) > 4 else None
    return Delaunay(vertices, qhull_options=options).simplices


def delaunay_edges(vertices: np.ndarray) -> np.ndarray:
    """Edges (6M, 2) of the M Delaunay tetrahedra of (V, 3) vertices; shared edges repeat."""
    return delaunay_simplices(vertices)[:, TETRAHEDRON_EDGES].reshape(-1, 2)


def adjacency_matrix(num_vertices: int, edges: np.ndarray) -> np.ndarray:
    """Symmetric 0/1 adjacency (V, V) of edges (E, 2), which may repeat."""
    adjacency = np.zeros((num_vertices, num_vertices))
    adjacency[edges[:, 0], edges[:, 1]] = 1.0
    adjacency[edges[:, 1], edges[:, 0]] = 1.0
    return adjacency


def laplacian_from_adjacency(adjacency: np.ndarray) -> np.ndarray:
    """Uniform Laplacian (..., V, V): L = I - D^-1 A; isolated vertices get a zero row."""
    degree = adjacency.sum(axis=-1, keepdims=True)
    laplacian = np.eye(adjacency.shape[-1]) - adjacency / np.maximum(degree, 1.0)
    return np.where(degree > 0, laplacian, 0.0)


def uniform_laplacian(num_vertices: int, edges: np.ndarray) -> np.ndarray:
    """Dense uniform graph Laplacian (V, V) of edges (E, 2) that may repeat."""
    return laplacian_from_adjacency(adjacency_matrix(num_vertices, edges))


def energy_matrix(laplacian: np.ndarray, num_keypoints: int, vertex_weight) -> np.ndarray:
    """H = L_K^T W L_K (..., K, K) from Laplacians (..., V, V); L_K = the first K columns."""
    return _weighted_gram(laplacian[..., :, :num_keypoints], vertex_weight)


def _weighted_gram(l_k: np.ndarray, vertex_weight) -> np.ndarray:
    """L_K^T W L_K (..., K, K) of (..., V, K) L_K and weights w (V,) or a number."""
    weights = np.broadcast_to(np.asarray(vertex_weight, dtype=float), l_k.shape[-2:-1])
    return np.swapaxes(l_k * weights[:, None], -1, -2) @ l_k


def energy_matrices(simplices: list[np.ndarray], num_vertices: int, num_keypoints: int, vertex_weight) -> np.ndarray:
    """H (T, K, K) of T frames from their Delaunay tetrahedra (M_t, 4) over num_vertices
    vertices: energy_matrix of their uniform Laplacians, of which only the first K columns
    (and the vertex degrees) are formed, from one boolean adjacency (T, V, V)."""
    v = num_vertices
    frame = np.repeat(np.arange(len(simplices)) * (v * v), 6 * np.array([len(s) for s in simplices]))
    edges = np.concatenate(simplices)[:, TETRAHEDRON_EDGES].reshape(-1, 2)  # (sum of 6 M_t, 2)
    adjacency = np.zeros(len(simplices) * v * v, dtype=bool)  # flat (T, V, V)
    adjacency[frame + edges[:, 0] * v + edges[:, 1]] = True
    adjacency = adjacency.reshape(len(simplices), v, v)
    adjacency |= np.swapaxes(adjacency, -1, -2)  # symmetric
    degree = adjacency.sum(axis=-1, keepdims=True)  # (T, V, 1)
    l_k = np.eye(v, num_keypoints) - adjacency[..., :num_keypoints] / np.maximum(degree, 1)
    return _weighted_gram(np.where(degree > 0, l_k, 0.0), vertex_weight)


def laplacian_energy_matrix(
    keypoints: np.ndarray, scene_points: np.ndarray, vertex_weight: float | np.ndarray
) -> np.ndarray:
    """H (K, K) for one frame, from keypoints (K, 3) and scene points (S, 3)."""
    vertices = np.concatenate([keypoints, scene_points], axis=0)
    laplacian = uniform_laplacian(len(vertices), delaunay_edges(vertices))
    return energy_matrix(laplacian, len(keypoints), vertex_weight)


def matrix_sqrt(h: np.ndarray) -> np.ndarray:
    """C with C^T C = H for a symmetric positive semi-definite (..., K, K) H: the transposed
    Cholesky factor (upper triangular) where every H of the batch is positive definite, else
    sqrt(Lambda) U^T from H = U Lambda U^T (eigh, 20x the cost on (19, 14, 14))."""
    try:
        return np.swapaxes(np.linalg.cholesky(h), -1, -2)
    except np.linalg.LinAlgError:
        eigenvalues, eigenvectors = np.linalg.eigh(h)
        return np.sqrt(np.clip(eigenvalues, 0.0, None))[..., :, None] * np.swapaxes(eigenvectors, -1, -2)


def ground_grid(keypoints: np.ndarray, size: int, margin: float, height: float = 0.0) -> np.ndarray:
    """size x size grids (..., size^2, 3) at z = height over the keypoints' (..., K, 3) xy box
    grown by margin."""
    low = keypoints[..., :, :2].min(axis=-2) - margin  # (..., 2)
    high = keypoints[..., :, :2].max(axis=-2) + margin
    u = np.linspace(0.0, 1.0, size)
    uu, vv = np.meshgrid(u, u, indexing="ij")
    fractions = np.stack([uu.ravel(), vv.ravel()], axis=-1)  # (size^2, 2)
    grid = low[..., None, :] + fractions * (high - low)[..., None, :]
    return np.concatenate([grid, np.full(grid.shape[:-1] + (1,), height)], axis=-1)


def topology_frames(num_frames: int, topology_interval: int) -> np.ndarray:
    """The frame (T',) at which each block of topology_interval frames (frames b n to
    min((b + 1) n, T) - 1, T' = ceil(T / n)) is tetrahedralised: its middle frame
    (start + end - 1) // 2, so that no frame is more than n / 2 frames from its topology's."""
    if topology_interval < 1:
        raise ValueError(f"topology_interval must be >= 1, got {topology_interval}")
    starts = np.arange(0, num_frames, topology_interval)
    return (starts + np.minimum(starts + topology_interval, num_frames) - 1) // 2


def mesh_vertices(
    keypoints: np.ndarray,
    grid_size: int,
    grid_margin: float,
    topology_interval: int = 1,
    scene_points: np.ndarray | None = None,
    object_points: np.ndarray | None = None,
) -> np.ndarray:
    """The interaction-mesh vertices (T', V, 3) of the topology_frames(T, topology_interval) of
    keypoints (T, K, 3): the keypoints, then the scene points, then the object points (see
    clip_laplacian_sqrt)."""
    frames = topology_frames(len(keypoints), topology_interval)
    sampled = keypoints[frames]  # (T', K, 3)
    if scene_points is None:
        scene = [ground_grid(sampled, grid_size, grid_margin)]
    else:
        if np.shape(scene_points)[:1] != np.shape(keypoints)[:1] or np.shape(scene_points)[-1:] != (3,):
            raise ValueError(
                f"scene_points must have shape ({len(keypoints)}, S, 3), got {np.shape(scene_points)}"
            )
        scene = [np.asarray(scene_points, dtype=float)[frames]]
    if object_points is not None:
        if np.shape(object_points)[:1] != np.shape(keypoints)[:1] or np.shape(object_points)[-1:] != (3,):
            raise ValueError(
                f"object_points must have shape ({len(keypoints)}, N, 3), got {np.shape(object_points)}"
            )
        scene.append(np.asarray(object_points, dtype=float)[frames])
    return np.concatenate([sampled, *scene], axis=1)


def frame_simplices(vertices: np.ndarray, workers: int | None = None) -> list[np.ndarray]:
    """delaunay_simplices of every frame of vertices (T', V, 3), in `workers` threads (Qhull
    releases the GIL; default: one per usable core)."""
    workers = workers or usable_cores()
    if workers == 1 or len(vertices) < 8:
        return [delaunay_simplices(frame) for frame in vertices]
    with ThreadPoolExecutor(workers) as pool:
        return list(pool.map(delaunay_simplices, vertices))


def clip_laplacian_sqrt(
    keypoints: np.ndarray,
    vertex_weight: float,
    grid_size: int,
    grid_margin: float,
    workers: int | None = None,
    topology_interval: int = 1,
    scene_points: np.ndarray | None = None,
    object_points: np.ndarray | None = None,
) -> np.ndarray:
    """C (T', K, K) of each topology block of keypoints (T, K, 3) and the scene's points
    (T' = ceil(T / topology_interval); frame t's C is row t // topology_interval).

    scene_points: (T, S, 3) per-frame scene points (terrain samples, scene/samples.py), or
    None for flat ground at z = 0, whose scene points are the ground_grid(grid_size,
    grid_margin) under each frame's keypoints.

    object_points: (T, N, 3) points of a moving object, appended to each frame's vertices
    after those scene points (vertices = keypoints + grid or terrain samples + object
    points), or None.

    With uniform weights C depends only on the mesh topology, so topology_interval = n
    tetrahedralises one frame of every block of n frames, its middle one (topology_frames),
    whose C is the whole block's (1: every frame, as the reference). The Delaunay calls run
    in threads (frame_simplices); the Laplacians, H and C of all blocks are then computed at
    once.

    A sampled frame's topology is recomputed, not checked for reuse (docs/PERFORMANCE.md, the
    topology interval, says why).
    """
    vertices = mesh_vertices(keypoints, grid_size, grid_margin, topology_interval, scene_points, object_points)
    simplices = frame_simplices(vertices, workers)
    h = energy_matrices(simplices, vertices.shape[1], keypoints.shape[1], vertex_weight)
    return matrix_sqrt(h)


def laplacian_energy(c: np.ndarray, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """E = |C (P - S)|^2 per frame: c (..., K, K), points and targets (..., K, 3) -> (...)."""
    residual = np.einsum("...kl,...ld->...kd", c, points - targets)
    return np.sum(residual**2, axis=(-2, -1))
