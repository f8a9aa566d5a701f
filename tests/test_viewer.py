"""The interactive viewer: a viser server in this process, inspected through its scene API."""

import signal
import socket
import subprocess
import sys
import urllib.request

import numpy as np
import pytest

from omniretarget_jax import demo_motion
from omniretarget_jax.robot.model import body_names

pytest.importorskip("viser", reason="the viewer extra is not installed")

from omniretarget_jax.viz.viewer import MotionViewer, interaction_mesh_segments  # noqa: E402
from robot_tracking import retargeter  # noqa: E402
from robot_tracking import shipped_profiles  # noqa: E402


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def g1_clip():
    """The G1 retargeter (cached across test modules) and a retargeted 1 s clip."""
    profile = next(p for p in shipped_profiles() if p.stem == "unitree_g1")
    rt = retargeter(str(profile))
    return rt, rt.retarget(demo_motion(duration=1.0))


@pytest.fixture
def viewer(g1_clip):
    rt, result = g1_clip
    viewer = MotionViewer.from_result(rt, result, port=free_port())
    yield viewer
    viewer.stop()


def test_viewer_serves_the_robot_and_follows_the_slider(viewer, g1_clip):
    rt, result = g1_clip
    with urllib.request.urlopen(viewer.url, timeout=10) as page:  # the client page is served
        assert page.status == 200
    scene = viewer.server.scene
    names = body_names(rt.model)
    pelvis = scene.get_handle_by_name("/robot/pelvis")
    assert pelvis is not None and len(viewer.bodies) == rt.model.nbody - 1
    geoms = [g for g in range(rt.model.ngeom) if rt.model.geom_group[g] <= 2]
    assert all(scene.get_handle_by_name(f"/robot/{names[rt.model.geom_bodyid[g]]}/geom_{g}") for g in geoms)
    assert scene.get_handle_by_name("/ground") is not None
    np.testing.assert_allclose(pelvis.position, result.qpos[0, :3], atol=1e-6)

    viewer.frame.value = 12  # what moving the slider in the browser does
    np.testing.assert_allclose(pelvis.position, result.qpos[12, :3], atol=1e-6)
    np.testing.assert_allclose(np.abs(np.dot(pelvis.wxyz, result.qpos[12, 3:7])), 1.0, atol=1e-6)
    points = scene.get_handle_by_name("/source/keypoints").points  # viser keeps them in float16
    np.testing.assert_allclose(points, result.prepared.motion.positions[12], atol=2e-3)
    edges = scene.get_handle_by_name("/interaction_mesh")
    expected = interaction_mesh_segments(
        result.prepared.problem.targets, 12, rt.settings.preparation.ground_grid_size,
        rt.settings.preparation.ground_grid_margin, rt.settings.preparation.topology_interval,
    )
    np.testing.assert_allclose(edges.points, expected, atol=1e-6)

    viewer.show_mesh.value = False
    assert scene.get_handle_by_name("/interaction_mesh") is None


def has_point(ends: np.ndarray, point: np.ndarray) -> bool:
    return bool(np.any(np.all(np.isclose(ends, point), axis=1)))


def test_interaction_mesh_links_every_keypoint():
    targets = np.random.default_rng(1).uniform([-0.3, -0.3, 0.1], [0.3, 0.3, 1.5], size=(1, 14, 3))
    segments = interaction_mesh_segments(targets, 0, 4, 0.3)
    assert segments.shape[1:] == (2, 3)
    ends = segments.reshape(-1, 3)
    assert all(has_point(ends, t) for t in targets[0])
    assert np.all(ends[:, 2] >= 0.0)


def test_interaction_mesh_is_the_solvers_on_terrain_and_object_clips():
    """Terrain samples replace the ground grid, object points join, and frame t has the
    topology of its topology frame drawn between its own vertices."""
    from omniretarget_jax import mesh

    rng = np.random.default_rng(2)
    targets = rng.uniform([-0.3, -0.3, 0.5], [0.3, 0.3, 1.5], size=(6, 14, 3))
    targets += np.linspace(0, 0.5, 6)[:, None, None] * [1.0, 0.0, 0.0]  # walking along x
    terrain = np.repeat(rng.uniform([-1, -1, 0.2], [1, 1, 0.4], size=(1, 20, 3)), 6, axis=0)
    objects = rng.uniform([-0.5, -0.5, 0.8], [0.5, 0.5, 1.2], size=(6, 8, 3))
    segments = interaction_mesh_segments(targets, 5, 4, 0.3, 4, terrain, objects)
    ends = segments.reshape(-1, 3)
    assert all(has_point(ends, p) for p in np.concatenate([targets[5], objects[5]]))
    assert sum(has_point(ends, p) for p in terrain[5]) >= 10
    assert not has_point(ends, mesh.ground_grid(targets[5:6], 4, 0.3)[0, 0])  # no ground grid
    vertices = mesh.mesh_vertices(targets, 4, 0.3, 1, terrain, objects)
    edges = np.unique(np.sort(mesh.delaunay_edges(vertices[4]), axis=1), axis=0)  # frame 5's topology frame
    np.testing.assert_allclose(segments, vertices[5][edges])


def test_mismatched_keypoints_are_refused(g1_clip):
    rt, result = g1_clip
    with pytest.raises(ValueError, match="source_points"):
        MotionViewer(rt.model, result.qpos, 30.0, source_points=np.zeros((3, 22, 3)), port=free_port())


def test_cli_vis_serves_until_interrupted(tmp_path):
    clip = tmp_path / "walk.npy"
    np.save(clip, demo_motion(duration=0.5).positions)
    port = free_port()
    command = [sys.executable, "-m", "omniretarget_jax", "retarget", "--motion", str(clip),
               "--output", str(tmp_path / "walk"), "--vis", "--vis-port", str(port)]
    # Ctrl-C's SIGINT reaches the viewer even where the test runner was started in the background
    # (a shell's background job ignores SIGINT, and its children inherit that).
    restore_interrupt = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=restore_interrupt
    )
    try:
        lines = []
        for line in process.stdout:  # the viewer line comes once the clip is retargeted
            lines.append(line)
            if line.startswith("viewer:"):
                break
        assert lines and lines[-1].startswith(f"viewer: http://127.0.0.1:{port}"), "".join(lines)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=10) as page:
            assert page.status == 200
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=30) == 0
    finally:
        process.kill()


def test_a_terrain_clip_shows_the_ground_grid_and_the_terrain(tmp_path):
    import trimesh
    from humanoid_urdf import write_humanoid_urdf

    from omniretarget_jax.robot.model import load_robot_model

    model = load_robot_model(write_humanoid_urdf(tmp_path / "robot"))
    qpos = np.zeros((3, model.nq))
    qpos[:, 2], qpos[:, 3] = 0.7, 1.0
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.3))
    viewer = MotionViewer(model, qpos, 30.0, terrain=box, port=free_port())
    try:
        assert viewer.server.scene.get_handle_by_name("/ground") is not None
        assert viewer.server.scene.get_handle_by_name("/terrain") is not None
    finally:
        viewer.stop()


def test_interaction_mesh_drawn_is_the_topology_the_solver_uses():
    """The edges drawn at frame t, as a uniform Laplacian over frame t's vertices, give the H
    = C^T C of the solver's C for frame t (topology_interval 4: its block's middle frame)."""
    from omniretarget_jax import mesh
    from omniretarget_jax.solve import problem

    rng = np.random.default_rng(3)
    targets = rng.uniform([-0.3, -0.3, 0.5], [0.3, 0.3, 1.5], size=(1, 14, 3))
    targets = targets + rng.normal(0.0, 0.03, (7, 14, 3)).cumsum(axis=0)
    c = problem.frame_blocks(mesh.clip_laplacian_sqrt(targets, 10.0, 4, 0.3, workers=1, topology_interval=4), 4, len(targets))
    for t in (0, 3, 4, 6):
        vertices = mesh.mesh_vertices(targets[t : t + 1], 4, 0.3)[0]
        ends = interaction_mesh_segments(targets, t, 4, 0.3, 4).reshape(-1, 3)
        index = np.argmin(((ends[:, None] - vertices[None]) ** 2).sum(-1), axis=1).reshape(-1, 2)
        laplacian = mesh.uniform_laplacian(len(vertices), index)
        np.testing.assert_allclose(c[t].T @ c[t], mesh.energy_matrix(laplacian, 14, 10.0), atol=1e-9)
