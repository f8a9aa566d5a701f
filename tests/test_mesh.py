"""Interaction mesh: Delaunay edges, uniform Laplacian, the energy matrix H = L_K^T W L_K and its
square root, the ground grid and the per-clip C (threads or not).

The energy algebra of mesh.py's docstring is checked against a direct computation,
sum_i w_i |delta_i(robot) - delta_i(source)|^2, with a dense Laplacian built here from the
Delaunay simplices (not through mesh.uniform_laplacian).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import Delaunay

from omniretarget_jax import mesh
from omniretarget_jax.solve.problem import frame_blocks


def _reference_laplacian(vertices: np.ndarray) -> np.ndarray:
    """Dense uniform Laplacian of the Delaunay graph, built from neighbour sets."""
    neighbours = [set() for _ in range(len(vertices))]
    for simplex in Delaunay(vertices, qhull_options=mesh.QHULL_OPTIONS).simplices:
        for a, b in itertools.combinations(simplex, 2):
            neighbours[a].add(int(b))
            neighbours[b].add(int(a))
    laplacian = np.zeros((len(vertices), len(vertices)))
    for i, near in enumerate(neighbours):
        if near:
            laplacian[i, i] = 1.0
            for j in near:
                laplacian[i, j] = -1.0 / len(near)
    return laplacian


def _keypoints_and_scene(rng, num_keypoints=15, grid=6):
    keypoints = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 1.5], (num_keypoints, 3))
    scene = mesh.ground_grid(keypoints, grid, 0.5)
    return keypoints, scene


def test_uniform_laplacian_rows_sum_to_zero():
    rng = np.random.default_rng(0)
    edges = rng.integers(0, 12, (40, 2))
    edges = edges[edges[:, 0] != edges[:, 1]]
    laplacian = mesh.uniform_laplacian(14, edges)  # vertices 12, 13 isolated
    np.testing.assert_allclose(laplacian.sum(axis=1), 0.0, atol=1e-12)
    np.testing.assert_array_equal(laplacian[12], 0.0)
    np.testing.assert_array_equal(laplacian[13], 0.0)


def test_uniform_laplacian_hand_value():
    """Vertex 0 with neighbours 1, 2, 3 (edge 0-1 given twice, and in both directions):
    delta_0 = v0 - (v1 + v2 + v3) / 3; vertex 4 with the single neighbour 3: v4 - v3."""
    vertices = np.array(
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0], [5.0, 5.0, 5.0]]
    )
    edges = np.array([[0, 1], [1, 0], [0, 1], [0, 2], [3, 0], [3, 4]])
    delta = mesh.uniform_laplacian(5, edges) @ vertices
    np.testing.assert_allclose(delta[0], [-1.0 / 3.0, -2.0 / 3.0, -1.0])
    np.testing.assert_allclose(delta[4], [5.0, 5.0, 2.0])
    # Vertex 1 has the single neighbour 0 (the repeated edge counts once).
    np.testing.assert_allclose(delta[1], [1.0, 0.0, 0.0])
    # Vertex 3: neighbours 0 and 4.
    np.testing.assert_allclose(delta[3], vertices[3] - (vertices[0] + vertices[4]) / 2)


def test_delaunay_edges_of_one_tetrahedron():
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    edges = mesh.delaunay_edges(vertices)
    assert edges.shape == (6, 2)
    assert {frozenset(e) for e in edges.tolist()} == {frozenset(p) for p in itertools.combinations(range(4), 2)}


def test_delaunay_edges_are_the_six_edges_of_every_simplex():
    vertices = np.random.default_rng(1).normal(size=(30, 3))
    edges = mesh.delaunay_edges(vertices)
    simplices = Delaunay(vertices, qhull_options=mesh.QHULL_OPTIONS).simplices
    assert edges.shape == (6 * len(simplices), 2)
    got = [frozenset(e) for e in edges.tolist()]
    expected = [frozenset(p) for s in simplices for p in itertools.combinations(s.tolist(), 2)]
    assert sorted(map(sorted, got)) == sorted(map(sorted, expected))
    assert all(len(e) == 2 for e in got)  # no self edges


@pytest.mark.parametrize("per_vertex_weights", [False, True])
def test_energy_matrix_against_direct_laplacian_energy(per_vertex_weights):
    rng = np.random.default_rng(2)
    keypoints, scene = _keypoints_and_scene(rng)
    num_keypoints, num_vertices = len(keypoints), len(keypoints) + len(scene)
    weights = rng.uniform(0.5, 20.0, num_vertices) if per_vertex_weights else 10.0
    h = mesh.laplacian_energy_matrix(keypoints, scene, weights)
    assert h.shape == (num_keypoints, num_keypoints)
    np.testing.assert_allclose(h, h.T, atol=1e-12)
    assert np.linalg.eigvalsh(h).min() > -1e-10

    laplacian = _reference_laplacian(np.concatenate([keypoints, scene]))
    w = np.broadcast_to(weights, (num_vertices,))
    robot = keypoints + rng.normal(scale=0.05, size=keypoints.shape)
    delta_source = laplacian @ np.concatenate([keypoints, scene])
    delta_robot = laplacian @ np.concatenate([robot, scene])
    direct = np.sum(w * np.sum((delta_robot - delta_source) ** 2, axis=1))

    residual = robot - keypoints
    through_h = sum(residual[:, d] @ h @ residual[:, d] for d in range(3))
    assert direct > 1e-4  # a real perturbation
    np.testing.assert_allclose(through_h, direct, rtol=1e-10)
    c = mesh.matrix_sqrt(h)
    np.testing.assert_allclose(mesh.laplacian_energy(c, robot, keypoints), direct, rtol=1e-9)



def test_energy_matrices_of_a_clip_equal_each_frame_s_energy_matrix():
    """The batched H (one boolean adjacency for all frames) is energy_matrix of each frame's
    uniform Laplacian, for frames of different tetrahedron counts and a vertex in no
    tetrahedron (a zero Laplacian row)."""
    rng = np.random.default_rng(8)
    frames = [rng.normal(size=(20, 3)) for _ in range(3)]
    simplices = [mesh.delaunay_simplices(v) for v in frames]
    simplices.append(np.array([[0, 1, 2, 3], [1, 2, 3, 5]]))  # vertex 4 and 6..19 in none
    weights = rng.uniform(0.5, 20.0, 20)
    h = mesh.energy_matrices(simplices, 20, 7, weights)
    assert h.shape == (4, 7, 7)
    for t, s in enumerate(simplices):
        edges = s[:, mesh.TETRAHEDRON_EDGES].reshape(-1, 2)
        expected = mesh.energy_matrix(mesh.uniform_laplacian(20, edges), 7, weights)
        np.testing.assert_allclose(h[t], expected, rtol=1e-13, atol=1e-13)

def test_matrix_sqrt_is_the_cholesky_factor_of_positive_definite_batches():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(5, 7, 7))
    h = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(7)
    c = mesh.matrix_sqrt(h)
    np.testing.assert_array_equal(np.tril(c, -1), 0.0)  # upper triangular
    np.testing.assert_allclose(np.swapaxes(c, -1, -2) @ c, h, atol=1e-10)


def test_matrix_sqrt():
    rng = np.random.default_rng(3)
    # A batch of PSD matrices, one rank deficient (eigh can return tiny negative eigenvalues).
    a = rng.normal(size=(4, 6, 6))
    h = a @ np.swapaxes(a, -1, -2)
    b = rng.normal(size=(6, 3))
    h[1] = b @ b.T
    c = mesh.matrix_sqrt(h)
    assert c.shape == h.shape
    assert np.all(np.isfinite(c))
    np.testing.assert_allclose(np.swapaxes(c, -1, -2) @ c, h, atol=1e-10)
    keypoints, scene = _keypoints_and_scene(rng)
    h = mesh.laplacian_energy_matrix(keypoints, scene, 10.0)
    c = mesh.matrix_sqrt(h)
    np.testing.assert_allclose(c.T @ c, h, atol=1e-10)


def test_energy_zero_at_targets_and_positive_elsewhere():
    rng = np.random.default_rng(4)
    keypoints = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 1.5], (3, 15, 3))
    c = mesh.clip_laplacian_sqrt(keypoints, 10.0, 5, 0.5, workers=1)
    energy = mesh.laplacian_energy(c, keypoints, keypoints)
    assert energy.shape == (3,)
    np.testing.assert_array_equal(energy, 0.0)
    moved = keypoints.copy()
    moved[:, 4] += [0.0, 0.0, 0.1]  # one keypoint moved: its Laplacian coordinate changes
    assert np.all(mesh.laplacian_energy(c, moved, keypoints) > 1e-4)


def test_ground_grid_shape_and_extent():
    keypoints = np.array([[0.2, -0.4, 1.0], [1.0, 0.3, 0.1], [0.5, 0.0, 1.7]])
    grid = mesh.ground_grid(keypoints, 7, 0.5, height=-0.02)
    assert grid.shape == (49, 3)
    np.testing.assert_array_equal(grid[:, 2], -0.02)
    np.testing.assert_allclose(grid[:, :2].min(axis=0), [0.2 - 0.5, -0.4 - 0.5])
    np.testing.assert_allclose(grid[:, :2].max(axis=0), [1.0 + 0.5, 0.3 + 0.5])
    assert len(np.unique(grid[:, 0].round(12))) == 7 and len(np.unique(grid[:, 1].round(12))) == 7
    assert len(np.unique(grid[:, :2].round(12), axis=0)) == 49
    assert mesh.ground_grid(keypoints, 10, 0.5).shape == (100, 3)
    np.testing.assert_array_equal(mesh.ground_grid(keypoints, 3, 0.1)[:, 2], 0.0)


def test_clip_laplacian_sqrt_same_with_threads():
    rng = np.random.default_rng(5)
    keypoints = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 1.5], (12, 15, 3))
    serial = mesh.clip_laplacian_sqrt(keypoints, 10.0, 10, 0.5, workers=1)
    threaded = mesh.clip_laplacian_sqrt(keypoints, 10.0, 10, 0.5, workers=2)
    assert serial.shape == (12, 15, 15)
    np.testing.assert_array_equal(serial, threaded)
    # Frame t's C is that frame's own: C^T C = H(frame t) over its ground grid.
    for t in (0, 7, 11):
        scene = mesh.ground_grid(keypoints[t], 10, 0.5)
        h = mesh.laplacian_energy_matrix(keypoints[t], scene, 10.0)
        np.testing.assert_allclose(serial[t].T @ serial[t], h, atol=1e-10)


def test_joggled_delaunay_of_keypoints_over_a_flat_grid():
    """On the degenerate input of every flat-ground frame (the coplanar ground grid), the
    tetrahedra fill the convex hull and each has no vertex inside its circumsphere (the empty
    sphere property, up to the joggle: 1e-9 of the squared radius)."""
    from scipy.spatial import ConvexHull

    keypoints, scene = _keypoints_and_scene(np.random.default_rng(7))
    vertices = np.concatenate([keypoints, scene])
    simplices = Delaunay(vertices, qhull_options=mesh.QHULL_OPTIONS).simplices
    corners = vertices[simplices]  # (M, 4, 3)
    edges = corners[:, 1:] - corners[:, :1]  # (M, 3, 3)
    volumes = np.abs(np.linalg.det(edges)) / 6.0
    np.testing.assert_allclose(volumes.sum(), ConvexHull(vertices).volume, rtol=1e-9)
    solid = volumes > 1e-6  # circumspheres of the joggle's flat slivers are not meaningful
    # circumcentre c: 2 (p_i - p_0) . c = |p_i|^2 - |p_0|^2
    rhs = (corners[:, 1:] ** 2).sum(-1) - (corners[:, :1] ** 2).sum(-1)
    centres = np.linalg.solve(2.0 * edges[solid], rhs[solid][..., None])[..., 0]  # (M', 3)
    radii2 = ((corners[solid, 0] - centres) ** 2).sum(-1)
    distances2 = ((vertices[None] - centres[:, None]) ** 2).sum(-1)  # (M', V)
    assert np.all(distances2 >= radii2[:, None] * (1.0 - 1e-9))
    assert solid.sum() >= len(keypoints)  # the keypoints' tetrahedra are not all slivers


def test_topology_interval_tetrahedralises_the_middle_frame_of_each_block():
    """Frames b n .. (b + 1) n - 1 all take the C of their middle frame (the last, shorter block
    too): no frame's topology is more than n / 2 frames old or ahead."""
    rng = np.random.default_rng(11)
    keypoints = rng.uniform([-0.3, -0.3, 0.05], [0.3, 0.3, 1.5], (1, 15, 3))
    keypoints = keypoints + rng.normal(0.0, 0.03, (10, 15, 3)).cumsum(axis=0)  # a moving clip
    every = mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, workers=1)
    blocks = mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, workers=1, topology_interval=4)
    assert every.shape == (10, 15, 15) and blocks.shape == (3, 15, 15)
    frames = frame_blocks(blocks, 4, 10)
    for t in range(10):
        np.testing.assert_array_equal(frames[t], every[[1, 5, 8][t // 4]])
    np.testing.assert_array_equal(mesh.topology_frames(10, 4), [1, 5, 8])
    np.testing.assert_array_equal(mesh.topology_frames(5, 1), np.arange(5))
    assert np.abs(every[0] - every[1]).max() > 1e-3 and np.abs(every[4] - every[5]).max() > 1e-3
    with pytest.raises(ValueError, match="topology_interval must be >= 1, got 0"):
        mesh.topology_frames(10, 0)
