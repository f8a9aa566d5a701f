"""The output formats: names, resampling, the beyondmimic npz and the csv, read back."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omniretarget_jax.export import (
    BEYONDMIMIC_KEYS,
    angular_velocity,
    beyondmimic_arrays,
    is_readable,
    output_paths,
    read_csv,
    resample_qpos,
    write_atomic_npz,
    write_atomic_text,
    write_outputs,
)
from omniretarget_jax.robot.model import joint_info, load_robot_model
from omniretarget_jax.robot.profile import load_robot_config


@pytest.fixture(scope="module")
def g1():
    return load_robot_model(load_robot_config().urdf_path)


def trajectory(model, num_frames: int, framerate: float, yaw_rate: float = 0.8) -> np.ndarray:
    """A smooth qpos (T, nq): the base walks along x, bobs and turns at yaw_rate rad/s; every
    joint swings inside its limits."""
    t = np.arange(num_frames) / framerate
    info = joint_info(model)
    middle = np.where(np.isfinite(info.lower), (info.lower + info.upper) / 2, 0.0)
    half = np.where(np.isfinite(info.lower), (info.upper - info.lower) / 4, 0.3)
    phase = np.linspace(0, np.pi, len(info.names))
    joints = middle + half * np.sin(2.0 * t[:, None] + phase)
    base = np.stack([0.5 * t, 0.1 * np.sin(t), 0.75 + 0.02 * np.cos(3 * t)], axis=1)
    yaw = yaw_rate * t
    quat = np.stack([np.cos(yaw / 2), np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2)], axis=1)
    return np.concatenate([base, quat, joints], axis=1)


def test_output_names_are_predictable(tmp_path):
    expected = {
        "seed": tmp_path / "walk_retargeted.npz",
        "beyondmimic": tmp_path / "walk_retargeted_beyondmimic.npz",
        "csv": tmp_path / "walk_retargeted.csv",
    }
    for given in ("walk", "walk.npz", "walk_retargeted.npz", "walk.csv", "walk_retargeted_beyondmimic.npz"):
        assert output_paths(tmp_path / given, ["seed", "beyondmimic", "csv"]) == expected
    assert list(output_paths(tmp_path / "walk", ["csv", "csv"])) == ["csv"]
    with pytest.raises(ValueError, match="bvh"):
        output_paths(tmp_path / "walk", ["bvh"])


def test_resampling_keeps_aligned_frames_and_unit_quaternions(g1):
    qpos = trajectory(g1, 61, 30.0)
    np.testing.assert_array_equal(resample_qpos(qpos, 30.0, 30.0), qpos)
    np.testing.assert_allclose(resample_qpos(qpos, 30.0, 15.0), qpos[::2], atol=1e-12)
    fine = resample_qpos(qpos, 30.0, 50.0)
    assert fine.shape == (101, g1.nq)  # 2 s at 50 frames/s, both ends included
    np.testing.assert_allclose(np.linalg.norm(fine[:, 3:7], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(fine[5], qpos[3], atol=1e-12)  # t = 0.1 s in both


def test_angular_velocity_of_a_constant_spin():
    dt, rate = 0.02, np.array([0.3, -1.2, 2.0])
    rotations = Rotation.from_rotvec(np.arange(20)[:, None] * dt * rate[None]) * Rotation.from_euler("x", 0.4)
    wxyz = rotations.as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(angular_velocity(wxyz, dt), np.broadcast_to(rate, (20, 3)), atol=1e-9)


def test_beyondmimic_arrays_are_consistent(g1):
    qpos = trajectory(g1, 61, 30.0)
    data = beyondmimic_arrays(g1, qpos, 30.0, fps=50)
    assert set(data) == set(BEYONDMIMIC_KEYS)
    steps, bodies, dof = 101, g1.nbody - 1, g1.nq - 7
    assert data["fps"].tolist() == [50]
    assert data["joint_names"].shape == (dof,) and data["body_names"].shape == (bodies,)
    assert data["body_names"][0] == "pelvis"
    shapes = {"joint_pos": (steps, dof), "joint_vel": (steps, dof), "body_pos_w": (steps, bodies, 3),
              "body_quat_w": (steps, bodies, 4), "body_lin_vel_w": (steps, bodies, 3),
              "body_ang_vel_w": (steps, bodies, 3)}
    assert {k: data[k].shape for k in shapes} == shapes
    resampled = resample_qpos(qpos, 30.0, 50.0)
    np.testing.assert_allclose(data["joint_pos"], resampled[:, 7:], atol=1e-12)
    np.testing.assert_allclose(data["body_pos_w"][:, 0], resampled[:, :3], atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(data["body_quat_w"][:, 0] * resampled[:, 3:7], axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(data["body_quat_w"], axis=-1), 1.0, atol=1e-12)
    dt = 1.0 / 50
    central = lambda x: (x[2:] - x[:-2]) / (2 * dt)  # noqa: E731
    np.testing.assert_allclose(data["joint_vel"][1:-1], central(data["joint_pos"]), atol=1e-9)
    np.testing.assert_allclose(data["body_lin_vel_w"][1:-1], central(data["body_pos_w"]), atol=1e-9)
    np.testing.assert_allclose(data["body_lin_vel_w"][0], (data["body_pos_w"][1] - data["body_pos_w"][0]) / dt, atol=1e-9)
    # Rotating frame t - 1 by the angular velocity over 2 dt gives frame t + 1 (world frame).
    before = Rotation.from_quat(data["body_quat_w"][:-2].reshape(-1, 4)[:, [1, 2, 3, 0]])
    after = Rotation.from_quat(data["body_quat_w"][2:].reshape(-1, 4)[:, [1, 2, 3, 0]])
    step = Rotation.from_rotvec(data["body_ang_vel_w"][1:-1].reshape(-1, 3) * 2 * dt)
    assert np.max((step * before * after.inv()).magnitude()) < 1e-9
    np.testing.assert_allclose(data["body_ang_vel_w"][:, 0, 2], 0.8, atol=1e-9)  # the base's yaw rate


def test_every_format_is_written_and_reads_back(g1, tmp_path):
    qpos = trajectory(g1, 40, 60.0)
    paths = write_outputs(tmp_path / "clip", ["seed", "beyondmimic", "csv"], g1, qpos, 60.0, csv_fps=30)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "clip_retargeted.csv", "clip_retargeted.npz", "clip_retargeted_beyondmimic.npz"
    ]  # and no temporaries
    assert all(is_readable(path, fmt) for fmt, path in paths.items())
    seed = np.load(paths["seed"])
    np.testing.assert_array_equal(seed["joint_pos"], qpos[:, 7:])
    assert list(seed["joint_names"]) == list(joint_info(g1).names)
    lines = paths["csv"].read_text().splitlines()
    assert len(lines) == 20 and len(lines[0].split(",")) == g1.nq  # no header, 30 frames/s
    np.testing.assert_array_equal(read_csv(paths["csv"]), resample_qpos(qpos, 60.0, 30.0))
    row = np.array(lines[7].split(","), dtype=float)
    np.testing.assert_allclose(row[3:7], qpos[14, [4, 5, 6, 3]], atol=1e-12)  # quaternion xyzw
    assert np.load(paths["beyondmimic"])["fps"].tolist() == [50]


def test_seed_npz_with_the_joint_names_given_equals_the_model_s(g1, tmp_path):
    qpos = trajectory(g1, 10, 30.0)
    found = write_outputs(tmp_path / "found", ["seed"], g1, qpos, 30.0)["seed"]
    given = write_outputs(tmp_path / "given", ["seed"], g1, qpos, 30.0, joint_names=joint_info(g1).names)["seed"]
    with np.load(found) as a, np.load(given) as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])


def test_damaged_or_missing_outputs_are_not_readable(tmp_path):
    (tmp_path / "a.csv").write_text("1,2\n")
    np.savez(tmp_path / "b.npz", joint_pos=np.zeros((3, 2)))
    assert not is_readable(tmp_path / "a.csv", "csv")
    assert not is_readable(tmp_path / "b.npz", "beyondmimic")
    assert not is_readable(tmp_path / "missing.npz", "seed")


def test_beyondmimic_fps_must_be_whole(g1):
    with pytest.raises(ValueError, match="whole number"):
        beyondmimic_arrays(g1, trajectory(g1, 10, 30.0), 30.0, fps=47.5)


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_get_a_new_files_permissions(tmp_path, umask, mode):
    import os
    import stat

    import trimesh

    from omniretarget_jax.scene.terrain import write_terrain

    old = os.umask(umask)
    try:
        written = [
            write_atomic_text(tmp_path / "a.txt", "x"),
            write_atomic_npz(tmp_path / "b.npz", x=np.zeros(2)),
            write_terrain(trimesh.creation.box(), tmp_path / "c.obj"),
        ]
    finally:
        os.umask(old)
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == mode, path


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    from omniretarget_jax.files import write_atomic

    path = write_atomic_text(tmp_path / "a.json", "old")

    def fail(stream):
        stream.write(b"partial")
        raise RuntimeError("disk full")

    class Unconvertible:
        def __array__(self, dtype=None, copy=None):
            raise ValueError("not an array")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, fail)
    with pytest.raises(ValueError, match="not an array"):
        write_atomic_npz(tmp_path / "b.npz", x=np.zeros(2), y=Unconvertible())
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_outputs_without_the_model_need_only_the_joint_names(g1, tmp_path):
    qpos = trajectory(g1, 10, 30.0)
    names = joint_info(g1).names
    paths = write_outputs(tmp_path / "clip", ["seed", "csv"], None, qpos, 30.0, joint_names=names)
    assert list(np.load(paths["seed"])["joint_names"]) == list(names)
    with pytest.raises(ValueError, match="beyondmimic.*needs the robot model"):
        write_outputs(tmp_path / "other", ["beyondmimic"], None, qpos, 30.0, joint_names=names)
    with pytest.raises(ValueError, match="joint names"):
        write_outputs(tmp_path / "other", ["seed"], None, qpos, 30.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip_retargeted.csv", "clip_retargeted.npz"]
