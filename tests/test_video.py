"""Offscreen rendering of a retargeted clip to mp4 (headless OpenGL: EGL or OSMesa)."""

import numpy as np
import pytest
import trimesh

from omniretarget_jax.cli import main
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.robot.profile import load_robot_config
from omniretarget_jax.viz.video import (
    KEYPOINT_RGBA,
    camera_view,
    gl_context,
    render_frames,
    robot_boxes,
    scene_model,
    write_mp4,
)

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="the video extra is not installed")
WIDTH, HEIGHT = 320, 240


@pytest.fixture(scope="module")
def gl():
    """Skip when no OpenGL context can be made on this machine (no EGL or OSMesa library)."""
    try:
        context = gl_context(WIDTH, HEIGHT)
    except RuntimeError as error:
        pytest.skip(f"no headless OpenGL backend: {error}")
    context.free()


@pytest.fixture(scope="module")
def robot_path():
    return load_robot_config().urdf_path


def standing(model, num_frames: int) -> np.ndarray:
    """qpos (T, nq): the robot standing, walking 0.1 m per frame along x."""
    qpos = np.zeros((num_frames, model.nq))
    qpos[:, 0] = 0.1 * np.arange(num_frames)
    qpos[:, 2], qpos[:, 3] = 0.79, 1.0
    return qpos


def is_keypoint_colour(image: np.ndarray) -> np.ndarray:
    """(H, W) True where a pixel is orange like the keypoint spheres (shaded)."""
    assert KEYPOINT_RGBA[0] > 2 * KEYPOINT_RGBA[1] > 4 * KEYPOINT_RGBA[2]
    r, g, b = (image[..., i].astype(float) for i in range(3))
    return (r > 120) & (r > 1.5 * g) & (r > 2.5 * b)


def test_frames_show_the_robot_and_the_keypoints(gl, robot_path, tmp_path):
    model = scene_model(robot_path, width=WIDTH, height=HEIGHT)
    qpos = standing(model, 3)
    keypoints = qpos[:, None, :3] + np.array([[0.0, -0.5, 0.4], [0.0, 0.5, 0.4]])  # beside the robot's chest
    frames = list(render_frames(model, qpos, keypoints, width=WIDTH, height=HEIGHT, keypoint_radius=0.08))
    assert len(frames) == 3 and frames[0].shape == (HEIGHT, WIDTH, 3) and frames[0].dtype == np.uint8
    bare = next(render_frames(model, qpos[:1], width=WIDTH, height=HEIGHT))
    assert is_keypoint_colour(frames[0]).sum() > 20 and is_keypoint_colour(bare).sum() < 5
    assert np.abs(frames[0].astype(int) - bare.astype(int)).max() > 100  # the spheres changed pixels
    assert frames[0].std() > 10  # not a blank image
    path = write_mp4(tmp_path / "clip.mp4", frames, fps=30)
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]  # no temporary left
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == (WIDTH, HEIGHT) and sum(1 for _ in reader) == 3


def test_a_terrain_mesh_replaces_the_floor(gl, robot_path):
    step = trimesh.creation.box(extents=(1.0, 1.0, 0.3), transform=trimesh.transformations.translation_matrix((1.5, 0, 0.15)))
    model = scene_model(robot_path, step, width=WIDTH, height=HEIGHT)
    assert model.geom("or_terrain").type == 7  # mjGEOM_MESH
    image = next(render_frames(model, standing(model, 1), width=WIDTH, height=HEIGHT))
    assert image.std() > 10


def test_bad_keypoints_are_refused(robot_path):
    model = scene_model(robot_path, width=WIDTH, height=HEIGHT)
    with pytest.raises(ValueError, match="keypoints"):
        next(render_frames(model, standing(model, 3), np.zeros((2, 5, 3)), width=WIDTH, height=HEIGHT))


def test_cli_saves_a_video(gl, tmp_path, capsys):
    clip = tmp_path / "walk.npy"
    np.save(clip, demo_motion(duration=0.5).positions)
    video = tmp_path / "walk.mp4"
    assert main(["retarget", "--motion", str(clip), "--output", str(tmp_path / "walk"), "--save-video", str(video)]) == 0
    assert f"video: {video} (15 frames" in capsys.readouterr().out
    reader = imageio_ffmpeg.read_frames(str(video))
    assert next(reader)["fps"] == 30 and sum(1 for _ in reader) == 15


def test_a_terrain_clip_has_a_floor_under_the_terrain(robot_path):
    step = trimesh.creation.box(extents=(1.0, 1.0, 0.3), transform=trimesh.transformations.translation_matrix((1.5, 0, 0.1)))
    model = scene_model(robot_path, step, width=WIDTH, height=HEIGHT)
    floor = model.geom("or_floor")
    assert floor.type == 0 and floor.bodyid == 0  # mjGEOM_PLANE, a world geom
    assert -0.052 < floor.pos[2] < step.vertices[:, 2].min()  # just under the box bottom, z = -0.05
    assert model.geom("or_terrain").type == 7


def test_robot_boxes_hold_every_body_of_every_frame(robot_path):
    import mujoco

    model = scene_model(robot_path, width=WIDTH, height=HEIGHT)
    qpos = standing(model, 4)
    qpos[:, 7:] = np.random.default_rng(0).uniform(model.jnt_range[1:, 0], model.jnt_range[1:, 1], size=(4, model.nq - 7))
    boxes = robot_boxes(model, qpos)
    data = mujoco.MjData(model)
    for q, (lower, upper) in zip(qpos, boxes):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        assert np.all(data.xpos[1:] >= lower) and np.all(data.xpos[1:] <= upper)
        assert upper[2] - lower[2] > 0.5


@pytest.mark.parametrize("aspect", [4 / 3, 0.5])
def test_camera_view_sees_the_whole_box_from_any_direction(aspect):
    rng = np.random.default_rng(3)
    fovy = 45.0
    tan_y = np.tan(np.deg2rad(fovy) / 2)
    tan_x = aspect * tan_y
    for _ in range(50):
        lower = rng.uniform(-3, 3, size=3)
        upper = lower + rng.uniform(0.1, 4, size=3)
        lookat, distance = camera_view(lower, upper, fovy, aspect)
        forward = rng.normal(size=3)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        eye = lookat - distance * forward
        corners = np.array([[(lower, upper)[i][0], (lower, upper)[j][1], (lower, upper)[k][2]]
                            for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        v = corners - eye
        depth = v @ forward
        assert np.all(depth > 0)
        assert np.all(np.abs(v @ right) <= tan_x * depth) and np.all(np.abs(v @ up) <= tan_y * depth)
