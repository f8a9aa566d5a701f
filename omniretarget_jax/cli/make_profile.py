"""`omniretarget-jax make-profile ROBOT.urdf|.xml`: write a robot profile for a new humanoid."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass
class MakeProfileArgs:
    """Write a robot profile (JSON) for a humanoid URDF or MJCF: chains, mapping, offsets."""

    robot: tyro.conf.Positional[Path]
    """The robot's URDF or MJCF file."""
    output: Path | None = None
    """Profile to write (default: <robot file stem>.json in the current folder)."""
    name: str | None = None
    """Robot name in the profile (default: the robot file's stem)."""
    legs_only: bool = False
    """Accept a biped without arms and write a lower-body profile instead of refusing it."""


def make_profile_main(argv: list[str]) -> int:
    """Write the profile and print what was mapped; exit 1 for a robot that is not a biped
    humanoid or cannot be read."""
    args = tyro.cli(MakeProfileArgs, args=argv, prog="omniretarget-jax make-profile")
    from .. import write_profile

    output = args.output or Path(f"{args.robot.stem}.json")
    try:
        report = write_profile(args.robot, output, name=args.name, legs_only=args.legs_only)
    except (ValueError, FileNotFoundError) as error:
        print(f"omniretarget-jax make-profile: error: {error}", file=sys.stderr)
        return 1
    print("\n".join(report))
    print(f"wrote: {output}")
    return 0
