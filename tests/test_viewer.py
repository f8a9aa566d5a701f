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
    expected = interaction_mesh_segments(result.prepared.problem.targets[12], rt.config.ground_grid_size, rt.config.ground_grid_margin)
    np.testing.assert_allclose(edges.points, expected, atol=1e-6)

    viewer.show_mesh.value = False
    assert scene.get_handle_by_name("/interaction_mesh") is None


def test_interaction_mesh_links_every_keypoint():
    targets = np.random.default_rng(1).uniform([-0.3, -0.3, 0.1], [0.3, 0.3, 1.5], size=(14, 3))
    segments = interaction_mesh_segments(targets, 4, 0.3)
    assert segments.shape[1:] == (2, 3)
    ends = segments.reshape(-1, 3)
    assert all(np.any(np.all(np.isclose(ends, t), axis=1)) for t in targets)
    assert np.all(ends[:, 2] >= 0.0)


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
