"""Retargeting on terrain meshes: loading errors through the API and the CLI, the scaled terrain
written by --output-scaled-terrain, the scaled SDF lookup, terrain samples in the interaction
mesh, the hard constraints on a step and on stairs, xyz_nudge through the retargeter, and a
clip kicking into a wall (grounding on the floor). The shipped climbing clips are in
test_real_clips.py.

Compiles are few: the stairs clips are 96 frames (one bucket) and each retargeter is built
once per module; sphere depths are measured with exact libigl distances on the host.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from omniretarget_jax import mesh
from omniretarget_jax.cli import main
from omniretarget_jax.demo import demo_motion, on_terrain, standing
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config, with_retargeting
from omniretarget_jax.robot.collision import sphere_world_centers
from omniretarget_jax.scene import (
    generate,
    load_terrain,
    scaled_grid,
    Terrain,
    scaled_sdf_lookup,
    sdf_lookup,
    terrain_grid,
    write_terrain,
)

FRAMES = 96  # 3.2 s at 30 frames/s
STAIRS = dict(rise=0.12, run=0.3, steps=3, start=0.3)


def retargeter_for(terrain, resolver, source=None, names=None):
    profile = with_retargeting(load_robot_config(source=source), penetration_resolver=resolver)
    return from_profile(profile, terrain_mesh_path=None if terrain is None else str(terrain), source_target_names=names)


@pytest.fixture(scope="module")
def stairs_path(tmp_path_factory):
    return write_terrain(generate.stairs(**STAIRS), tmp_path_factory.mktemp("terrain") / "stairs.obj")


@pytest.fixture(scope="module")
def hard(stairs_path):
    return retargeter_for(stairs_path, "hard_constraint")


def sphere_clearance(retargeter, contact, result) -> np.ndarray:
    """(T, S) exact signed distance of every collision sphere's surface to the terrain."""
    data = mujoco.MjData(retargeter.model)
    centres = []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(retargeter.model, data)
        centres.append(sphere_world_centers(data, contact.spheres))
    centres = np.asarray(centres)
    distance = result.prepared.terrain.distance(centres.reshape(-1, 3))
    return distance.reshape(centres.shape[:2]) - np.asarray(contact.spheres.radii)


def sole_toes(retargeter, contact, result) -> np.ndarray:
    """(T, 2, 3) robot toes: the midpoint of each foot's two front sole probes."""
    data = mujoco.MjData(retargeter.model)
    out = []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(retargeter.model, data)
        row = []
        for name, _, local in contact.probes:
            body = mujoco.mj_name2id(retargeter.model, mujoco.mjtObj.mjOBJ_BODY, name)
            toe = local[np.argsort(-local[:, 0])[:2]].mean(axis=0)
            row.append(data.xpos[body] + data.xmat[body].reshape(3, 3) @ toe)
        out.append(row)
    return np.asarray(out)


# -- loading errors -------------------------------------------------------------------------


def test_terrain_errors_through_the_retargeter(tmp_path):
    profile = load_robot_config()
    missing = tmp_path / "none.obj"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        from_profile(profile, terrain_mesh_path=str(missing))
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(ValueError, match=str(empty)):
        from_profile(profile, terrain_mesh_path=str(empty))
    faceless = tmp_path / "points.obj"
    faceless.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match=str(faceless)):
        from_profile(profile, terrain_mesh_path=str(faceless))
    unknown = tmp_path / "terrain.dae"
    unknown.write_text("<xml/>")
    with pytest.raises(ValueError, match="unsupported file type"):
        from_profile(profile, terrain_mesh_path=str(unknown))


def test_cli_reports_a_bad_terrain_and_writes_nothing(tmp_path, capsys):
    clip = tmp_path / "clip.npy"
    np.save(clip, demo_motion(duration=1.0).positions)
    broken = tmp_path / "broken.stl"
    broken.write_bytes(b"solid x\nthis is not an stl\n")
    out = tmp_path / "out"
    out.mkdir()
    code = main(["retarget", "--motion", str(clip), "--terrain", str(broken), "--output", str(out / "o.npz")])
    assert code == 1 and str(broken) in capsys.readouterr().err
    code = main(["retarget", "--motion", str(clip), "--output-scaled-terrain", str(out / "t.obj"), "--output", str(out / "o.npz")])
    assert code == 1 and "needs a terrain" in capsys.readouterr().err
    assert list(out.iterdir()) == []


def test_cli_writes_the_scaled_terrain(tmp_path, capsys):
    """The stairs and clip length of the solver tests below: the same compiled program."""
    clip = tmp_path / "walk.npy"
    np.save(clip, demo_motion(duration=FRAMES / 30.0).positions)
    stairs = write_terrain(generate.stairs(**STAIRS), tmp_path / "stairs.ply")
    scaled = tmp_path / "scaled" / "stairs_scaled.glb"
    argv = ["retarget", "--motion", str(clip), "--terrain", str(stairs), "--output-scaled-terrain", str(scaled),
            "--output", str(tmp_path / "out.npz")]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    scale = float(printed.split("source-to-robot scale: ")[1].split()[0])
    assert f"wrote scaled terrain: {scaled}" in printed and 0.6 < scale < 0.9
    np.testing.assert_allclose(load_terrain(scaled).bounds, load_terrain(stairs).bounds * scale, atol=1e-4)
    assert np.load(tmp_path / "out_retargeted.npz")["joint_pos"].shape == (FRAMES, 29)


# -- scaled lookup, grid, scene points ----------------------------------------------------------


def test_scaled_lookup_is_the_scaled_terrain():
    stairs = generate.stairs(**STAIRS)
    grid = terrain_grid(stairs, ground_plane=True, spacing=0.02)
    unit = np.random.default_rng(0).uniform(size=(500, 3))
    for s in (0.7, 1.3):
        points = s * (grid.origin + unit * (grid.upper - grid.origin))  # inside the scaled grid
        d, n = scaled_sdf_lookup(grid, points, s)
        d_ref, n_ref = sdf_lookup(scaled_grid(grid, s), points)
        np.testing.assert_allclose(d, d_ref, atol=2e-6)
        np.testing.assert_allclose(n, n_ref, atol=1e-4)
        exact = Terrain(generate.stairs(**STAIRS).apply_scale(s)).distance(points)
        assert np.abs(np.asarray(d) - exact).max() <= s * float(grid.spacing) * np.sqrt(3) / 2 + 1e-5


def test_terrain_grid_caps_its_nodes():
    floor = generate.step(height=0.1, depth=10.0, width=10.0, start=-5.0)
    grid = terrain_grid(floor, ground_plane=True, spacing=0.01, max_nodes=500_000)
    assert np.prod(np.shape(grid.values)) <= 1.1 * 500_000 and float(grid.spacing) > 0.01
    lower, upper = grid.origin, grid.upper
    assert np.all(lower <= np.array([-5.3, -5.3, -0.3]) + 1e-6) and np.all(upper >= np.array([5.3, 5.3, 0.4]) - 1e-6)


def test_scene_points_enter_the_interaction_mesh():
    keypoints = demo_motion(duration=1.0).positions[:, :14]
    flat = mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, workers=1, topology_interval=4)
    grid_points = mesh.ground_grid(keypoints, 6, 0.3)
    same = mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, workers=1, topology_interval=4, scene_points=grid_points)
    np.testing.assert_array_equal(flat, same)  # the flat-ground grid is one choice of scene points
    raised = grid_points + [0.0, 0.0, 0.3]
    other = mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, workers=1, topology_interval=4, scene_points=raised)
    assert np.abs(other - flat).max() > 1e-3
    assert other.shape == (len(keypoints) // 4 + (len(keypoints) % 4 > 0), 14, 14)  # one C per 4 frames
    with pytest.raises(ValueError, match="scene_points must have shape"):
        mesh.clip_laplacian_sqrt(keypoints, 10.0, 6, 0.3, scene_points=raised[:-1])


# -- constraints on generated terrains ----------------------------------------------------------


def test_standing_on_a_step_keeps_every_sphere_above_it(hard):
    """On the stairs' top landing (a 0.36 m step, 1 m deep), away from its edges: there the SDF
    grid is exact and no sphere may be below the surface (at edges the grid can be up to
    h sqrt(3) / 2 off, see docs/TERRAIN.md)."""
    x = 1.6
    tread = generate.height(generate.stairs(**STAIRS), np.array([[x, 0.0]]))[0]
    still = standing(num_frames=FRAMES)
    positions = still.positions + [x - still.positions[0, 0, 0], 0.0, tread]
    result = hard.retarget(dataclasses.replace(still, positions=positions), enable_terrain_scaling=True)
    clearance = sphere_clearance(hard, hard.contact, result)
    print(f"standing on a {tread:.2f} m step: lowest sphere {clearance.min() * 1000:.2f} mm")
    assert clearance[-1].min() >= -0.001 and clearance.min() >= -0.002
    feet = result.prepared.motion.positions[:, [result.prepared.motion.index_of(n) for n in ("L_Foot", "R_Foot")], 2]
    assert feet.min() > 0.25  # the source really stands on the step (scaled by ~0.78)


def test_walking_up_stairs_does_not_slide_a_stance_foot(hard):
    walk = on_terrain(demo_motion(duration=FRAMES / 30.0), generate.stairs(**STAIRS))
    result = hard.retarget(walk, enable_terrain_scaling=True)
    source = result.prepared.motion
    source_toes = source.positions[:, [source.index_of("L_Foot"), source.index_of("R_Foot")]]
    assert source_toes[-1, :, 2].max() > 0.15  # the clip climbs
    stance = np.linalg.norm(np.diff(source_toes, axis=0), axis=-1) <= 0.01  # METHOD.md section 4
    moved = np.linalg.norm(np.diff(sole_toes(hard, hard.contact, result)[..., :2], axis=0), axis=-1)
    print(f"stairs: largest stance-toe step {moved[stance].max() * 1000:.2f} mm over {stance.sum()} stance frames")
    assert stance.sum() > 50 and moved[stance].max() <= 0.01
    assert sphere_clearance(hard, hard.contact, result).min() >= -0.005


def test_xyz_nudge_moves_only_the_base_and_lifts_the_feet(stairs_path):
    walk = on_terrain(demo_motion(duration=FRAMES / 30.0), generate.stairs(**STAIRS))
    plain = retargeter_for(stairs_path, "none").retarget(walk, enable_terrain_scaling=True)
    nudger = retargeter_for(stairs_path, "xyz_nudge")
    nudged = nudger.retarget(walk, enable_terrain_scaling=True)
    np.testing.assert_array_equal(nudged.qpos[:, 3:], plain.qpos[:, 3:])
    contact = nudger.contact
    probes = {name: local for name, _, local in contact.probes}
    from omniretarget_jax.post import sole_probe_positions

    def lowest(result):
        soles = np.concatenate(list(sole_probe_positions(nudger.model, result.qpos, probes).values()), axis=1)
        return result.prepared.terrain.distance(soles.reshape(-1, 3)).reshape(soles.shape[:2]).min(axis=1)

    before, after = lowest(plain), lowest(nudged)
    settings = nudger.settings.foot_stabilization
    reachable = settings.clearance - before <= settings.max_correction - 0.005  # the lift is capped
    print(f"xyz_nudge: lowest sole probe {before.min() * 1000:.1f} mm -> {after.min() * 1000:.1f} mm")
    assert before.min() < 0.0  # the plain solve sinks a foot
    assert reachable.mean() > 0.5 and after[reachable].min() >= 0.0  # lifted out (the xy anchoring on
    # stairs can move a foot over a lower tread, so the 1 cm clearance itself is not guaranteed)
    assert np.all(after >= before - 1e-9)


# -- a wall ------------------------------------------------------------------------------------

WALL = dict(side=-0.45, thickness=1.0, height=2.0)  # face 37 cm beside the right foot (source scale)
KICK = (20, 40)  # frames of the kick: the right leg swings 60 degrees sideways into the wall


def kick_into_the_wall(motion, frames=KICK, degrees=-60.0):
    """The clip with its right knee, ankle and toe turned about the right hip (about +x) by
    degrees sin^2 over frames (start, end), the foot into the wall."""
    p = motion.positions.copy()
    t = np.arange(len(p))
    inside = (t > frames[0]) & (t < frames[1])
    angle = np.radians(degrees) * np.where(inside, np.sin(np.pi * (t - frames[0]) / (frames[1] - frames[0])) ** 2, 0.0)
    hip = p[:, motion.index_of("R_Hip")]
    c, s = np.cos(angle), np.sin(angle)
    for name in ("R_Knee", "R_Ankle", "R_Foot"):
        r = p[:, motion.index_of(name)] - hip
        p[:, motion.index_of(name), 1] = hip[:, 1] + c * r[:, 1] - s * r[:, 2]
        p[:, motion.index_of(name), 2] = hip[:, 2] + s * r[:, 1] + c * r[:, 2]
    return dataclasses.replace(motion, positions=p)


def test_a_foot_in_a_wall_moves_neither_the_grounding_nor_the_stance_feet(tmp_path):
    """A clip standing beside a wall kicks into it (its soles up to 15-20 cm deep,
    robot-sized): the grounding follows the floor under the stance feet (in every frame with a
    source foot in stance on the floor, the robot's lowest such sole is within 2 cm of the
    floor), and a warning names the kick's frames. Grounding by the deepest sole lifts the
    whole clip."""
    from omniretarget_jax.post import sole_probe_positions

    path = write_terrain(generate.wall(**WALL), tmp_path / "wall.obj")
    motion = kick_into_the_wall(demo_motion(FRAMES / 30.0))
    retargeter = retargeter_for(path, "hard_constraint")
    with pytest.warns(UserWarning, match=r"soles go up to \d+ cm into the scene") as caught:
        result = retargeter.retarget(motion)
    message = next(str(w.message) for w in caught if "into the scene" in str(w.message))
    first, last = (int(f) for f in message.rsplit(": ", 1)[1].split("-"))
    assert KICK[0] < first <= 30 <= last < KICK[1]  # the deep frames are the kick's middle
    assert abs(result.prepared.ground_offset) < 0.02
    probes = sole_probe_positions(retargeter.model, result.qpos, {name: local for name, _, local in retargeter.contact.probes})
    lowest = np.stack([probes[name][..., 2].min(axis=1) for name in retargeter.contact.feet], axis=1)  # (T, 2)
    source = result.prepared.motion
    on_floor = source.positions[:, source.indices_of(["L_Foot", "R_Foot"]), 2] < 0.05  # not the kick's slow top
    stance = result.prepared.problem.stance.astype(bool) & on_floor
    standing = np.where(stance, lowest, np.inf).min(axis=1)[stance.any(axis=1)]  # the lowest stance sole
    print(f"wall: ground offset {result.prepared.ground_offset * 1000:.1f} mm, lowest stance sole {standing.min() * 1000:.1f} to {standing.max() * 1000:.1f} mm")
    assert len(standing) > 80 and np.abs(standing).max() <= 0.02


# -- the Terrain: exact, grid and JAX distances, scaling ---------------------------------------


def _scene_points(terrain, n=400, seed=1):
    """n points (n, 3) inside the terrain's grid box."""
    grid = terrain.grid
    unit = np.random.default_rng(seed).uniform(size=(n, 3))
    return np.asarray(grid.origin) + unit * (np.asarray(grid.upper) - np.asarray(grid.origin))


@pytest.mark.parametrize("surface", [generate.stairs(**STAIRS), generate.step(height=0.2, depth=0.8, width=1.0, start=0.2)])
def test_terrain_exact_grid_and_jax_distances_agree(surface):
    """On generated boxes on the floor: the grid distance is within the grid's error bound of
    the exact one, and the JAX lookup gives the grid distance with the gradient of its field."""
    terrain = Terrain.whole(surface, spacing=0.02)
    assert terrain.ground_plane and terrain.scale == 1.0
    points = _scene_points(terrain)
    exact = terrain.distance(points)
    grid = terrain.grid_distance(points)
    assert np.abs(grid - exact).max() <= terrain.grid.error_bound + 1e-5
    distance, gradient = terrain.lookup(points)
    np.testing.assert_allclose(np.asarray(distance), grid, atol=1e-6)
    assert gradient.shape == (len(points), 3)
    _, normal = sdf_lookup(terrain.grid, jnp.asarray(points, jnp.float32))  # the unit gradient
    gradient = np.asarray(gradient)
    length = np.linalg.norm(gradient, axis=1)
    steep = length > 1e-3
    np.testing.assert_allclose(gradient[steep] / length[steep, None], np.asarray(normal)[steep], atol=1e-4)


def test_terrain_scaled_is_the_scaled_mesh():
    """Terrain.scaled(s): the distances (exact, grid, JAX) of the mesh scaled by s about the
    origin, the grid scaled once (scaled_grid), and the solver's traced-scale lookup of the
    unscaled grid (grid_lookup, as solve.constraints.scene_distance) within float rounding."""
    from omniretarget_jax.scene import grid_lookup
    from omniretarget_jax.solve.constraints import scene_distance
    from omniretarget_jax.solve.problem import Scene

    terrain = Terrain.whole(generate.stairs(**STAIRS), spacing=0.02)
    for s in (0.7, 1.3):
        scaled = terrain.scaled(s)
        assert scaled.scale == pytest.approx(s) and scaled.ground_plane
        assert float(scaled.grid.spacing) == pytest.approx(s * float(terrain.grid.spacing))
        points = _scene_points(scaled)
        reference = Terrain(generate.stairs(**STAIRS).apply_scale(s))
        np.testing.assert_allclose(scaled.distance(points), reference.distance(points), atol=1e-9)
        assert np.abs(scaled.grid_distance(points) - reference.distance(points)).max() <= scaled.grid.error_bound + 1e-5
        d, g = scaled.lookup(points)
        d_traced, g_traced = grid_lookup(terrain.grid, jnp.float32(s), jnp.asarray(points, jnp.float32))
        np.testing.assert_allclose(d, d_traced, atol=2e-6)
        np.testing.assert_allclose(g, g_traced, atol=1e-4)
        scene = Scene(grid=jax.tree.map(jnp.asarray, terrain.grid), scale=jnp.float32(s))
        d_scene, g_scene = scene_distance(scene, jnp.asarray(points, jnp.float32))
        np.testing.assert_array_equal(d_scene, d_traced)
        np.testing.assert_array_equal(g_scene, g_traced)
    assert terrain.scaled(1.0) is terrain
    assert terrain.scaled(0.5).scaled(2.0).scale == pytest.approx(1.0)


def test_flat_terrain_distances_are_z():
    flat = Terrain.flat()
    points = np.array([[0.3, -1.0, 0.25], [2.0, 0.0, -0.1], [5.0, 5.0, 3.0]])
    assert flat.is_flat and flat.scaled(0.8) is flat
    np.testing.assert_array_equal(flat.distance(points), points[:, 2])
    np.testing.assert_array_equal(flat.grid_distance(points), points[:, 2])
    np.testing.assert_array_equal(flat.support(points), np.zeros(3))
    distance, gradient = flat.lookup(jnp.asarray(points, jnp.float32))
    np.testing.assert_allclose(distance, points[:, 2], rtol=1e-7)
    np.testing.assert_array_equal(gradient, np.tile([0.0, 0.0, 1.0], (3, 1)))


def test_a_terrain_without_its_grid_has_only_exact_distances():
    terrain = Terrain(generate.step())
    points = np.array([[0.0, 0.0, 0.5], [3.0, 0.0, 0.2]])
    np.testing.assert_allclose(terrain.distance(points), [0.35, 0.2], atol=1e-9)
    with pytest.raises(ValueError, match="no SDF grid"):
        terrain.grid_distance(points)
    with pytest.raises(ValueError, match="needs its mesh"):
        Terrain(grid=Terrain.whole(generate.step()).grid)
