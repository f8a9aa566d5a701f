"""Terrain loading and the signed-distance grid against exact distances (box, open stairs)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from omniretarget_jax.scene import (
    SdfGrid,
    Terrain,
    build_sdf_grid,
    grid_lookup,
    load_terrain,
    region_of_interest,
    sdf_lookup,
    terrain_samples,
    terrain_samples_per_frame,
    write_terrain,
)

H = 0.02  # grid spacing of the tests
BOUND = H * np.sqrt(3.0) / 2.0 + 1e-5  # stated error bound (+ float32 rounding)

# open stairs: floor z = 0 for x < 0, then three steps of 0.15 m rise and 0.3 m run,
# a top landing up to x = 1.5; width y in [-0.75, 0.75]. Profile: (x0, x1, height) treads.
TREADS = [(-0.6, 0.0, 0.0), (0.0, 0.3, 0.15), (0.3, 0.6, 0.30), (0.6, 1.5, 0.45)]
WIDTH = 0.75


def _rect_mesh(corners: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles of a rectangle given counter-clockwise (seen from its normal side)."""
    return np.asarray(corners), np.array([[0, 1, 2], [0, 2, 3]])


def stairs_mesh() -> trimesh.Trimesh:
    """Open stairs surface: treads face +z, risers face -x (toward the lower side)."""
    parts = []
    w = WIDTH
    for x0, x1, z in TREADS:
        parts.append(_rect_mesh([[x0, -w, z], [x1, -w, z], [x1, w, z], [x0, w, z]]))
    for (_, x, z0), (_, _, z1) in zip(TREADS[:-1], TREADS[1:]):
        parts.append(_rect_mesh([[x, w, z0], [x, -w, z0], [x, -w, z1], [x, w, z1]]))
    meshes = [trimesh.Trimesh(v, f, process=False) for v, f in parts]
    return trimesh.util.concatenate(meshes)


def stairs_rectangles() -> list[tuple[np.ndarray, np.ndarray]]:
    """(lo, hi) of the axis-aligned rectangles of the stairs surface."""
    rects = [(np.array([x0, -WIDTH, z]), np.array([x1, WIDTH, z])) for x0, x1, z in TREADS]
    for (_, x, z0), (_, _, z1) in zip(TREADS[:-1], TREADS[1:]):
        rects.append((np.array([x, -WIDTH, z0]), np.array([x, WIDTH, z1])))
    return rects


def stairs_height(x: np.ndarray) -> np.ndarray:
    return np.select([x < 0.0, x < 0.3, x < 0.6], [0.0, 0.15, 0.30], 0.45)


def exact_stairs_sdf(p: np.ndarray) -> np.ndarray:
    """Exact distance to the union of rectangles, signed + above the profile."""
    dist = np.min(
        [np.linalg.norm(p - np.clip(p, lo, hi), axis=-1) for lo, hi in stairs_rectangles()], 0
    )
    return np.where(p[:, 2] >= stairs_height(p[:, 0]), dist, -dist)


def exact_box_sdf(p: np.ndarray, center: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(p - center) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    return outside + inside


BOX_CENTER = np.array([0.1, -0.2, 0.25])
BOX_HALF = np.array([0.3, 0.2, 0.25])


@pytest.fixture(scope="module")
def box_grid() -> SdfGrid:
    box = trimesh.creation.box(extents=2 * BOX_HALF)
    box.apply_translation(BOX_CENTER)
    return build_sdf_grid(box, [-0.5, -0.8, -0.3], [0.7, 0.4, 0.8], H)


@pytest.fixture(scope="module")
def stairs_grid() -> SdfGrid:
    return build_sdf_grid(stairs_mesh(), [-0.6, -0.5, -0.3], [1.4, 0.5, 1.0], H)


def _random_points(rng, lo, hi, n=4000):
    return rng.uniform(lo, hi, size=(n, 3))


def test_box_error_within_bound(box_grid):
    rng = np.random.default_rng(0)
    pts = _random_points(rng, [-0.45, -0.75, -0.25], [0.65, 0.35, 0.75])
    got, _ = sdf_lookup(box_grid, pts)
    err = np.abs(np.asarray(got) - exact_box_sdf(pts, BOX_CENTER, BOX_HALF))
    assert err.max() <= BOUND, err.max()
    # sign: inside negative, outside positive (away from the surface by more than the bound)
    exact = exact_box_sdf(pts, BOX_CENTER, BOX_HALF)
    far = np.abs(exact) > BOUND
    assert np.all(np.sign(np.asarray(got)[far]) == np.sign(exact[far]))
    # nodes are exact
    node = box_grid.origin + box_grid.spacing * np.array([[10, 20, 30], [33, 41, 7]])
    got, _ = sdf_lookup(box_grid, node)
    np.testing.assert_allclose(got, exact_box_sdf(node, BOX_CENTER, BOX_HALF), atol=1e-6)


def test_stairs_error_within_bound(stairs_grid):
    rng = np.random.default_rng(1)
    pts = _random_points(rng, [-0.55, -0.45, -0.25], [1.35, 0.45, 0.95])
    got, _ = sdf_lookup(stairs_grid, pts)
    exact = exact_stairs_sdf(pts)
    err = np.abs(np.asarray(got) - exact)
    assert err.max() <= BOUND, err.max()
    print(f"stairs: max |error| {err.max() * 1000:.2f} mm, mean {err.mean() * 1000:.3f} mm")
    above = exact > BOUND
    below = exact < -BOUND
    assert np.all(np.asarray(got)[above] > 0) and np.all(np.asarray(got)[below] < 0)


def test_flat_regions_exact_with_up_normals(stairs_grid):
    """Above the middle of a tread (nearest face the tread for all 8 cell corners): the
    trilinear field is exact and its normal (0, 0, 1)."""
    rng = np.random.default_rng(2)
    tread = TREADS[2]  # x 0.3..0.6 at z 0.30
    x = rng.uniform(tread[0] + 0.12, tread[1] - 0.12, 500)
    y = rng.uniform(-0.4, 0.4, 500)
    z = tread[2] + rng.uniform(-0.03, 0.05, 500)
    pts = np.stack([x, y, z], -1)
    got, normal = sdf_lookup(stairs_grid, pts)
    np.testing.assert_allclose(got, z - tread[2], atol=2e-6)
    np.testing.assert_allclose(normal, np.tile([0.0, 0.0, 1.0], (500, 1)), atol=1e-3)


def test_box_top_normals(box_grid):
    rng = np.random.default_rng(3)
    top = BOX_CENTER[2] + BOX_HALF[2]
    pts = np.stack(
        [
            rng.uniform(BOX_CENTER[0] - 0.2, BOX_CENTER[0] + 0.2, 300),
            rng.uniform(BOX_CENTER[1] - 0.1, BOX_CENTER[1] + 0.1, 300),
            top + rng.uniform(0.0, 0.05, 300),
        ],
        -1,
    )
    got, normal = sdf_lookup(box_grid, pts)
    np.testing.assert_allclose(got, pts[:, 2] - top, atol=2e-6)
    np.testing.assert_allclose(normal, np.tile([0.0, 0.0, 1.0], (300, 1)), atol=1e-3)


def test_jit_vmap_and_grad(stairs_grid):
    rng = np.random.default_rng(4)
    pts = jnp.asarray(_random_points(rng, [-0.5, -0.4, -0.2], [1.3, 0.4, 0.9], 64))
    direct, normal = sdf_lookup(stairs_grid, pts)
    jitted = jax.jit(sdf_lookup)(stairs_grid, pts)
    mapped = jax.jit(jax.vmap(sdf_lookup, in_axes=(None, 0)))(stairs_grid, pts)
    for d, n in (jitted, mapped):
        np.testing.assert_allclose(d, direct, atol=1e-6)
        np.testing.assert_allclose(n, normal, atol=1e-5)
    batched, _ = sdf_lookup(stairs_grid, pts.reshape(8, 8, 3))
    assert batched.shape == (8, 8)
    # the returned normal is the direction of the distance's gradient
    grad = jax.vmap(jax.grad(lambda p: sdf_lookup(stairs_grid, p)[0]))(pts)
    g = np.asarray(grad)
    g_dir = g / np.linalg.norm(g, axis=-1, keepdims=True)
    np.testing.assert_allclose(g_dir, normal, atol=1e-4)


def test_finite_differences_match_normal(stairs_grid):
    """Central differences of the lookup (step well inside a cell) point along the normal."""
    rng = np.random.default_rng(5)
    origin, h = np.asarray(stairs_grid.origin, np.float64), float(stairs_grid.spacing)
    cells = rng.integers([2, 2, 2], np.array(stairs_grid.values.shape) - 3, size=(200, 3))
    pts = origin + h * (cells + rng.uniform(0.2, 0.8, size=(200, 3)))
    eps = 0.1 * h
    fd = np.zeros((200, 3))
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = eps
        plus, _ = sdf_lookup(stairs_grid, pts + step)
        minus, _ = sdf_lookup(stairs_grid, pts - step)
        fd[:, axis] = (np.asarray(plus, np.float64) - np.asarray(minus, np.float64)) / (2 * eps)
    _, normal = sdf_lookup(stairs_grid, pts)
    strong = np.linalg.norm(fd, axis=-1) > 0.2
    fd_dir = fd[strong] / np.linalg.norm(fd[strong], axis=-1, keepdims=True)
    cos = np.sum(fd_dir * np.asarray(normal)[strong], axis=-1)
    assert strong.mean() > 0.9
    assert np.min(cos) > 0.99, np.min(cos)


def test_outside_the_grid_extrapolates_planes(stairs_grid):
    """Beyond the grid box the floor and the landing continue (linear extrapolation)."""
    pts = np.array([[-2.0, 0.0, 0.3], [-0.5, 3.0, 0.2], [1.3, 0.0, 2.0], [1.3, 0.0, -1.0]])
    got, normal = sdf_lookup(stairs_grid, pts)
    np.testing.assert_allclose(got, [0.3, 0.2, 1.55, -1.45], atol=1e-5)
    np.testing.assert_allclose(normal[:, 2], 1.0, atol=1e-5)


def test_flat_ground_lookup():
    pts = jnp.array([[0.3, -1.0, 0.25], [2.0, 0.0, -0.1]])
    d, n = grid_lookup(None, 1.0, pts)
    np.testing.assert_allclose(d, [0.25, -0.1])
    np.testing.assert_allclose(n, [[0, 0, 1], [0, 0, 1]])
    d, n = jax.jit(lambda p: grid_lookup(None, 1.0, p))(pts)
    assert d.shape == (2,) and n.shape == (2, 3)
    assert Terrain.flat().is_flat
    np.testing.assert_allclose(Terrain.flat().lookup(pts)[0], [0.25, -0.1])


def test_ground_plane_union_for_boxes_on_the_floor():
    """Closed boxes standing on z = 0: the grid is the union with the floor."""
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.3))
    box.apply_translation([0.0, 0.0, 0.15])
    terrain = Terrain.from_mesh(box, np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 1.0]]), spacing=H)
    assert terrain.ground_plane  # closed mesh -> solids on the floor
    pts = np.array([[0.8, 0.3, 0.2], [0.8, 0.3, -0.05], [0.0, 0.0, -0.05], [0.0, 0.0, 0.4]])
    d, _ = terrain.lookup(pts)
    np.testing.assert_allclose(d, [0.2, -0.05, -0.05, 0.1], atol=1e-5)
    open_floor = Terrain.from_mesh(stairs_mesh(), np.zeros((1, 3)), spacing=0.05)
    assert not open_floor.ground_plane


def test_build_time_3x3x2_region():
    """The brief's budget: a 3 x 3 x 2 m region at 2 cm in well under 20 s."""
    start = time.perf_counter()
    grid = build_sdf_grid(stairs_mesh(), [-1.5, -1.5, -0.2], [1.5, 1.5, 1.8], 0.02)
    elapsed = time.perf_counter() - start
    print(f"3x3x2 m at 2 cm: {grid.values.shape} nodes in {elapsed:.2f} s")
    assert grid.values.shape == (151, 151, 101)
    assert elapsed < 20.0


def test_region_of_interest_snaps_outward():
    lower, upper = region_of_interest(np.array([[0.011, -0.5, 0.0], [1.0, 0.5, 1.7]]), 0.3, 0.02)
    np.testing.assert_allclose(lower, [-0.3, -0.8, -0.3], atol=1e-12)
    np.testing.assert_allclose(upper, [1.3, 0.8, 2.0], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# loading, scaling, writing


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".glb", ".gltf"])
def test_write_and_load_round_trip(tmp_path, suffix):
    mesh = stairs_mesh()
    path = write_terrain(mesh, tmp_path / "out" / f"stairs{suffix}")
    assert path.is_file()
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    loaded = load_terrain(path)
    assert len(loaded.faces) == len(mesh.faces)
    np.testing.assert_allclose(loaded.bounds, mesh.bounds, atol=1e-6)


def test_scene_files_are_concatenated(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)))
    moved = trimesh.transformations.translation_matrix([3.0, 0.0, 0.0])
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)), transform=moved)
    path = tmp_path / "scene.glb"
    scene.export(path)
    mesh = load_terrain(path)
    assert len(mesh.faces) == 24
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -0.5, -0.5], [3.5, 0.5, 0.5]], atol=1e-6)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_terrain(tmp_path / "missing.obj")
    bad = tmp_path / "garbage.glb"
    bad.write_bytes(b"not a glb file")
    with pytest.raises(ValueError, match="garbage.glb"):
        load_terrain(bad)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(ValueError, match="empty.obj"):
        load_terrain(empty)
    points_only = tmp_path / "points.obj"
    points_only.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match="points.obj"):
        load_terrain(points_only)
    wrong = tmp_path / "terrain.dae"
    wrong.write_text("x")
    with pytest.raises(ValueError, match="terrain.dae"):
        load_terrain(wrong)


def test_terrain_scaled_about_origin():
    mesh = stairs_mesh()
    scaled = Terrain(mesh).scaled(0.5)
    np.testing.assert_allclose(scaled.mesh.vertices, mesh.vertices * 0.5)
    assert scaled.scale == 0.5 and scaled.grid is None
    np.testing.assert_allclose(mesh.bounds[1], [1.5, WIDTH, 0.45])  # original untouched
    with pytest.raises(ValueError):
        Terrain(mesh).scaled(0.0)


def test_shared_terrains_load():
    from conftest import shared_path

    boxes = load_terrain(shared_path("mocap_climb", "seq_0", "terrain.obj"))
    assert boxes.is_watertight and len(boxes.faces) == 36
    floor = load_terrain(shared_path("terrain", "simplelab_enlarged_noWall.stl"))
    assert len(floor.faces) > 1000


# ---------------------------------------------------------------------------------------------
# interaction-mesh samples


def test_terrain_samples_near_the_motion_and_seeded():
    mesh = stairs_mesh()
    keypoints = np.array([[0.45, 0.0, 1.0], [0.5, 0.1, 0.4]])
    a = terrain_samples(mesh, keypoints, 100, radius=0.2, seed=7)
    b = terrain_samples(mesh, keypoints, 100, radius=0.2, seed=7)
    c = terrain_samples(mesh, keypoints, 100, radius=0.2, seed=8)
    assert a.shape == (100, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    xy_dist = np.min(np.linalg.norm(a[:, None, :2] - keypoints[None, :, :2], axis=-1), axis=1)
    assert xy_dist.max() <= 0.2 + 1e-9
    on_surface = np.abs(exact_stairs_sdf(a)) < 1e-9
    assert on_surface.all()
    # area-weighted: the horizontal tread holds most of the samples, the riser at x = 0.6 few
    riser = np.abs(a[:, 0] - 0.6) < 1e-9
    assert 0 < riser.sum() < 40


def test_terrain_samples_per_frame_follow_the_motion():
    mesh = stairs_mesh()
    t = np.linspace(0.0, 1.0, 40)
    path = np.stack([-0.4 + 1.6 * t, 0.0 * t, 0.9 + 0.0 * t], -1)
    keypoints = path[:, None, :] + np.array([[0.0, 0.1, 0.0], [0.0, -0.1, -0.8]])[None]
    out = terrain_samples_per_frame(mesh, keypoints, 50, radius=0.3, seed=0)
    assert out.shape == (40, 50, 3)
    np.testing.assert_array_equal(out, terrain_samples_per_frame(mesh, keypoints, 50, 0.3, 0))
    xy = np.min(np.linalg.norm(out[:, :, None, :2] - keypoints[:, None, :, :2], axis=-1), -1)
    assert np.mean(xy.max(axis=1) <= 0.3 + 1e-9) >= 0.9
    assert np.all(xy[20] <= 0.3 + 1e-9)
    for f in range(40):
        assert len(np.unique(out[f], axis=0)) == 50
    # consecutive frames share most of their points (the window moves 4 cm a frame)
    shared = [len({tuple(p) for p in out[f]} & {tuple(p) for p in out[f + 1]}) for f in range(39)]
    assert np.median(shared) >= 35
    # the topology frames alone (every 4th here), the footprint still the whole
    # clip's: where the first pool holds 30 points in 90% of the windows (here it does; 50 grow
    # it, by how short the sampled frames' windows fall), the same rows as every frame's
    every = terrain_samples_per_frame(mesh, keypoints, 30, 0.3, 0, frames=np.arange(0, 40, 4))
    assert every.shape == (10, 30, 3)
    np.testing.assert_array_equal(every, terrain_samples_per_frame(mesh, keypoints, 30, 0.3, 0)[::4])
    assert terrain_samples_per_frame(mesh, keypoints, 50, 0.3, 0, frames=np.arange(1, 40, 4)).shape == (10, 50, 3)
    with pytest.raises(ValueError, match=r"frames must be frame indices \(T',\) in \[0, 40\)"):
        terrain_samples_per_frame(mesh, keypoints, 50, 0.3, 0, frames=np.array([0, 40]))


def test_ground_plane_samples_skip_box_insides():
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.3))
    box.apply_translation([0.0, 0.0, 0.15])
    pts = terrain_samples(box, np.zeros((1, 3)), 300, radius=0.5, seed=0, ground_plane=True)
    on_ground = np.abs(pts[:, 2]) < 1e-12
    assert on_ground.any() and (~on_ground).any()
    inside = np.all(np.abs(pts[on_ground, :2]) < 0.2 - 1e-9, axis=1)
    assert not inside.any()
    assert not np.any(np.isclose(pts[~on_ground, 2], 0.0))  # bottom faces skipped


def test_terrain_support_is_the_surface_straight_below():
    """Terrain.support on a 0.3 m box and a 2 m wall standing on the floor: beside the wall the
    floor (not the wall's face), on the box its top (also from 5 cm inside it), inside the wall
    the floor (its top, 1.5 m above, is no support); without the floor NaN where nothing is."""
    box = trimesh.creation.box(extents=[0.4, 0.4, 0.3], transform=trimesh.transformations.translation_matrix([0.0, 0.0, 0.15]))
    wall = trimesh.creation.box(extents=[0.2, 2.0, 2.0], transform=trimesh.transformations.translation_matrix([1.0, 0.0, 1.0]))
    scene = trimesh.util.concatenate([box, wall])
    points = np.array([
        [0.85, 0.0, 0.05],  # beside the wall, 5 cm from its face
        [0.0, 0.1, 0.31],  # on the box
        [0.0, 0.1, 0.25],  # 5 cm inside the box's top
        [1.0, 0.0, 0.5],  # inside the wall, its top 1.5 m above
        [0.0, 0.0, -0.05],  # under the floor, below the box
    ])
    np.testing.assert_allclose(Terrain(scene).support(points), [0.0, 0.3, 0.3, 0.0, 0.0], atol=1e-9)
    open_box = Terrain(box, ground_plane=False).support(points)
    np.testing.assert_allclose(open_box[1:3], [0.3, 0.3], atol=1e-9)
    assert np.isnan(open_box[[0, 3, 4]]).all()  # no surface over their xy, the top too far above
    # a face a little below a point (within reach) is its support, one far above is not
    assert Terrain(scene).support([[1.0, 0.0, 1.95]])[0] == pytest.approx(2.0)
    assert Terrain.flat().support([[3.0, 1.0, 0.7]])[0] == 0.0  # flat ground


def test_grid_distance_puts_the_grid_on_the_device_once(stairs_grid, monkeypatch):
    """Terrain.grid_distance over many chunks of points: the same distances as one sdf_lookup, each
    chunk's call given the grid already on the device (a numpy grid passed to each call is
    copied by each call, and the copies of the calls in flight pile up)."""
    from omniretarget_jax.scene import terrain as terrain_module

    grids = []
    lookup = terrain_module._grid_distance()
    monkeypatch.setattr(terrain_module, "_grid_distance", lambda: lambda grid, points: grids.append(grid) or lookup(grid, points))
    terrain = Terrain(mesh=stairs_mesh(), grid=stairs_grid)
    n = terrain_module.LOOKUP_CHUNK // 5 * 3 + 7  # rows of 5 points: 3 chunks and a padded one
    points = _random_points(np.random.default_rng(3), [-0.6, -0.7, -0.1], [1.5, 0.7, 0.6], n=5 * n)
    distance = terrain.grid_distance(points.reshape(n, 5, 3))
    assert distance.shape == (n, 5) and distance.dtype == np.float64
    assert len(grids) == 4 and all(isinstance(g.values, jax.Array) for g in grids)
    assert len({id(g.values) for g in grids}) == 1
    expected = sdf_lookup(stairs_grid, jnp.asarray(points, jnp.float32))[0]
    np.testing.assert_allclose(distance.reshape(-1), expected, atol=1e-6)
