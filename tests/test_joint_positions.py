"""The named joint-position adapter: .npy with names, .npz, units, up axis, framerate, errors,
the climbing motion-capture clip, and an end-to-end retarget of it with the G1 "mocap" mapping."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
from conftest import shared_path

from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.data_sources.joint_positions import Y_UP_TO_Z_UP, JointPositionSource, y_up_to_z_up
from omniretarget_jax.motion import resample

NAMES = ["Hips", "Head", "LeftFoot", "RightFoot"]


def y_up_skeleton(frames: int = 3) -> np.ndarray:
    """(T, 4, 3) a person in a +Y-up frame, facing +Z, left on +X; metres."""
    one = np.array([[0.0, 0.95, 0.0], [0.0, 1.6, 0.05], [0.1, 0.05, 0.08], [-0.1, 0.05, 0.08]])
    return np.stack([one + [0.0, 0.0, 0.01 * t] for t in range(frames)])


def z_up_clip(frames: int = 4) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(size=(frames, len(NAMES), 3))


def test_npy_with_a_names_list(tmp_path):
    positions = z_up_clip()
    np.save(tmp_path / "clip.npy", positions)
    motion = JointPositionSource(tmp_path / "clip.npy", joint_names=NAMES, framerate=60).load()
    np.testing.assert_allclose(motion.positions, positions)
    assert motion.target_names == tuple(NAMES) and motion.framerate == 60.0
    assert motion.source_path == str(tmp_path / "clip.npy")


@pytest.mark.parametrize("form", ["json_list", "json_object", "text"])
def test_npy_with_a_names_file(tmp_path, form):
    np.save(tmp_path / "clip.npy", z_up_clip())
    if form == "json_list":
        names_file = tmp_path / "names.json"
        names_file.write_text(json.dumps(NAMES))
    elif form == "json_object":
        names_file = tmp_path / "info.json"
        names_file.write_text(json.dumps({"names": NAMES, "fps": 50}))
    else:
        names_file = tmp_path / "names.txt"
        names_file.write_text("# joints\n" + "\n".join(NAMES) + "\n\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        motion = JointPositionSource(tmp_path / "clip.npy", names_file=names_file).load()
    # Without a rate in the names file the adapter assumes 30 frames/s and says so.
    assert any("assuming 30" in str(w.message) for w in caught) == (form != "json_object")
    assert motion.target_names == tuple(NAMES)
    assert motion.framerate == (50.0 if form == "json_object" else 30.0)


def test_meta_json_beside_the_npy_gives_names_rate_units_and_axis(tmp_path):
    np.save(tmp_path / "joints.npy", y_up_skeleton() * 100.0)
    meta = {"joint_names": NAMES, "framerate": 120.0, "units": "cm", "up_axis": "y"}
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    motion = JointPositionSource(tmp_path / "joints.npy").load()
    assert motion.framerate == 120.0 and motion.target_names == tuple(NAMES)
    np.testing.assert_allclose(motion.positions, y_up_to_z_up(y_up_skeleton()), atol=1e-12)
    # Options win over the file.
    override = JointPositionSource(tmp_path / "joints.npy", framerate=25, units="m", up_axis="z").load()
    assert override.framerate == 25.0
    np.testing.assert_allclose(override.positions, y_up_skeleton() * 100.0)


def test_npz_with_positions_names_and_rate(tmp_path):
    positions = z_up_clip()
    np.savez(tmp_path / "a.npz", positions=positions, joint_names=np.array(NAMES), framerate=np.float64(90))
    np.savez(tmp_path / "b.npz", global_joint_positions=positions * 1000.0, names=np.array(NAMES), mocap_frame_rate=45)
    a = create_data_source("joint_positions", tmp_path / "a.npz").load()
    b = create_data_source("joint_positions", tmp_path / "b.npz", {"units": "mm"}).load()
    assert a.framerate == 90.0 and b.framerate == 45.0 and a.target_names == b.target_names == tuple(NAMES)
    np.testing.assert_allclose(a.positions, positions)
    np.testing.assert_allclose(b.positions, positions, atol=1e-12)
    np.savez(tmp_path / "c.npz", joint_positions=positions, fps=24)
    c = JointPositionSource(tmp_path / "c.npz", joint_names=NAMES).load()
    assert c.framerate == 24.0


def test_units(tmp_path):
    positions = z_up_clip()
    np.save(tmp_path / "clip.npy", positions)
    for units, factor in (("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("CM", 0.01)):
        motion = JointPositionSource(tmp_path / "clip.npy", joint_names=NAMES, framerate=30, units=units).load()
        np.testing.assert_allclose(motion.positions, positions * factor)


def test_y_up_becomes_z_up_with_the_head_above_the_feet(tmp_path):
    np.save(tmp_path / "clip.npy", y_up_skeleton())
    motion = JointPositionSource(tmp_path / "clip.npy", joint_names=NAMES, framerate=30, up_axis="y").load()
    head, left, right, hips = (motion.positions[:, NAMES.index(n)] for n in ("Head", "LeftFoot", "RightFoot", "Hips"))
    assert (head[:, 2] > left[:, 2] + 1.0).all() and (head[:, 2] > right[:, 2] + 1.0).all()
    assert (hips[:, 2] > left[:, 2]).all()
    # Facing +Z with the left on +X in the file -> facing +X with the left on +Y.
    assert ((left - right)[:, 1] > 0.15).all()
    assert ((left - hips)[:, 0] > 0.05).all()
    # The change of frame is a proper rotation (right-handed).
    assert np.linalg.det(Y_UP_TO_Z_UP) == pytest.approx(1.0)
    np.testing.assert_allclose(Y_UP_TO_Z_UP.T @ Y_UP_TO_Z_UP, np.eye(3))
    np.testing.assert_allclose(y_up_to_z_up(np.eye(3)), (Y_UP_TO_Z_UP @ np.eye(3)).T)


def test_climbing_clip():
    folder = shared_path("mocap_climb", "seq_0")
    motion = create_data_source("joint_positions", folder / "joints_120fps.npy").load()
    meta = json.loads((folder / "meta.json").read_text())
    assert motion.target_names == tuple(meta["joint_names"]) and motion.num_targets == 53
    assert motion.framerate == 120.0 and motion.num_frames == 2801
    names = motion.target_names
    assert (motion.positions[:, names.index("Head"), 2] > motion.positions[:, names.index("LeftToeBase"), 2]).all()
    assert resample(motion, 30.0).num_frames == 701


def test_climbing_clip_retargets_onto_the_g1_with_the_mocap_mapping():
    from robot_tracking import mapped_points

    from omniretarget_jax import from_profile, load_robot_config

    motion = create_data_source("joint_positions", shared_path("mocap_climb", "seq_0") / "joints_120fps.npy").load()
    motion = dataclasses.replace(motion, positions=motion.positions[: 2 * 120 + 1])  # the first 2 s
    profile = load_robot_config(source="mocap")
    assert profile.joint_mapping["Hips"] == "pelvis"
    retargeter = from_profile(profile, source_target_names=motion.target_names)
    result = retargeter.retarget(motion)  # resampled to 30 frames/s, flat ground
    assert result.qpos.shape == (61, 7 + 29) and np.isfinite(result.qpos).all()
    points = mapped_points(retargeter, result.qpos)
    targets = result.prepared.problem.targets
    error = np.linalg.norm(points - targets, axis=-1)
    print(f"climbing seq_0, first 2 s: mean tracking error {error.mean():.4f} m, max {error.max():.4f} m")
    assert error.mean() < 0.08


# -- bad input ----------------------------------------------------------------------------------


def load_error(path, error=ValueError, **options) -> str:
    with pytest.raises(error) as info:
        JointPositionSource(path, **options).load()
    message = str(info.value)
    assert str(path) in message, message
    return message


def test_missing_and_unreadable_files(tmp_path):
    assert "not found" in load_error(tmp_path / "none.npy", FileNotFoundError, joint_names=NAMES)
    (tmp_path / "junk.npy").write_bytes(b"not an array at all")
    assert "cannot read" in load_error(tmp_path / "junk.npy", joint_names=NAMES)
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 broken")
    assert "cannot read" in load_error(tmp_path / "junk.npz")
    (tmp_path / "clip.csv").write_text("1,2,3")
    assert "'joint_positions' source reads .npy or .npz files, not '.csv'" in load_error(tmp_path / "clip.csv")


def test_missing_keys_and_names(tmp_path):
    np.savez(tmp_path / "nopos.npz", poses=z_up_clip(), joint_names=np.array(NAMES))
    message = load_error(tmp_path / "nopos.npz")
    assert "no joint positions" in message and "poses" in message
    np.savez(tmp_path / "nonames.npz", positions=z_up_clip())
    assert "no joint names" in load_error(tmp_path / "nonames.npz")
    np.save(tmp_path / "lonely.npy", z_up_clip())
    assert "no joint names" in load_error(tmp_path / "lonely.npy")
    names_file = tmp_path / "bad_names.json"
    names_file.write_text(json.dumps({"labels": NAMES}))
    with pytest.raises(ValueError, match="no joint names.*labels"):
        JointPositionSource(tmp_path / "lonely.npy", names_file=names_file).load()
    (tmp_path / "broken.json").write_text("{ not json")
    with pytest.raises(ValueError, match="broken.json: invalid JSON at line 1"):
        JointPositionSource(tmp_path / "lonely.npy", names_file=tmp_path / "broken.json").load()
    with pytest.raises(FileNotFoundError, match="missing.json"):
        JointPositionSource(tmp_path / "lonely.npy", names_file=tmp_path / "missing.json").load()
    with pytest.raises(ValueError, match="not a string"):
        JointPositionSource(tmp_path / "lonely.npy", joint_names="Hips")


def test_wrong_shapes(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros((5, 12)))
    assert "(T, J, 3)" in load_error(tmp_path / "flat.npy", joint_names=NAMES, framerate=30)
    np.save(tmp_path / "two.npy", np.zeros((5, 4, 2)))
    assert "(T, J, 3)" in load_error(tmp_path / "two.npy", joint_names=NAMES, framerate=30)
    np.save(tmp_path / "clip.npy", z_up_clip())
    assert "3 joint names for 4 joints" in load_error(tmp_path / "clip.npy", joint_names=NAMES[:3], framerate=30)
    np.save(tmp_path / "text.npy", np.array([["a", "b", "c"]] * 4).reshape(2, 2, 3))
    assert "numeric" in load_error(tmp_path / "text.npy", joint_names=NAMES[:2], framerate=30)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values(tmp_path, bad):
    positions = z_up_clip()
    positions[2, 1, 0] = bad
    np.save(tmp_path / "clip.npy", positions)
    message = load_error(tmp_path / "clip.npy", joint_names=NAMES, framerate=30)
    assert "non-finite" in message and "frame 2" in message and "'Head'" in message


@pytest.mark.parametrize("frames", [0, 1])
def test_zero_or_one_frame(tmp_path, frames):
    np.save(tmp_path / "clip.npy", np.zeros((frames, 4, 3)))
    assert f"at least 2 frames, got {frames}" in load_error(tmp_path / "clip.npy", joint_names=NAMES, framerate=30)


def test_bad_options_and_duplicate_names(tmp_path):
    np.save(tmp_path / "clip.npy", z_up_clip())
    assert "unknown units" in load_error(tmp_path / "clip.npy", joint_names=NAMES, framerate=30, units="ft")
    assert "unknown up_axis" in load_error(tmp_path / "clip.npy", joint_names=NAMES, framerate=30, up_axis="x")
    assert "duplicate" in load_error(tmp_path / "clip.npy", joint_names=["A", "A", "B", "C"], framerate=30)
    with pytest.raises(ValueError, match="unknown options"):
        create_data_source("joint_positions", tmp_path / "clip.npy", {"joint_name": NAMES})


def test_no_warning_when_the_rate_is_known(tmp_path):
    np.save(tmp_path / "clip.npy", z_up_clip())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        JointPositionSource(tmp_path / "clip.npy", joint_names=NAMES, framerate=30).load()
