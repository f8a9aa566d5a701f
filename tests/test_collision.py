"""Robot sphere model, sole probes and self-collision pairs on G1 (MJCF and URDF) and the test
humanoid."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh
from humanoid_urdf import HUMANOID_SOLE_Z, write_humanoid_urdf
from scipy.spatial import ConvexHull

from omniretarget_jax.robot.collision import (
    _barycentric,
    _contained,
    _greedy,
    _popcount_table,
    _rounded_unique,
    _triangle_samples,
    adjacent_body_pairs,
    collision_geom_ids,
    default_pose_data,
    foot_sole_probes,
    robot_spheres,
    self_collision_pairs,
    sphere_world_centers,
)
from omniretarget_jax.robot.model import load_robot_model
from omniretarget_jax.robot.profile import load_robot_config

G = mujoco.mjtGeom
G1_FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
HUMANOID_FEET = ("left_foot", "right_foot")


@pytest.fixture(scope="module")
def g1_mjcf():
    return load_robot_model(load_robot_config().urdf_path)


@pytest.fixture(scope="module")
def g1_mjcf_spheres(g1_mjcf):
    return robot_spheres(g1_mjcf)


@pytest.fixture(scope="module")
def humanoid(tmp_path_factory):
    return load_robot_model(write_humanoid_urdf(tmp_path_factory.mktemp("humanoid")))


@pytest.fixture
def g1_urdf(g1_urdf_path):
    return load_robot_model(g1_urdf_path)


def _geom_surface_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh:
    """The geom's surface as a mesh in its geom frame (independent of the sphere code)."""
    kind, size = model.geom_type[g], model.geom_size[g]
    if kind == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    if kind == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[32, 32])
    if kind == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
    if kind == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    assert kind == G.mjGEOM_MESH
    mesh = model.geom_dataid[g]
    v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
    return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf])


def _stated_tolerance(model, g, tolerance=0.005, relative=0.1) -> float:
    """Coverage tolerance of the module's rule: max(5 mm, 10 % of the median extent)."""
    if model.geom_type[g] == G.mjGEOM_SPHERE:
        return 1e-9
    lo, hi = _geom_surface_mesh(model, g).bounds
    if model.geom_type[g] == G.mjGEOM_MESH:  # the hull's box
        lo, hi = _geom_surface_mesh(model, g).convex_hull.bounds
    return max(tolerance, relative * float(np.median(hi - lo)))


def _check_coverage(model, spheres, samples_per_geom=1500):
    """Every geom's surface points (world, default pose) lie within the stated tolerance of the
    union of that geom's spheres; every sphere's centre is inside its geom and its radius at
    most the depth + the stated bulge."""
    data = default_pose_data(model)
    centers = sphere_world_centers(data, spheres)
    radii = np.asarray(spheres.radii)
    worst = 0.0
    for g in collision_geom_ids(model):
        mine = np.asarray(spheres.geom_ids) == g
        assert mine.any(), f"geom {g} has no spheres"
        surface = _geom_surface_mesh(model, g)
        local = surface.sample(samples_per_geom, seed=g) if len(surface.faces) else surface.vertices
        world = data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T
        gap = np.linalg.norm(world[:, None] - centers[mine][None], axis=-1) - radii[mine][None]
        miss = gap.min(axis=1).max()
        tol = _stated_tolerance(model, g)
        body = model.body(model.geom_bodyid[g]).name
        assert miss <= tol + 1e-6, (model.geom(g).name, body, miss, tol)
        worst = max(worst, miss)
        if model.geom_type[g] != G.mjGEOM_SPHERE:
            # centres inside the geom's (convex) solid, radii within depth + bulge
            rot = data.geom_xmat[g].reshape(3, 3)
            c_local = (centers[mine] - data.geom_xpos[g]) @ rot
            hull = ConvexHull(surface.vertices)
            plane_gap = c_local @ hull.equations[:, :3].T + hull.equations[:, 3]
            depth = -plane_gap.max(axis=1)
            extent = float(np.median(surface.bounds[1] - surface.bounds[0]))
            bulge = max(0.005, 0.25 * extent)
            assert np.all(depth > -1e-3), model.geom(g).name  # polygonal cylinders: 1 mm slack
            assert np.all(radii[mine] <= np.maximum(depth, 0) + bulge + 2e-3)
    return worst


def test_g1_mjcf_spheres_cover_collision_geoms(g1_mjcf, g1_mjcf_spheres):
    spheres = g1_mjcf_spheres
    worst = _check_coverage(g1_mjcf, spheres)
    print(f"G1 MJCF: {spheres.count} spheres, worst coverage gap {worst * 1000:.1f} mm")
    assert 50 <= spheres.count <= 200
    # collision geoms: group 3 with contype set; the visual meshes (group 2) are not covered
    groups = {int(g1_mjcf.geom_group[g]) for g in collision_geom_ids(g1_mjcf)}
    assert groups == {3}
    assert len(collision_geom_ids(g1_mjcf)) == 36


def test_g1_urdf_spheres_cover_collision_geoms(g1_urdf):
    spheres = robot_spheres(g1_urdf)
    worst = _check_coverage(g1_urdf, spheres)
    print(f"G1 URDF: {spheres.count} spheres, worst coverage gap {worst * 1000:.1f} mm")
    assert spheres.count <= 300
    # URDF import: <collision> in group 0 (contype 1), <visual> in group 1
    assert {int(g1_urdf.geom_group[g]) for g in collision_geom_ids(g1_urdf)} == {0}


def test_humanoid_spheres_cover_collision_geoms(humanoid):
    spheres = robot_spheres(humanoid)
    worst = _check_coverage(humanoid, spheres)
    print(f"test humanoid: {spheres.count} spheres, worst coverage gap {worst * 1000:.1f} mm")
    assert spheres.count <= 200
    # the torso's visual box (contype 0) is not a collision geom: one geom per link
    assert len(collision_geom_ids(humanoid)) == 15
    head = mujoco.mj_name2id(humanoid, mujoco.mjtObj.mjOBJ_BODY, "head")
    head_radii = np.asarray(spheres.radii)[np.asarray(spheres.body_ids) == head]
    np.testing.assert_allclose(head_radii, [0.1])


def test_visual_bodies_add_the_foot_meshes(g1_mjcf, g1_mjcf_spheres):
    """The Menagerie foot collides through 4 small spheres; its visual mesh can be added."""
    plain = g1_mjcf_spheres
    feet = robot_spheres(g1_mjcf, visual_bodies=G1_FEET)
    body = mujoco.mj_name2id(g1_mjcf, mujoco.mjtObj.mjOBJ_BODY, G1_FEET[0])
    on_foot = lambda s: int(np.sum(np.asarray(s.body_ids) == body))  # noqa: E731
    assert on_foot(plain) == 4 and on_foot(feet) > 4
    visual = [g for g in range(g1_mjcf.ngeom) if g1_mjcf.geom_bodyid[g] == body]
    visual = [g for g in visual if g not in collision_geom_ids(g1_mjcf)]
    assert visual and all(np.any(np.asarray(feet.geom_ids) == g) for g in visual)
    with pytest.raises(ValueError, match="no_such_body"):
        robot_spheres(g1_mjcf, visual_bodies=("no_such_body",))


def test_capsules_replace_cylinders(g1_urdf_path):
    cylinders = load_robot_model(g1_urdf_path)
    capsules = load_robot_model(g1_urdf_path, replace_cylinders_with_capsules=True)
    s_cyl, s_cap = robot_spheres(cylinders), robot_spheres(capsules)
    _check_coverage(capsules, s_cap)
    # the knee geom: a capsule reaches one radius beyond the cylinder's end faces
    knee = mujoco.mj_name2id(cylinders, mujoco.mjtObj.mjOBJ_BODY, "left_knee_link")
    g = next(g for g in collision_geom_ids(cylinders) if cylinders.geom_bodyid[g] == knee)
    assert cylinders.geom_type[g] == G.mjGEOM_CYLINDER and capsules.geom_type[g] == G.mjGEOM_CAPSULE
    r, h = cylinders.geom_size[g][:2]

    def reach(model, spheres):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        mine = np.asarray(spheres.geom_ids) == g
        local = (np.asarray(spheres.centers)[mine] - model.geom_pos[g]) @ rot.reshape(3, 3)
        return np.max(np.abs(local[:, 2]) + np.asarray(spheres.radii)[mine])

    assert reach(cylinders, s_cyl) <= h + 0.25 * 2 * r + 1e-6
    assert reach(capsules, s_cap) >= h + r - 1e-6
    assert not np.array_equal(np.asarray(s_cyl.radii), np.asarray(s_cap.radii))


def _lowest_geom_z(model, data, geoms) -> float:
    """Lowest world z of the geoms at the default pose (analytic per type)."""
    lows = []
    for g in geoms:
        kind, size = model.geom_type[g], model.geom_size[g]
        center, rot = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)
        axis_z = abs(rot[2, 2])
        if kind == G.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            lows.append((center[2] + model.mesh_vert[v0 : v0 + nv] @ rot[2]).min())
        elif kind == G.mjGEOM_SPHERE:
            lows.append(center[2] - size[0])
        elif kind == G.mjGEOM_CAPSULE:
            lows.append(center[2] - axis_z * size[1] - size[0])
        elif kind == G.mjGEOM_CYLINDER:
            lows.append(center[2] - axis_z * size[1] - size[0] * np.sqrt(max(0.0, 1 - axis_z**2)))
        elif kind == G.mjGEOM_BOX:
            lows.append(center[2] - np.abs(rot[2]) @ size)
    return float(min(lows))


def _check_sole_probes(model, feet):
    probes = foot_sole_probes(model, feet)
    data = default_pose_data(model)
    for name in feet:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        geoms = [g for g in collision_geom_ids(model) if model.geom_bodyid[g] == body]
        lowest = _lowest_geom_z(model, data, geoms)
        world = data.xpos[body] + probes[name] @ data.xmat[body].reshape(3, 3).T
        assert probes[name].shape == (4, 3), probes[name].shape
        assert np.all(world[:, 2] >= lowest - 1e-4) and np.all(world[:, 2] <= lowest + 0.005)
        assert np.all(world[:, 2] < data.xpos[body][2] - 0.01)  # well below the ankle origin
        # corners of the sole: they span the foot's length and width
        span = probes[name][:, :2].max(axis=0) - probes[name][:, :2].min(axis=0)
        assert span[0] > 0.1 and span[1] > 0.02
    return probes


def test_g1_mjcf_sole_probes(g1_mjcf):
    probes = _check_sole_probes(g1_mjcf, G1_FEET)
    # the Menagerie foot: four 5 mm spheres; the probes are their lowest points
    body = mujoco.mj_name2id(g1_mjcf, mujoco.mjtObj.mjOBJ_BODY, G1_FEET[0])
    spheres = [g for g in collision_geom_ids(g1_mjcf) if g1_mjcf.geom_bodyid[g] == body]
    centers = g1_mjcf.geom_pos[spheres]
    for p in probes[G1_FEET[0]]:
        assert np.min(np.linalg.norm(centers - (p + [0, 0, 0.005]), axis=1)) < 1e-6


def test_g1_urdf_sole_probes(g1_urdf):
    _check_sole_probes(g1_urdf, G1_FEET)


def test_humanoid_sole_probes(humanoid):
    probes = _check_sole_probes(humanoid, HUMANOID_FEET)
    data = default_pose_data(humanoid)
    pelvis = mujoco.mj_name2id(humanoid, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    body = mujoco.mj_name2id(humanoid, mujoco.mjtObj.mjOBJ_BODY, "left_foot")
    world = data.xpos[body] + probes["left_foot"] @ data.xmat[body].reshape(3, 3).T
    np.testing.assert_allclose(world[:, 2], data.xpos[pelvis][2] + HUMANOID_SOLE_Z, atol=1e-6)
    np.testing.assert_allclose(
        np.sort(probes["left_foot"][:, 0]), [-0.07, -0.07, 0.13, 0.13], atol=1e-6
    )


def test_sole_probe_errors(humanoid):
    with pytest.raises(ValueError, match="no_such_foot"):
        foot_sole_probes(humanoid, ["no_such_foot"])


def test_adjacent_pairs(humanoid, g1_urdf):
    names = {humanoid.body(b).name: b for b in range(humanoid.nbody)}
    pairs = adjacent_body_pairs(humanoid)

    def adjacent(a, b):
        a, b = names[a], names[b]
        return (min(a, b), max(a, b)) in pairs

    assert adjacent("pelvis", "left_thigh") and adjacent("left_thigh", "left_shin")
    assert adjacent("torso", "head")  # fixed joint: welded
    assert adjacent("head", "left_upper_arm")  # head is welded to the torso, the arm's parent
    assert not adjacent("pelvis", "left_shin") and not adjacent("left_hand", "torso")
    # G1 URDF: pelvis_contour_link is welded to the pelvis
    ids = {g1_urdf.body(b).name: b for b in range(g1_urdf.nbody)}
    a, b = ids["pelvis"], ids["pelvis_contour_link"]
    assert (min(a, b), max(a, b)) in adjacent_body_pairs(g1_urdf)


@pytest.mark.parametrize("which", ["g1_mjcf", "humanoid"])
def test_self_collision_pairs(which, request):
    model = request.getfixturevalue(which)
    if which == "g1_mjcf":
        spheres = request.getfixturevalue("g1_mjcf_spheres")
    else:
        spheres = robot_spheres(model)
    pairs = self_collision_pairs(spheres, model)
    body = np.asarray(spheres.body_ids)
    adjacent = adjacent_body_pairs(model)
    assert pairs.ndim == 2 and pairs.shape[1] == 2 and np.all(pairs[:, 0] < pairs[:, 1])
    a, b = body[pairs[:, 0]], body[pairs[:, 1]]
    assert np.all(a != b)
    assert not any((min(x, y), max(x, y)) in adjacent for x, y in zip(a, b))
    data = default_pose_data(model)
    centers = sphere_world_centers(data, spheres)
    radii = np.asarray(spheres.radii)
    gap = np.linalg.norm(centers[pairs[:, 0]] - centers[pairs[:, 1]], axis=1)
    assert np.all(gap > radii[pairs[:, 0]] + radii[pairs[:, 1]])
    # both hands against each other are tested
    if which == "g1_mjcf":
        hands = ("left_wrist_yaw_link", "right_wrist_yaw_link")
    else:
        hands = ("left_hand", "right_hand")
    lh, rh = (mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in hands)
    assert np.any((a == lh) & (b == rh) | (a == rh) & (b == lh))
    print(f"{which}: {spheres.count} spheres, {len(pairs)} self-collision pairs")


def test_greedy_cover_matches_recounting_every_round():
    """The greedy cover's incremental counts choose what recounting the uncovered samples that
    each candidate contains, every round, chooses."""
    rng = np.random.default_rng(0)
    centers, radii = rng.uniform(-1, 1, (60, 3)), rng.uniform(0.1, 0.6, 60)
    samples = rng.uniform(-1, 1, (500, 3))
    covered = np.zeros(len(samples), dtype=bool)
    covered[:50] = True
    contains = np.linalg.norm(samples[None] - centers[:, None], axis=-1) <= radii[:, None]
    uncovered, expected = ~covered.copy(), []
    while (counts := (contains & uncovered).sum(axis=1)).max() > 0:
        expected.append(int(np.argmax(counts)))
        uncovered &= ~contains[expected[-1]]
    assert _greedy(centers, radii, samples, covered) == expected
    assert np.array_equal(covered, ~uncovered)


def test_contained_packs_which_points_lie_in_which_sphere():
    """_contained's bits (np.packbits order, zero padding to whole 64-bit words) are the pairs
    with |p - c| <= r, for point counts that do and do not fill the last word."""
    rng = np.random.default_rng(2)
    centers, radii = rng.uniform(-0.2, 0.2, (40, 3)), rng.uniform(0.02, 0.2, 40)
    for count in (1000, 1024, 7):
        points = rng.uniform(-0.4, 0.4, (count, 3))
        bits = _contained(centers, radii, points)
        assert bits.shape == (40, -(-count // 64)) and bits.dtype == np.uint64
        unpacked = np.unpackbits(bits.view(np.uint8), axis=1)
        inside = np.linalg.norm(points[None] - centers[:, None], axis=-1) <= radii[:, None]
        assert np.array_equal(unpacked[:, :count].astype(bool), inside)
        assert not unpacked[:, count:].any()


def test_triangle_samples_are_the_rounded_barycentric_grids():
    """The samples of triangles are those of the barycentric grids of each triangle (corners
    included), as einsum computes them, rounded to 7 decimals and made distinct."""
    rng = np.random.default_rng(3)
    vertices = rng.uniform(-0.1, 0.1, (31, 3))  # the last one no triangle's: not a sample
    triangles = np.array([rng.choice(30, 3, replace=False) for _ in range(40)])
    triangles[0] = triangles[1][[1, 2, 0]]  # a triangle twice (its grid points twice)
    spacing = 0.01
    corners = vertices[triangles]
    longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max(axis=1)
    splits = np.maximum(1, np.ceil(longest / (spacing * np.sqrt(3.0)))).astype(int)
    expected = []
    for n in np.unique(splits):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        u, v = i[keep] / n, j[keep] / n
        bary = np.stack([1.0 - u - v, u, v], axis=-1)
        expected.append(np.einsum("bk,fkd->fbd", bary, corners[splits == n]).reshape(-1, 3))
    expected = np.unique(np.round(np.concatenate(expected), 7), axis=0)
    assert np.array_equal(_triangle_samples(vertices, triangles, spacing), expected)
    assert len(_barycentric(4)) == 15 - 3


@pytest.mark.parametrize("size", [0.05, 0.5, 5.0, 1e3])  # geom sizes; 1e3: the np.unique fallback
def test_rounded_unique_is_numpy_unique_of_rounded_rows(size):
    rng = np.random.default_rng(1)
    rows = rng.uniform(-size, size, (3000, 3))
    rows = np.concatenate([rows, rows[:500] + 1e-9, np.round(rows[:200], 3)])
    rows[:20, 1] = -0.0
    expected = np.unique(np.round(rows, 7), axis=0)
    assert np.array_equal(_rounded_unique(rows), expected)
    assert np.array_equal(_rounded_unique(np.asfortranarray(rows)), expected)


def test_popcount_table_counts_bits():
    words = np.random.default_rng(4).integers(0, 2**63, (5, 7), dtype=np.uint64)
    expected = [[bin(int(w)).count("1") for w in row] for row in words]
    assert np.array_equal(_popcount_table(words), expected)
    counts = np.unpackbits(words.view(np.uint8)[..., None], axis=-1).sum(axis=-1)
    assert np.array_equal(_popcount_table(words.view(np.uint8)), counts)
