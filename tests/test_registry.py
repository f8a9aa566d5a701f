"""The source registry: every registered adapter loads a small file of its format, written here.

A new adapter adds a sample writer to WRITERS; the sweep fails for a registered name without one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omniretarget_jax.data_sources import DataSource, create_data_source, register, registered_sources
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.motion import MotionData
from omomo_synthetic import write_omomo


def write_smplx(folder: Path) -> tuple[Path, dict]:
    """SMPL-X joint positions: a (T, 22, 3) .npy."""
    path = folder / "smplx_joints.npy"
    np.save(path, demo_motion(duration=0.5).positions)
    return path, {}


def write_joint_positions(folder: Path) -> tuple[Path, dict]:
    """Named joint positions: a .npz with positions, joint_names and fps."""
    motion = demo_motion(duration=0.5)
    path = folder / "named.npz"
    np.savez(path, positions=motion.positions, joint_names=np.array(motion.target_names), fps=30.0)
    return path, {}


def write_bvh(folder: Path) -> tuple[Path, dict]:
    """BVH: a root with position and rotation channels, one child with an End Site, 3 frames."""
    path = folder / "tiny.bvh"
    path.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition"
        " Zrotation Xrotation Yrotation\n JOINT Head\n {\n  OFFSET 0 60 0\n  CHANNELS 3 Zrotation"
        " Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\nMOTION\nFrames: 3\n"
        "Frame Time: 0.04\n0 100 0 0 0 0 0 0 0\n1 100 0 5 0 0 0 0 0\n2 100 0 10 0 0 0 0 0\n"
    )
    return path, {}


def write_asf(folder: Path) -> tuple[Path, dict]:
    """ASF/AMC: a root and one bone with a dof, CMU naming (07.asf beside 07_01.amc), 3 frames."""
    (folder / "07.asf").write_text(
        ":units\n  length 0.45\n  angle deg\n:root\n  order TX TY TZ RX RY RZ\n  axis XYZ\n"
        "  position 0 0 0\n  orientation 0 0 0\n:bonedata\n  begin\n    id 1\n    name lowerback\n"
        "    direction 0 1 0\n    length 10\n    axis 0 0 0 XYZ\n    dof rx ry rz\n  end\n"
        ":hierarchy\n  begin\n    root lowerback\n  end\n"
    )
    path = folder / "07_01.amc"
    path.write_text(
        ":FULLY-SPECIFIED\n:DEGREES\n" + "".join(
            f"{i}\nroot 0 {36 + i} 0 0 0 0\nlowerback {5 * i} 0 0\n" for i in (1, 2, 3)
        )
    )
    return path, {}


def write_omomo_sample(folder: Path) -> tuple[Path, dict]:
    """OMOMO: a joblib dump of one sequence dict, its box mesh and a synthetic SMPL-X model."""
    path, models = write_omomo(folder, num_frames=4)
    return path, {"model_directory": str(models)}


WRITERS = {
    "omomo": write_omomo_sample,
    "smplx": write_smplx,
    "joint_positions": write_joint_positions,
    "bvh": write_bvh,
    "asf": write_asf,
}


def test_every_registered_adapter_has_a_sample_writer():
    missing = sorted(set(registered_sources()) - set(WRITERS))
    assert not missing, f"registered sources without a sample writer in {__file__}: {missing}"


@pytest.mark.parametrize("name", registered_sources())
def test_registered_adapter_loads_its_sample(name, tmp_path):
    if name not in WRITERS:
        pytest.fail(f"no sample writer for registered source {name!r}: add one to WRITERS in {__file__}")
    path, options = WRITERS[name](tmp_path)
    source = create_data_source(name, path, options)
    assert isinstance(source, DataSource)
    motion = source.load()
    assert isinstance(motion, MotionData)
    assert motion.num_frames >= 2 and motion.num_targets >= 1
    assert np.isfinite(motion.positions).all() and motion.framerate > 0
    assert len(set(motion.target_names)) == motion.num_targets
    assert motion.source_path == str(path)
    with pytest.raises(ValueError, match="no_such_option"):
        create_data_source(name, path, {"no_such_option": 1})


def test_the_shipped_adapters_are_registered():
    assert {"smplx", "joint_positions", "bvh", "omomo", "asf"} <= set(registered_sources())


def test_unknown_type_lists_the_known_ones():
    with pytest.raises(ValueError) as info:
        create_data_source("c3d_maybe", "clip.c3d", {})
    message = str(info.value)
    assert "'c3d_maybe'" in message
    for name in registered_sources():
        assert name in message


def test_a_name_cannot_be_registered_twice():
    adapter = type(create_data_source("bvh", "x.bvh"))
    assert register("bvh")(adapter) is adapter  # the same class again is harmless

    class Other(DataSource):
        def load(self) -> MotionData:  # pragma: no cover
            raise NotImplementedError

    with pytest.raises(ValueError, match="already registered"):
        register("bvh")(Other)
