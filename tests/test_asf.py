"""The ASF/AMC adapter: a small CMU-style skeleton written here, forward kinematics against
hand-computed end points, CMU inches and +Y up to metres and +Z up, radians, the mapping onto
the shipped G1 profile, and errors naming file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.data_sources.asf import AsfAmcSource, euler_matrix
from omniretarget_jax.data_sources.bvh import axis_rotation

# (name, direction, length, axis angles, dof), +Y up, facing +Z, left on +X (CMU's rest pose).
BONES = [
    ("lhipjoint", "1 0 0", 4, "0 0 0", ""),
    ("lfemur", "0 -1 0", 16, "0 0 20", "rx ry rz"),
    ("ltibia", "0 -1 0", 16, "0 0 0", "rx"),
    ("lfoot", "0 0 1", 5, "0 0 0", "rx rz"),
    ("ltoes", "0 0 1", 2, "0 0 0", "rx"),
    ("rhipjoint", "-1 0 0", 4, "0 0 0", ""),
    ("rfemur", "0 -1 0", 16, "0 0 -20", "rx ry rz"),
    ("rtibia", "0 -1 0", 16, "0 0 0", "rx"),
    ("rfoot", "0 0 1", 5, "0 0 0", "rx rz"),
    ("rtoes", "0 0 1", 2, "0 0 0", "rx"),
    ("lowerback", "0 1 0", 8, "0 0 0", "rx ry rz"),
    ("upperback", "0 1 0", 4, "0 0 0", "rx ry rz"),
    ("thorax", "0 1 0", 4, "0 0 0", "rx ry rz"),
    ("lowerneck", "0 1 0", 2, "0 0 0", "rx ry rz"),
    ("upperneck", "0 1 0", 2, "0 0 0", "rx ry rz"),
    ("head", "0 1 0", 3, "0 0 0", "rx ry rz"),
    ("lclavicle", "1 0 0", 3, "0 0 0", "ry rz"),
    ("lhumerus", "1 0 0", 10, "0 0 90", "rx ry rz"),
    ("lradius", "1 0 0", 9, "0 0 90", "rx"),
    ("rclavicle", "-1 0 0", 3, "0 0 0", "ry rz"),
    ("rhumerus", "-1 0 0", 10, "0 0 -90", "rx ry rz"),
    ("rradius", "-1 0 0", 9, "0 0 -90", "rx"),
]
HIERARCHY = [
    "root lhipjoint rhipjoint lowerback",
    "lhipjoint lfemur", "lfemur ltibia", "ltibia lfoot", "lfoot ltoes",
    "rhipjoint rfemur", "rfemur rtibia", "rtibia rfoot", "rfoot rtoes",
    "lowerback upperback", "upperback thorax", "thorax lowerneck lclavicle rclavicle",
    "lowerneck upperneck", "upperneck head", "lclavicle lhumerus", "lhumerus lradius",
    "rclavicle rhumerus", "rhumerus rradius",
]  # fmt: skip
LENGTH = 0.45  # CMU: 1 file unit = 1 / 0.45 inch
METRES = 0.0254 / LENGTH

# Frame 1 at rest; frame 2: root moved to (1, 36, 2) and turned 90 deg about Y, left knee
# (ltibia rx) 90 deg; frame 3: lfoot rx 90 then rz 90, lhumerus rx 90 (about its axis frame's x).
FRAMES = [
    {"root": [0, 36, 0, 0, 0, 0]},
    {"root": [1, 36, 2, 0, 90, 0], "ltibia": [90]},
    {"root": [0, 36, 0, 0, 0, 0], "lfoot": [90, 90], "lhumerus": [90, 0, 0]},
]


def asf_text(length: float = LENGTH, angle: str = "deg", bones=BONES, hierarchy=HIERARCHY) -> str:
    to_angle = (lambda a: a) if angle == "deg" else np.deg2rad
    blocks = []
    for i, (name, direction, size, axis, dof) in enumerate(bones, start=1):
        angles = " ".join(f"{to_angle(float(a)):.12g}" for a in axis.split())
        lines = [f"     id {i}", f"     name {name}", f"     direction {direction}", f"     length {size}",
                 f"     axis {angles} XYZ"]  # fmt: skip
        if dof:
            lines.append(f"    dof {dof}")
            lines.append("    limits " + "\n           ".join("(-180.0 180.0)" for _ in dof.split()))
        blocks.append("  begin\n" + "\n".join(lines) + "\n  end\n")
    return (
        "# a test skeleton\n:version 1.10\n:name VICON\n"
        f":units\n  mass 1.0\n  length {length}\n  angle {angle}\n"
        ":documentation\n   written by the test\n"
        ":root\n   order TX TY TZ RX RY RZ\n   axis XYZ\n   position 0 0 0\n   orientation 0 0 0\n"
        ":bonedata\n" + "".join(blocks) + ":hierarchy\n  begin\n"
        + "".join(f"    {line}\n" for line in hierarchy) + "  end\n"
    )


def amc_text(frames=FRAMES, angle: str = "deg", bones=BONES) -> str:
    lines = ["#!OML:ASF test.asf", ":FULLY-SPECIFIED", ":DEGREES" if angle == "deg" else ":RADIANS"]
    for number, frame in enumerate(frames, start=1):
        lines.append(str(number))
        root = list(frame["root"])
        if angle == "rad":
            root[3:] = np.deg2rad(root[3:])
        lines.append("root " + " ".join(f"{v:.12g}" for v in root))
        for name, _, _, _, dof in bones:
            if dof:
                values = frame.get(name, [0.0] * len(dof.split()))
                values = np.deg2rad(values) if angle == "rad" else values
                lines.append(f"{name} " + " ".join(f"{v:.12g}" for v in values))
    return "\n".join(lines) + "\n"


def write_clip(folder: Path, asf: str | None = None, amc: str | None = None, stem: str = "07_01") -> Path:
    """<folder>/07.asf and <folder>/<stem>.amc (CMU's subject/trial naming); returns the AMC path."""
    (folder / "07.asf").write_text(asf_text() if asf is None else asf)
    path = folder / f"{stem}.amc"
    path.write_text(amc_text() if amc is None else amc)
    return path


def y_up(point) -> list[float]:
    """A +Y-up point in file units -> +Z-up metres."""
    x, y, z = point
    return [z * METRES, x * METRES, y * METRES]


def test_end_points_match_hand_computed_values(tmp_path):
    motion = AsfAmcSource(write_clip(tmp_path)).load()
    names = motion.target_names
    assert names[0] == "root" and len(names) == 1 + len(BONES) and set(names[1:]) == {b[0] for b in BONES}
    assert motion.framerate == 120.0 and motion.num_frames == 3

    def at(frame: int, name: str) -> np.ndarray:
        return motion.positions[frame, names.index(name)]

    rest = {"root": (0, 36, 0), "lhipjoint": (4, 36, 0), "lfemur": (4, 20, 0), "ltibia": (4, 4, 0),
            "lfoot": (4, 4, 5), "ltoes": (4, 4, 7), "rtoes": (-4, 4, 7), "lowerback": (0, 44, 0),
            "thorax": (0, 52, 0), "head": (0, 59, 0), "lclavicle": (3, 52, 0), "lhumerus": (13, 52, 0),
            "lradius": (22, 52, 0), "rradius": (-22, 52, 0)}  # fmt: skip
    for name, point in rest.items():
        np.testing.assert_allclose(at(0, name), y_up(point), atol=1e-12, err_msg=name)
    # Frame 2: Ry(90) takes +X to -Z. Hip (1, 36, -2); knee 16 below; ltibia's Rx(90) turns the
    # shin (0, -16, 0) to (0, 0, -16), the root's Ry(90) to (-16, 0, 0).
    np.testing.assert_allclose(at(1, "root"), y_up((1, 36, 2)), atol=1e-12)
    np.testing.assert_allclose(at(1, "lhipjoint"), y_up((1, 36, -2)), atol=1e-12)
    np.testing.assert_allclose(at(1, "lfemur"), y_up((1, 20, -2)), atol=1e-12)
    np.testing.assert_allclose(at(1, "ltibia"), y_up((-15, 20, -2)), atol=1e-12)
    np.testing.assert_allclose(at(1, "rhipjoint"), y_up((1, 36, 6)), atol=1e-12)
    # Frame 3: lfoot M = Rz(90) @ Rx(90): (0, 0, 5) -> (0, -5, 0) -> (5, 0, 0); ltoes follows.
    # lhumerus: C = Rz(90), C Rx(90) C^-1 = Ry(90): (10, 0, 0) -> (0, 0, -10); lradius follows.
    np.testing.assert_allclose(at(2, "lfoot"), y_up((9, 4, 0)), atol=1e-12)
    np.testing.assert_allclose(at(2, "ltoes"), y_up((11, 4, 0)), atol=1e-12)
    np.testing.assert_allclose(at(2, "lhumerus"), y_up((3, 52, -10)), atol=1e-12)
    np.testing.assert_allclose(at(2, "lradius"), y_up((3, 52, -19)), atol=1e-12)
    np.testing.assert_allclose(at(2, "rradius"), y_up((-22, 52, 0)), atol=1e-12)
    np.testing.assert_allclose(motion.root_translations, motion.positions[:, 0])
    # The root's world rotation at frame 2, Ry(90) in +Y up, is a 90 deg turn about +Z in +Z up.
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(motion.root_orientations[1], [c, 0, 0, c], atol=1e-12)
    assert list(motion.metadata["parents"][:3]) == [-1, 0, 1]


def test_radians_metres_and_the_registry(tmp_path):
    degrees = AsfAmcSource(write_clip(tmp_path)).load()
    folder = tmp_path / "rad"
    folder.mkdir()
    path = write_clip(folder, asf=asf_text(angle="rad"), amc=amc_text(angle="rad"))
    radians = create_data_source("asf", path, {}).load()
    np.testing.assert_allclose(radians.positions, degrees.positions, atol=1e-9)
    metres = create_data_source("asf", path, {"units": "m", "up_axis": "z", "framerate": 60}).load()
    assert metres.framerate == 60.0
    np.testing.assert_allclose(metres.positions[0, 0], [0.0, 36 / LENGTH, 0.0], atol=1e-9)


def test_the_skeleton_file_is_found_or_named(tmp_path):
    path = write_clip(tmp_path, stem="walk")
    with pytest.raises(FileNotFoundError, match="07.asf|walk.asf"):
        AsfAmcSource(path).load()
    motion = AsfAmcSource(path, asf_file=tmp_path / "07.asf").load()
    assert motion.metadata["asf_file"] == str(tmp_path / "07.asf")
    with pytest.raises(FileNotFoundError, match="AMC file not found"):
        AsfAmcSource(tmp_path / "none.amc", asf_file=tmp_path / "07.asf").load()


def test_euler_order_applies_the_first_letter_first():
    angles = np.array([90.0, 0.0, 90.0])
    expected = axis_rotation("Z", np.array(90.0)) @ axis_rotation("X", np.array(90.0))
    np.testing.assert_allclose(euler_matrix(angles, "XYZ"), expected, atol=1e-12)
    reverse = axis_rotation("X", np.array(90.0)) @ axis_rotation("Z", np.array(90.0))
    np.testing.assert_allclose(euler_matrix(angles, "ZYX"), reverse, atol=1e-12)


def test_the_shipped_g1_profile_maps_the_cmu_names(tmp_path):
    from omniretarget_jax.robot import load_robot_config
    from omniretarget_jax.robot.model import body_names, load_robot_model

    names = set(AsfAmcSource(write_clip(tmp_path)).load().target_names)
    profile = load_robot_config(source="asf")
    assert set(profile.joint_mapping) <= names
    assert {profile.height_estimation["head"], *profile.height_estimation["feet"]} <= names
    assert set(profile.base_orientation.values()) <= names
    bodies = set(body_names(load_robot_model(profile.urdf_path)))
    assert set(profile.joint_mapping.values()) <= bodies


# -- bad input ----------------------------------------------------------------------------------


def expect_error(tmp_path, *fragments: str, asf: str | None = None, amc: str | None = None, file: str = "amc"):
    path = write_clip(tmp_path, asf=asf, amc=amc)
    with pytest.raises(ValueError) as info:
        AsfAmcSource(path).load()
    message = str(info.value)
    assert str(path if file == "amc" else tmp_path / "07.asf") in message, message
    for fragment in fragments:
        assert fragment in message, message


def test_bad_skeletons(tmp_path):
    good = asf_text()
    expect_error(tmp_path, "no :hierarchy", asf=good[: good.index(":hierarchy")], file="asf")
    expect_error(tmp_path, "angle must be deg or rad", asf=good.replace("angle deg", "angle grad"), file="asf")
    expect_error(tmp_path, "'lfemur' has no 'length'", asf=good.replace("length 16\n", "", 1), file="asf")
    expect_error(tmp_path, "unknown bone key 'lenght'", asf=good.replace("length 16", "lenght 16", 1), file="asf")
    expect_error(tmp_path, "translation and length dofs", asf=good.replace("dof rx\n", "dof tx\n", 1), file="asf")
    expect_error(tmp_path, "non-numeric", asf=good.replace("direction 0 -1 0", "direction 0 -1 x", 1), file="asf")
    expect_error(tmp_path, "'lfoot'", "no :bonedata block", asf=good.replace("name lfoot", "name lfot"), file="asf")
    unlinked = asf_text(hierarchy=[h for h in HIERARCHY if h != "rhumerus rradius"])
    expect_error(tmp_path, "not connected", "rradius", asf=unlinked, file="asf")
    line = good.splitlines().index("   order TX TY TZ RX RY RZ") + 1
    bad_order = good.replace("order TX TY TZ RX RY RZ", "order TX TY TQ")
    expect_error(tmp_path, f"line {line}:", ":root order", "TQ", asf=bad_order, file="asf")


def test_bad_motions(tmp_path):
    good = amc_text()
    expect_error(tmp_path, "frame 2: ltibia needs 1 numbers", amc=good.replace("ltibia 90", "ltibia 90 0"))
    lines = good.splitlines()
    last_head = max(i for i, line in enumerate(lines) if line.startswith("head "))
    without_head = "\n".join(lines[:last_head] + lines[last_head + 1 :]) + "\n"
    expect_error(tmp_path, "frame 3 lacks values for ['head']", amc=without_head)
    expect_error(tmp_path, "'tail'", "no such bone", amc=good + "tail 1 2 3\n")
    expect_error(tmp_path, "'lhipjoint' has no dofs", amc=good + "lhipjoint 1\n")
    expect_error(tmp_path, "non-finite", amc=good.replace("ltibia 90", "ltibia nan"))
    expect_error(tmp_path, "before the first frame", amc="root 0 0 0 0 0 0\n" + good)
    expect_error(tmp_path, ":RADIANS contradicts", amc=good.replace(":DEGREES", ":RADIANS"))
    expect_error(tmp_path, "at least 2", amc=amc_text(frames=FRAMES[:1]))
    expect_error(tmp_path, "no frames", amc=":FULLY-SPECIFIED\n")
