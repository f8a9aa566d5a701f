"""`omniretarget-jax eval`: quality reports, a dataset summary and plots of retargeted clips.

    omniretarget-jax eval RESULT.npz [--source-config SOURCE.yaml] [--terrain MESH] [--output DIR]
    omniretarget-jax eval FOLDER [--terrain MESH] [--output DIR]

One result: its report OUTPUT/<name>.json (with per-frame arrays) and plots
OUTPUT/<name>_{penetration,feet,joints}.png. The source (for foot sliding, contact
preservation, tracking error and the Laplacian energy) is the result's source clip given by a
source config, as for `retarget`; it is prepared again exactly as the retargeter did (scaled,
grounded, resampled). Without it the robot-only figures are computed and the others are null.

A folder (a `batch` output): every *_retargeted.npz under it; a clip whose quality sidecar
(the converter's report, computed with its source) exists is summarised from it, any other is
evaluated from its npz without the source (its report and plots written under OUTPUT).

Either way: OUTPUT/summary.json and OUTPUT/summary.md (per figure the mean, the worst and the
clips failing a threshold; the rejected clips and why), the table printed. Thresholds come from
the robot profile and are applied again to every report, sidecars included. Exit status 0 when
every clip was evaluated, 1 when any could not be read (each named on stderr), 2 on bad flags.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro


@dataclass
class EvalArgs:
    """Quality reports of retargeted clips, a dataset summary and plots."""

    result: Annotated[Path, tyro.conf.Positional]
    """A retargeted .npz (seed schema) or a folder of them (with their batch sidecars)."""
    source_config: Path | None = None
    """YAML source configuration of the result's source clip (as for `retarget`); one result only."""
    terrain: Path | None = None
    """Terrain mesh in the result's robot-sized world (default: flat ground z = 0)."""
    output: Path = Path("quality")
    """Folder for the reports, summary.json, summary.md and the plots."""
    robot_config: Path | None = None
    """Robot profile JSON (default: the shipped Unitree G1 profile): robot, limits, thresholds."""
    robot_model: Path | None = None
    """URDF or MJCF of the profile's robot to load instead of the profile's model file."""
    plots: bool = True
    """Write the PNG plots of every clip evaluated from its npz."""


def _terrain(path: Path | None, qpos, reach: float):
    """The Terrain of a mesh file over the clip's region (the base path grown by reach), or None."""
    if path is None:
        return None
    from ..scene import Terrain, load_terrain

    return Terrain.from_mesh(load_terrain(path), points=qpos[:, :3], margin=reach)


def _check_joints(path: Path, names: tuple[str, ...], retargeter) -> None:
    if tuple(names) != tuple(retargeter.joints.names):
        raise ValueError(
            f"{path}: key 'joint_names' {list(names)} does not match the robot profile's joints "
            f"{list(retargeter.joints.names)} (give the profile of the robot it was made for: --robot-config)"
        )


def eval_main(argv: list[str]) -> int:
    """Evaluate, write the reports, summary and plots; print the summary table."""
    args = tyro.cli(EvalArgs, args=argv, prog="omniretarget-jax eval")
    from .. import dataset
    from ..data_sources.config import load_source_config
    from ..export import SUFFIX, read_seed_npz, write_atomic_text
    from ..metrics import QualityReport, evaluator_from_profile, summarize, summary_table
    from ..metrics.plots import write_plots
    from ..retargeter import from_profile
    from ..robot.profile import load_robot_config
    from .retarget import target_names_for

    def fail(message: str, code: int) -> int:
        print(f"omniretarget-jax eval: error: {message}", file=sys.stderr)
        return code

    try:
        if not args.result.exists():
            raise FileNotFoundError(f"result not found: {args.result}")
        if args.result.is_dir() and args.source_config is not None:
            raise ValueError("--source-config names one clip's source; for a folder the batch sidecars hold the source figures")
        config = load_source_config(args.source_config) if args.source_config is not None else None
        profile_source = None if config is None else config.source
        profile = load_robot_config(args.robot_config, source=profile_source, robot_model=args.robot_model)
        motion = config.load() if config is not None else None
        names = {} if motion is None else {"source_target_names": target_names_for(profile, motion, profile_source)}
        retargeter = from_profile(profile, **names)
        evaluator = evaluator_from_profile(retargeter, profile)
    except (ValueError, FileNotFoundError, KeyError) as error:
        return fail(str(error), 2)

    def evaluate_npz(path: Path, name: str, prepared=None) -> QualityReport:
        """Evaluate one npz, write its report (and plots) under OUTPUT/<name>."""
        qpos, joint_names, framerate = read_seed_npz(path)
        _check_joints(path, joint_names, retargeter)
        terrain = _terrain(args.terrain, qpos, retargeter.robot_height)
        report = evaluator.evaluate_motion(qpos, framerate, prepared, terrain, clip=name)
        prefix = args.output / name
        write_atomic_text(prefix.with_name(prefix.name + ".json"), report.to_json())
        if args.plots:
            joints = retargeter.joints
            write_plots(report, qpos[:, 7:], joints.lower, joints.upper, joints.names, prefix)
        return report

    reports, errors = [], []
    if args.result.is_file():
        name = args.result.name.removesuffix(".npz")
        try:
            prepared = None
            if motion is not None:
                prepared = retargeter.prepare(motion)
                frames = prepared.problem.num_frames
                qpos, _, framerate = read_seed_npz(args.result)
                if frames != len(qpos) or abs(framerate - prepared.motion.framerate) > 1e-6:
                    raise ValueError(
                        f"{args.result}: {len(qpos)} frames at {framerate:g} frames/s, but its source "
                        f"{config.motion} prepares to {frames} frames at {prepared.motion.framerate:g} frames/s"
                    )
            reports.append(evaluate_npz(args.result, name, prepared))
        except (ValueError, FileNotFoundError, KeyError) as error:
            return fail(str(error), 1)
    else:
        for path in sorted(args.result.rglob("*" + SUFFIX)):
            relative = path.relative_to(args.result)
            sidecar = dataset.sidecar_path(path)
            try:
                if sidecar.is_file():
                    try:
                        data = json.loads(sidecar.read_text())
                    except json.JSONDecodeError as error:
                        raise ValueError(f"{sidecar}: invalid JSON: {error}") from None
                    reports.append(QualityReport.from_dict(data, where=str(sidecar)))
                else:
                    reports.append(evaluate_npz(path, str(relative.with_name(relative.name.removesuffix(".npz")))))
            except (ValueError, FileNotFoundError, KeyError) as error:
                errors.append(str(error))
                print(f"omniretarget-jax eval: error: {error}", file=sys.stderr)
        if not reports and not errors:
            return fail(f"no *{SUFFIX} files under {args.result}", 1)

    thresholds = evaluator.thresholds
    reports = [dataclasses.replace(r, rejected=tuple(thresholds.reasons(r.figures))) for r in reports]
    summary = summarize(reports)
    summary["unreadable"] = errors
    table = summary_table(summary)
    write_atomic_text(args.output / "summary.json", json.dumps(summary, indent=2) + "\n")
    write_atomic_text(args.output / "summary.md", table)
    print(table, end="")
    print(f"wrote: {args.output / 'summary.json'}, {args.output / 'summary.md'}")
    return 1 if errors else 0
