"""`omniretarget-jax retarget`: one clip in, one seed-schema .npz out."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro



def seconds_since_process_start() -> float:
    """Wall seconds since this process started (Linux /proc; else since this module loaded)."""
    try:
        ticks = int(open("/proc/self/stat").read().rsplit(")", 1)[1].split()[19])
        return time.clock_gettime(time.CLOCK_BOOTTIME) - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, AttributeError):
        return time.perf_counter() - _LOADED


_LOADED = time.perf_counter()


@dataclass
class RetargetArgs:
    """Retarget one clip onto a robot on flat ground."""

    robot_config: Path | None = None
    """Robot profile JSON (default: the shipped Unitree G1 profile)."""
    motion: Path | None = None
    """Source clip: a (T, J, 3) .npy in SMPL-X 22-joint order. Default: the built-in demo clip."""
    output: Path | None = None
    """Output .npz (renamed to end in _retargeted.npz). Default: <motion name>_retargeted.npz."""
    framerate: float | None = None
    """Frame rate of the source clip, when the file does not say (default 30)."""


def retarget_main(argv: list[str]) -> int:
    """Parse the flags, retarget, write the .npz and print a summary."""
    args = tyro.cli(RetargetArgs, args=argv, prog="omniretarget-jax retarget")
    from .. import demo
    from ..export import write_seed_npz
    from ..retargeter import from_profile
    from ..robot.profile import load_robot_config

    try:
        profile = load_robot_config(args.robot_config)
        retargeter = from_profile(profile)
        if args.motion is None:
            motion, name = demo.demo_motion(), "demo"
        else:
            motion, name = args.motion, args.motion.stem
        output = args.output or Path(f"{name}_retargeted.npz")
        result = retargeter.retarget(motion, framerate=args.framerate)
        path = write_seed_npz(output, result.qpos, result.joint_names, result.framerate)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"omniretarget-jax retarget: error: {error}", file=sys.stderr)
        return 1
    frames = len(result.qpos)
    print(f"robot: {profile['name']} ({retargeter.get_robot_dof()} joints)")
    print(f"source-to-robot scale: {result.scale:.4f}")
    print(f"frames: {frames} at {result.framerate:g} frames/s")
    timings = result.timings
    ready = seconds_since_process_start() - (time.perf_counter() - timings["solve_started"])
    print(f"ready to solve after: {ready:.2f} s (process start-up, preparation, compilation)")
    print(f"solve: {timings['solve']:.2f} s ({frames / timings['solve']:.0f} frames/s)")
    print(f"wrote: {path}")
    return 0
