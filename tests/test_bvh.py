"""The BVH adapter: parsing, Euler channel orders, forward kinematics against hand-computed
answers, unit and up-axis conversion, the Mixamo sample, and errors naming file and line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from scipy.spatial.transform import Rotation

from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.data_sources.bvh import BvhSource, axis_rotation, parse_bvh
from omniretarget_jax.motion import MotionData

# Two joints: Hand 10 units along the root's +X. Frame 0 at rest, frame 1 root turned 90 deg about Z.
CHAIN = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Hand
  {
    OFFSET 10 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 5 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
1 2 3 90 0 0 0 0 0
"""


def write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def one_root(channels: str, values: str, child_offset: str = "0 10 0", frames: int = 2) -> str:
    """A root with the given rotation channels and a child at child_offset; frames copies."""
    count = len(channels.split())
    return (
        "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n"
        f" CHANNELS {count} {channels}\n JOINT B\n {{\n  OFFSET {child_offset}\n  CHANNELS 0\n }}\n}}\n"
        f"MOTION\nFrames: {frames}\nFrame Time: 0.01\n" + "".join(values + "\n" for _ in range(frames))
    )


def test_two_joint_chain_with_a_90_degree_z_rotation(tmp_path):
    motion = BvhSource(write(tmp_path, CHAIN), units="m", up_axis="z").load()
    assert motion.target_names == ("Hips", "Hand", "Hand_End")  # the End Site is named after its parent
    np.testing.assert_allclose(motion.positions[0], [[1, 2, 3], [11, 2, 3], [16, 2, 3]], atol=1e-12)
    np.testing.assert_allclose(motion.positions[1], [[1, 2, 3], [1, 12, 3], [1, 17, 3]], atol=1e-12)
    assert motion.framerate == 2.0
    # The hand's world orientation is the root's: 90 deg about Z, wxyz.
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(motion.metadata["joint_orientations"][1, 1], [c, 0, 0, c], atol=1e-12)
    np.testing.assert_allclose(motion.root_translations, motion.positions[:, 0])


def test_centimetres_and_y_up_become_metres_and_z_up(tmp_path):
    motion = BvhSource(write(tmp_path, CHAIN)).load()  # defaults: cm, +Y up
    # (x, y, z)_yup -> (z, x, y)_zup, in metres.
    np.testing.assert_allclose(motion.positions[0, :2], [[0.03, 0.01, 0.02], [0.03, 0.11, 0.02]], atol=1e-12)
    np.testing.assert_allclose(motion.positions[1, :2], [[0.03, 0.01, 0.02], [0.03, 0.01, 0.12]], atol=1e-12)
    mm = BvhSource(write(tmp_path, CHAIN), units="mm", up_axis="z").load()
    np.testing.assert_allclose(mm.positions[1, 1], [0.001, 0.012, 0.003], atol=1e-12)


def test_channel_order_zxy_versus_xyz(tmp_path):
    # Child at (0, 10, 0). ZXY with Z=90, X=90: Rz(90) Rx(90) (0,10,0) = Rz(90) (0,0,10) = (0,0,10).
    zxy = BvhSource(write(tmp_path, one_root("Zrotation Xrotation Yrotation", "90 90 0")), units="m", up_axis="z").load()
    np.testing.assert_allclose(zxy.positions[0, 1], [0, 0, 10], atol=1e-12)
    # XYZ with X=90, Y=0, Z=90: Rx(90) Rz(90) (0,10,0) = Rx(90) (-10,0,0) = (-10,0,0).
    xyz = BvhSource(write(tmp_path, one_root("Xrotation Yrotation Zrotation", "90 0 90")), units="m", up_axis="z").load()
    np.testing.assert_allclose(xyz.positions[0, 1], [-10, 0, 0], atol=1e-12)


def test_rotations_are_intrinsic_in_the_listed_order(tmp_path):
    angles = (30.0, -50.0, 75.0)
    for order in ("XYZ", "ZXY", "YZX", "ZYX"):
        channels = " ".join(f"{axis}rotation" for axis in order)
        values = " ".join(str(a) for a in angles)
        motion = BvhSource(write(tmp_path, one_root(channels, values, "1 2 3")), units="m", up_axis="z").load()
        expected = Rotation.from_euler(order, angles, degrees=True).apply([1.0, 2.0, 3.0])  # intrinsic
        np.testing.assert_allclose(motion.positions[0, 1], expected, atol=1e-12)


def test_rotations_chain_down_the_hierarchy(tmp_path):
    text = """HIERARCHY
ROOT A
{
OFFSET 0 0 0
CHANNELS 1 Zrotation
JOINT B
{
OFFSET 10 0 0
CHANNELS 1 Zrotation
JOINT C
{
OFFSET 10 0 0
CHANNELS 0
}
}
}
MOTION
Frames: 2
Frame Time: 0.1
90 90
0 0
"""
    motion = BvhSource(write(tmp_path, text), units="m", up_axis="z").load()
    # B = Rz(90) (10,0,0) = (0,10,0); C = B + Rz(180) (10,0,0) = (-10,10,0).
    np.testing.assert_allclose(motion.positions[0], [[0, 0, 0], [0, 10, 0], [-10, 10, 0]], atol=1e-12)
    np.testing.assert_allclose(motion.positions[1], [[0, 0, 0], [10, 0, 0], [20, 0, 0]], atol=1e-12)


def test_position_channels_add_to_the_offset_on_any_joint(tmp_path):
    text = one_root("Zrotation", "90", child_offset="10 0 0").replace(
        "  CHANNELS 0", "  CHANNELS 2 Yposition Xposition"
    ).replace("90\n90\n", "90 1 2\n90 1 2\n")
    motion = BvhSource(write(tmp_path, text), units="m", up_axis="z").load()
    # Local translation (10 + 2, 0 + 1, 0), turned 90 deg about Z: (-1, 12, 0).
    np.testing.assert_allclose(motion.positions[0, 1], [-1, 12, 0], atol=1e-12)


def test_axis_rotation_is_right_handed():
    np.testing.assert_allclose(axis_rotation("X", [90.0])[0] @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(axis_rotation("Y", [90.0])[0] @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(axis_rotation("Z", [90.0])[0] @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_prefixes_are_stripped_and_kept_on_request(tmp_path):
    text = CHAIN.replace("ROOT Hips", "ROOT mixamorig:Hips").replace("JOINT Hand", "JOINT mixamorig:Hand")
    path = write(tmp_path, text)
    assert BvhSource(path).load().target_names == ("Hips", "Hand", "Hand_End")
    assert BvhSource(path, strip_prefix=False).load().target_names == (
        "mixamorig:Hips", "mixamorig:Hand", "mixamorig:Hand_End"
    )
    clash = write(tmp_path, text.replace("mixamorig:Hand", "other:Hips"), "clash.bvh")
    with pytest.raises(ValueError, match="clash"):
        BvhSource(clash).load()


def test_crlf_line_endings_and_the_registry(tmp_path):
    path = tmp_path / "crlf.bvh"
    path.write_bytes(CHAIN.replace("\n", "\r\n").encode())
    motion = create_data_source("bvh", path, {"units": "m", "up_axis": "z"}).load()
    np.testing.assert_allclose(motion.positions[1, 1], [1, 12, 3], atol=1e-12)


def test_frame_time_gives_the_framerate(tmp_path):
    text = CHAIN.replace("Frame Time: 0.5", "Frame Time: 0.0333333")
    assert BvhSource(write(tmp_path, text)).load().framerate == 30.0
    text = CHAIN.replace("Frame Time: 0.5", "Frame Time: 0.04")
    assert BvhSource(write(tmp_path, text)).load().framerate == pytest.approx(25.0)
    assert BvhSource(write(tmp_path, text), framerate=12.5).load().framerate == 12.5


def test_mixamo_sample():
    path = shared_path("bvh", "mixamo_sample.bvh")
    motion = BvhSource(path).load()
    assert isinstance(motion, MotionData)
    assert motion.num_frames == 69 and motion.framerate == 30.0
    assert motion.num_targets == 70  # the 55 ROOT/JOINT entries and 15 End Sites
    names = motion.target_names
    mocap = {"Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftUpLeg", "LeftLeg", "LeftFoot",
             "LeftToeBase", "LeftArm", "LeftForeArm", "LeftHand", "RightUpLeg", "RightHand"}  # fmt: skip
    assert mocap <= set(names)
    z = motion.positions[..., 2]
    head, toe = names.index("Head"), names.index("LeftToeBase")
    assert (z[:, head] > z[:, toe] + 1.3).all()  # metres, +Z up: the head is high above the feet
    assert 0.8 < z[:, names.index("Hips")].mean() < 1.1
    assert -0.01 < z.min() < 0.1
    # Facing +X with the left side on +Y (the project's convention) at the first frame.
    left = motion.positions[0, names.index("LeftUpLeg")] - motion.positions[0, names.index("RightUpLeg")]
    toes = motion.positions[0, toe] - motion.positions[0, names.index("LeftFoot")]
    assert left[1] > 0.1 and toes[0] > 0.03


def test_feet_ending_in_end_sites_give_toe_targets(tmp_path):
    """A leg Hips -> LeftUpLeg -> LeftFoot -> End Site (no toe joint), cm, +Y up: the End Site
    is the toe target LeftFoot_End, ahead of the foot, and follows the foot's rotation."""
    text = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition"
        " Zrotation Xrotation Yrotation\n JOINT LeftUpLeg\n {\n  OFFSET 10 0 0\n  CHANNELS 0\n"
        "  JOINT LeftFoot\n  {\n   OFFSET 0 -80 0\n   CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "   End Site\n   {\n    OFFSET 0 -5 15\n   }\n  }\n }\n}\nMOTION\nFrames: 2\n"
        "Frame Time: 0.02\n0 90 0 0 0 0 0 0 0\n0 90 0 0 0 0 0 -90 0\n"
    )
    motion = BvhSource(write(tmp_path, text)).load()
    assert motion.target_names == ("Hips", "LeftUpLeg", "LeftFoot", "LeftFoot_End")
    # Y-up (x, y, z) cm -> Z-up (z, x, y) m. Foot at (10, 10, 0) cm; toe 15 cm ahead (+Z_yup -> +X).
    np.testing.assert_allclose(motion.positions[0, 2], [0.0, 0.10, 0.10], atol=1e-12)
    np.testing.assert_allclose(motion.positions[0, 3], [0.15, 0.10, 0.05], atol=1e-12)
    # Frame 1: the foot turned -90 deg about X_yup: Rx(-90) (0, -5, 15) = (0, 15, 5).
    np.testing.assert_allclose(motion.positions[1, 3], [0.05, 0.10, 0.25], atol=1e-12)
    assert list(motion.indices_of(["LeftFoot_End"])) == [3]


def test_an_end_site_name_that_clashes_with_a_joint(tmp_path):
    text = (
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
        " JOINT Hips_End\n {\n  OFFSET 0 1 0\n  CHANNELS 0\n }\n End Site\n {\n  OFFSET 0 2 0\n }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n0 0 0\n"
    )
    expect_error(tmp_path, text, "duplicate", "<parent>_End", "Hips_End")


def test_mixamo_sample_retargets_with_the_g1_mocap_mapping():
    from robot_tracking import mapped_points

    from omniretarget_jax import from_profile, load_robot_config

    motion = BvhSource(shared_path("bvh", "mixamo_sample.bvh")).load()
    motion = dataclasses.replace(motion, positions=motion.positions[:60], root_orientations=None,
                                 root_translations=None, metadata={})  # fmt: skip
    retargeter = from_profile(load_robot_config(source="mocap"), source_target_names=motion.target_names)
    result = retargeter.retarget(motion)
    assert np.isfinite(result.qpos).all()
    points = mapped_points(retargeter, result.qpos)
    error = np.linalg.norm(points - result.prepared.problem.targets, axis=-1).mean()
    assert error < 0.08, error


# -- bad input ----------------------------------------------------------------------------------


def expect_error(tmp_path, text: str, *fragments: str) -> None:
    path = write(tmp_path, text, "bad.bvh")
    with pytest.raises(ValueError) as info:
        BvhSource(path).load()
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message


def test_unclosed_brace(tmp_path):
    text = CHAIN.replace("    }\n  }\n}\n", "    }\n  }\n")
    expect_error(tmp_path, text, "unbalanced braces", "ROOT Hips opened at line 3", "line 15")


def test_extra_closing_brace(tmp_path):
    expect_error(tmp_path, CHAIN.replace("}\nMOTION", "}\n}\nMOTION"), "unbalanced braces", "line 16")


def test_missing_offset(tmp_path):
    expect_error(tmp_path, CHAIN.replace("    OFFSET 10 0 0\n", ""), "JOINT Hand: expected OFFSET", "line 8")


def test_missing_channels(tmp_path):
    text = CHAIN.replace("    CHANNELS 3 Zrotation Xrotation Yrotation\n", "")
    expect_error(tmp_path, text, "JOINT Hand: expected CHANNELS", "line 9")


def test_joint_outside_a_root(tmp_path):
    expect_error(tmp_path, CHAIN.replace("ROOT Hips", "JOINT Hips"), "JOINT outside a ROOT", "line 2")


def test_unknown_channel_and_short_channel_list(tmp_path):
    expect_error(tmp_path, CHAIN.replace("Xrotation Yrotation\n  JOINT", "Xrotation Wrotation\n  JOINT"),
                 "unknown channel 'Wrotation'", "line 5")  # fmt: skip
    expect_error(tmp_path, CHAIN.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 4 Zrotation Xrotation Yrotation"),
                 "CHANNELS 4 lists only 3", "line 10")  # fmt: skip


def test_channel_count_differs_from_the_frame_data(tmp_path):
    expect_error(tmp_path, CHAIN.replace("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 0 0 0"),
                 "line 20", "frame 1 has 8 values", "9 channels")  # fmt: skip


def test_wrong_frame_count(tmp_path):
    expect_error(tmp_path, CHAIN.replace("Frames: 2", "Frames: 3"), "'Frames: 3'", "2 frame lines")


def test_non_numeric_value(tmp_path):
    expect_error(tmp_path, CHAIN.replace("1 2 3 90", "1 two 3 90"), "line 20", "non-numeric value 'two'")


def test_non_finite_value(tmp_path):
    expect_error(tmp_path, CHAIN.replace("1 2 3 90", "1 nan 3 90"), "line 20", "non-finite", "Hips Yposition")


def test_zero_or_one_frame(tmp_path):
    expect_error(tmp_path, CHAIN.replace("Frames: 2", "Frames: 0").split("1 2 3")[0], "at least 2 frames", "line 17")
    one = CHAIN.replace("Frames: 2", "Frames: 1").replace("1 2 3 90 0 0 0 0 0\n", "")
    expect_error(tmp_path, one, "at least 2 frames", "declares 1")


def test_missing_sections_and_bad_header(tmp_path):
    expect_error(tmp_path, CHAIN.split("MOTION")[0], "no MOTION section")
    expect_error(tmp_path, CHAIN.replace("HIERARCHY\n", ""), "starts with HIERARCHY", "line 1")
    expect_error(tmp_path, CHAIN.replace("Frame Time: 0.5", "Frame Time: soon"), "line 18", "frame time")
    expect_error(tmp_path, CHAIN.replace("Frame Time: 0.5", "Frame Time: 0"), "line 18", "> 0")
    expect_error(tmp_path, CHAIN.replace("OFFSET 10 0 0", "OFFSET 10 zero 0"), "line 8", "expected a number")


def test_unreadable_and_missing_files(tmp_path):
    missing = tmp_path / "nowhere.bvh"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        BvhSource(missing).load()
    binary = tmp_path / "binary.bvh"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(ValueError, match="binary.bvh"):
        BvhSource(binary).load()


def test_bad_options_name_the_file(tmp_path):
    path = write(tmp_path, CHAIN)
    with pytest.raises(ValueError, match="unknown units 'furlong'"):
        BvhSource(path, units="furlong").load()
    with pytest.raises(ValueError, match="unknown up_axis 'x'"):
        BvhSource(path, up_axis="x").load()


def test_parse_bvh_gives_channels_in_file_order():
    clip = parse_bvh(CHAIN, "chain.bvh")
    assert clip.skeleton.names == ("Hips", "Hand", "Hand_End")
    assert clip.skeleton.channels[1:] == (("Zrotation", "Xrotation", "Yrotation"), ())
    assert list(clip.skeleton.parents) == [-1, 0, 1]
    assert list(clip.skeleton.first_channel) == [0, 6, 9]
    np.testing.assert_array_equal(clip.skeleton.offsets[2], [5, 0, 0])
    assert clip.frames.shape == (2, 9) and clip.frame_time == 0.5
