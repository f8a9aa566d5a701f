"""The interaction mesh and its Laplacian energy, prepared on the host.

Per frame, the mesh vertices are the K mapped source keypoints followed by S scene points.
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

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
from scipy.spatial import Delaunay


def delaunay_edges(vertices: np.ndarray) -> np.ndarray:
    """Edges (6M, 2) of the M Delaunay tetrahedra of (V, 3) vertices; shared edges repeat."""
    simplices = Delaunay(vertices).simplices  # (M, 4)
    return simplices[:, [0, 0, 0, 1, 1, 2, 1, 2, 3, 2, 3, 3]].reshape(-1, 2, 6).transpose(0, 2, 1).reshape(-1, 2)


def uniform_laplacian(num_vertices: int, edges: np.ndarray) -> np.ndarray:
    """Dense uniform graph Laplacian (V, V): L = I - D^-1 A, from edges (E, 2) that may repeat.

    Isolated vertices get a zero row.
    """
    adjacency = np.zeros((num_vertices, num_vertices))
    adjacency[edges[:, 0], edges[:, 1]] = 1.0
    adjacency[edges[:, 1], edges[:, 0]] = 1.0
    degree = adjacency.sum(axis=1)
    inv_degree = np.where(degree > 0, 1.0 / np.maximum(degree, 1.0), 0.0)
    laplacian = np.eye(num_vertices) - inv_degree[:, None] * adjacency
    laplacian[degree == 0] = 0.0
    return laplacian


def laplacian_energy_matrix(
    keypoints: np.ndarray, scene_points: np.ndarray, vertex_weight: float | np.ndarray
) -> np.ndarray:
    """H = L_K^T W L_K (K, K) for one frame, from keypoints (K, 3) and scene points (S, 3)."""
    vertices = np.concatenate([keypoints, scene_points], axis=0)
    laplacian = uniform_laplacian(len(vertices), delaunay_edges(vertices))
    weights = np.broadcast_to(np.asarray(vertex_weight, dtype=float), (len(vertices),))
    l_k = laplacian[:, : len(keypoints)]  # (V, K)
    return l_k.T @ (weights[:, None] * l_k)


def matrix_sqrt(h: np.ndarray) -> np.ndarray:
    """C with C^T C = H for a symmetric positive semi-definite (..., K, K) H (via eigh)."""
    eigenvalues, eigenvectors = np.linalg.eigh(h)
    return np.sqrt(np.clip(eigenvalues, 0.0, None))[..., :, None] * np.swapaxes(eigenvectors, -1, -2)


def ground_grid(keypoints: np.ndarray, size: int, margin: float, height: float = 0.0) -> np.ndarray:
    """A size x size grid (size^2, 3) at z = height over the keypoints' xy box grown by margin."""
    low = keypoints[:, :2].min(axis=0) - margin
    high = keypoints[:, :2].max(axis=0) + margin
    xs = np.linspace(low[0], high[0], size)
    ys = np.linspace(low[1], high[1], size)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    return np.concatenate([grid, np.full((len(grid), 1), height)], axis=1)


def frame_laplacian_sqrt(
    keypoints: np.ndarray, vertex_weight: float, grid_size: int, grid_margin: float
) -> np.ndarray:
    """C (K, K) of one frame's keypoints (K, 3) over flat ground at z = 0."""
    scene = ground_grid(keypoints, grid_size, grid_margin)
    return matrix_sqrt(laplacian_energy_matrix(keypoints, scene, vertex_weight))


def clip_laplacian_sqrt(
    keypoints: np.ndarray,
    vertex_weight: float,
    grid_size: int,
    grid_margin: float,
    workers: int | None = None,
) -> np.ndarray:
    """Per-frame C (T, K, K) for keypoints (T, K, 3), frames spread over threads.

    Qhull releases the GIL, so threads run the Delaunay of several frames at once.
    """
    workers = workers or os.cpu_count() or 1
    solve = partial(
        frame_laplacian_sqrt, vertex_weight=vertex_weight, grid_size=grid_size, grid_margin=grid_margin
    )
    if workers == 1 or len(keypoints) < 8:
        return np.stack([solve(frame) for frame in keypoints])
    with ThreadPoolExecutor(workers) as pool:
        return np.stack(list(pool.map(solve, keypoints)))


def laplacian_energy(c: np.ndarray, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """E = |C (P - S)|^2 per frame: c (..., K, K), points and targets (..., K, 3) -> (...)."""
    residual = np.einsum("...kl,...ld->...kd", c, points - targets)
    return np.sum(residual**2, axis=(-2, -1))
