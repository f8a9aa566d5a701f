"""The small test humanoid of humanoid_urdf.py (11 revolute joints, 15 mapped bodies, 91
collision spheres) with the profile make-profile writes for it, for solver unit tests: a
compiled solver of it costs about half a G1 one (measured: 24 s against 49 s to trace and
compile the 64-frame solver with hard constraints, on a loaded 2-core machine).

conftest.py builds it once per session (fixtures small_profile, small_retargeter,
small_unconstrained).
"""

from __future__ import annotations

import json
from pathlib import Path

from humanoid_urdf import write_humanoid_urdf

from omniretarget_jax.robot import RobotProfile, load_robot_config
from omniretarget_jax.robot.make_profile import make_profile


def small_profile(directory: Path) -> RobotProfile:
    """Write the humanoid and its generated profile "mini" (every shipped setting, hard
    constraints) into directory; return its RobotProfile (the SMPL-X source entry)."""
    directory = Path(directory)
    profile, _ = make_profile(write_humanoid_urdf(directory / "robot"), name="mini")
    path = directory / "mini.json"
    path.write_text(json.dumps(profile))
    return load_robot_config(path)
