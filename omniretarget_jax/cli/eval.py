"""`omniretarget-jax eval`: quality reports, a dataset summary and plots of retargeted clips.

    omniretarget-jax eval RESULT.npz [--source-config SOURCE.yaml] [--terrain MESH] [--output DIR]
    omniretarget-jax eval FOLDER [--terrain MESH] [--output DIR]

One result: its report OUTPUT/<name>.json (with per-frame arrays) and plots
OUTPUT/<name>_{penetration,feet,joints}.png. The source (for foot sliding, contact
preservation, tracking error and the Laplacian energy) is prepared again exactly as the
retargeter did, from the result's preparation record (preparation_record.py, written by
`retarget` and `batch`): source config, terrain and its scaling, robot profile and contact
flags; the record's scale, ground offset and frame count are checked. A result without a record
takes its source from --source-config, prepared as `retarget --source-config` without other
flags does (the config's terrain, unscaled), with a note on stderr. Without either the
robot-only figures are computed and the others are null.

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

from ..robot.profile import robot_config_help


@dataclass
class EvalArgs:
    """Quality reports of retargeted clips, a dataset summary and plots."""

    result: Annotated[Path, tyro.conf.Positional]
    """A retargeted .npz (seed schema) or a folder of them (with their batch sidecars)."""
    source_config: Path | None = None
    """YAML source configuration of the result's source clip (as for `retarget`), for a result
    without a preparation record; with one it must name the record's source. One result only."""
    terrain: Path | None = None
    """Terrain mesh in the result's robot-sized world for a result evaluated without its source
    (default: flat ground z = 0); with the source, its preparation's terrain is used."""
    output: Path = Path("quality")
    """Folder for the reports, summary.json, summary.md and the plots."""
    robot_config: Annotated[
        Path | None, tyro.conf.arg(help=robot_config_help("the preparation record's, else the shipped Unitree G1 profile"))
    ] = None
    robot_model: Path | None = None
    """URDF or MJCF of the profile's robot to load instead of the profile's model file (default:
    the preparation record's)."""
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


@dataclass(frozen=True)
class SourcePlan:
    """How to prepare one result's source again: the source config, whether the terrain was
    scaled, the robot files and contact flags, and the record to check against (None: no record)."""

    source: object  # SourceConfig
    terrain_scaling: bool
    robot_config: Path | None
    robot_model: Path | None
    penetration_resolver: str | None
    replace_cylinders_with_capsules: bool
    record: object = None  # PreparationRecord
    record_file: Path | None = None


def source_plan(args: EvalArgs) -> SourcePlan | None:
    """The SourcePlan of one result: from its preparation record, else --source-config (a note
    on stderr says what is assumed), else None. ValueError when --source-config names another
    source than the record."""
    from ..data_sources.config import load_source_config
    from ..export import output_stem
    from ..preparation_record import read_record, record_path

    config = load_source_config(args.source_config) if args.source_config is not None else None
    record_file = record_path(output_stem(args.result))
    if record_file.is_file():
        record = read_record(record_file)
        if config is not None:
            recorded, given = record.source.to_dict(), config.to_dict()
            for key in sorted(set(recorded) | set(given)):
                if key not in ("framerate", "terrain") and recorded.get(key) != given.get(key):
                    raise ValueError(
                        f"--source-config {args.source_config}: key {key!r} is {given.get(key)!r}, but the "
                        f"result's preparation record {record_file} says {recorded.get(key)!r}"
                    )
        return SourcePlan(
            record.source, record.terrain_scaling, args.robot_config or record.robot_config,
            args.robot_model or record.robot_model, record.penetration_resolver,
            record.replace_cylinders_with_capsules, record, record_file,
        )
    if config is None:
        return None
    print(
        f"omniretarget-jax eval: note: no preparation record {record_file}; the source is prepared as "
        f"`retarget --source-config {args.source_config}` without other flags does (its terrain, unscaled)",
        file=sys.stderr,
    )
    return SourcePlan(config, False, args.robot_config, args.robot_model, None, False)


def eval_main(argv: list[str]) -> int:
    """Evaluate, write the reports, summary and plots; print the summary table."""
    args = tyro.cli(EvalArgs, args=argv, prog="omniretarget-jax eval")
    from ..solve.programs import enable_compilation_cache

    enable_compilation_cache()
    from .. import dataset
    from ..export import SUFFIX, read_seed_npz, write_atomic_text
    from ..metrics import QualityReport, evaluator_from_profile, summarize, summary_table
    from ..metrics.plots import write_plots
    from ..retargeter import from_profile
    from ..robot.profile import load_robot_config
    from .retarget import with_contact_flags, with_source_entry
    from ..data_sources.entries import config_entry, target_names_for

    def fail(message: str, code: int) -> int:
        print(f"omniretarget-jax eval: error: {message}", file=sys.stderr)
        return code

    try:
        if not args.result.exists():
            raise FileNotFoundError(f"result not found: {args.result}")
        if args.result.is_dir() and args.source_config is not None:
            raise ValueError("--source-config names one clip's source; for a folder the batch sidecars hold the source figures")
        plan = source_plan(args) if args.result.is_file() else None
        if plan is not None and args.terrain is not None:
            raise ValueError("--terrain is for a result evaluated without its source; with the source its preparation's terrain is used")
        motion, overrides, entry = None, {}, None
        robot_config, robot_model = args.robot_config, args.robot_model
        if plan is not None:
            robot_config, robot_model = plan.robot_config, plan.robot_model
            entry = config_entry(robot_config, plan.source)
        profile = load_robot_config(robot_config, source=entry, robot_model=robot_model)
        if plan is not None:
            profile = with_contact_flags(profile, plan.penetration_resolver, plan.replace_cylinders_with_capsules)
            motion = plan.source.load()
            profile = with_source_entry(profile, plan.source, motion)
            terrain = None if plan.source.terrain is None else str(plan.source.terrain)
            names = target_names_for(profile.joint_mapping, profile.source_target_names, motion, entry)
            overrides = {"source_target_names": names, "terrain_mesh_path": terrain}
        retargeter = from_profile(profile, **overrides)
        evaluator = evaluator_from_profile(retargeter, profile)
    except (ValueError, FileNotFoundError, KeyError) as error:
        return fail(str(error), 2)

    def evaluate_npz(path: Path, name: str, prepared=None) -> QualityReport:
        """Evaluate one npz, write its report (and plots) under OUTPUT/<name>; with its
        prepared source, on the terrain that was solved against."""
        qpos, joint_names, framerate = read_seed_npz(path)
        _check_joints(path, joint_names, retargeter)
        if prepared is not None:
            terrain = retargeter.solved_terrain(prepared)
        else:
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
            if plan is not None:
                prepared = retargeter.prepare(motion, enable_terrain_scaling=plan.terrain_scaling)
                if plan.record is not None:
                    plan.record.check(prepared, str(plan.record_file))
                frames = prepared.problem.num_frames
                qpos, _, framerate = read_seed_npz(args.result)
                if frames != len(qpos) or abs(framerate - prepared.motion.framerate) > 1e-6:
                    raise ValueError(
                        f"{args.result}: {len(qpos)} frames at {framerate:g} frames/s, but its source "
                        f"{plan.source.motion} prepares to {frames} frames at {prepared.motion.framerate:g} frames/s"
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
