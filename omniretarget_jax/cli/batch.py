"""`omniretarget-jax batch`: convert a folder of clips, resumably, in shards for clusters."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

import tyro

from ..cores import WORKER_CORES, fork_server, usable_cores
from ..robot.profile import RobotProfile, robot_config_help
from ..settings import ResolverName
from .retarget import (
    OutputFormat,
    check_output_flags,
    source_options,
    warn_deprecated,
    with_contact_flags,
    with_source_entry,
)
from .sources import choose_source, config_entry, target_names_for


@dataclass
class BatchArgs:
    """Retarget every clip under --input into --output, keeping the folder structure."""

    input: Path
    """Folder of source clips (searched recursively with --glob)."""
    output: Path
    """Output folder: per clip <clip>_retargeted + each format's ending (.npz,
    _beyondmimic.npz, .csv) and the sidecar <clip>_retargeted.json; failures.jsonl."""
    format: tuple[OutputFormat, ...] = ("seed",)
    """Output formats, one or several: seed, beyondmimic, csv (a clip counts as done only when
    the file of every selected format is there and whole)."""
    beyondmimic_fps: int = 50
    """Frame rate of the beyondmimic npz (resampled)."""
    csv_fps: float = 30.0
    """Frame rate of the csv (resampled)."""
    robot_config: Annotated[Path | None, tyro.conf.arg(help=robot_config_help())] = None
    robot_model: Path | None = None
    """URDF or MJCF of the profile's robot to load instead of the profile's model file (the
    profile's mapping and settings are kept; bodies it names must exist in this file)."""
    glob: str | None = None
    """Clip file pattern under --input (an error when it matches no clip). Default: the source
    type's first file ending, **/*.npy for smplx and joint_positions, **/*.bvh for bvh, **/*.amc
    for asf."""
    source_config: Path | None = None
    """YAML source configuration of every clip, as for `retarget` but without the `motion` key:
    adapter type, adapter options, the profile source entry for the joint mapping, framerate,
    terrain (templates in configs/)."""
    source_type: str | None = None
    """Without --source-config: the source adapter of every clip (default: the --source entry's
    type, else smplx; see omniretarget_jax.data_sources)."""
    source: str | None = None
    """Without --source-config: the robot-profile source entry for the joint mapping, or an
    adapter type (default: the profile's entry of --source-type)."""
    framerate: float | None = None
    """Frame rate of every source clip, overriding what the files or the source config say."""
    source_options: str | None = None
    """Deprecated, use --source-config (adapter option keys): adapter options as a JSON object."""
    num_shards: int = 1
    """Split the sorted clip list into this many shards..."""
    shard_index: int = 0
    """...and convert this one (a Slurm array task gives its SLURM_ARRAY_TASK_ID)."""
    job_list: Path | None = None
    """A file naming the clips to convert, one per line, instead of --glob."""
    workers: int | None = None
    """Host preparation processes (default: one per core but one; none on the CPU backend with
    two cores or fewer, where this process prepares the clips while XLA solves)."""
    max_batch: int | None = None
    """Clips per device call (default: 32 on CPU, 1,024 on accelerators)."""
    terrain: Path | None = None
    """One terrain mesh for every clip (.obj, .stl, .ply, .gltf, .glb), overriding the source
    config's `terrain`. Default: flat ground."""
    scale_terrain: bool = False
    """Scale the terrain with each clip (its source-to-robot scale, about the origin)."""
    penetration_resolver: ResolverName | None = None
    """Contact handling, overriding the profile's retargeting.penetration_resolver (the shipped
    profiles: hard_constraint)."""
    replace_cylinders_with_capsules: bool = False
    """Swap the robot's cylinder collision geoms for capsules before its sphere model is built."""


@dataclass(frozen=True)
class ClipSource:
    """One clip of a batch (a job of run_batch): loaded by its source config, its targets named
    as target_names_for names them, which must be the batch's names (those of its first clip,
    the retargeter's source_target_names, to which the source config's joint_mapping,
    height_estimation and base_orientation were fitted). joint_mapping, source_target_names:
    the batch profile's (they name the targets); entry: the profile source entry."""

    config: object  # SourceConfig
    joint_mapping: dict[str, str]
    source_target_names: tuple[str, ...] | None
    entry: str | None
    names: tuple[str, ...]

    def load(self):
        motion = self.config.load()
        names = target_names_for(self.joint_mapping, self.source_target_names, motion, self.entry)
        if names != self.names:
            raise ValueError(
                f"{motion.source}: its targets {list(names)} are not those of the batch's first clip "
                f"{list(self.names)}; convert clips of another skeleton in a batch of their own"
            )
        return dataclasses.replace(motion, target_names=names)


@dataclass
class ClipWriter:
    """The converter's finishing step, run in the batch workers: writes clip `index`'s outputs
    in every selected format, its preparation record (when sources, one SourceConfig per clip,
    are given; record_settings: PreparationRecord.of's settings) and its quality-report
    sidecar, returns {"frames", "accepted", "report_s"}. The sidecar is made from the figures
    the device computed with the solve (result.quality_figures, turned into a report by
    quality, a metrics.labels.QualityLabels) where the clip has them and they cover it
    (metrics.labels.covers), else by the host Evaluator.

    Picklable without its retargeter and Evaluator: setup(robot) takes the lead's RobotSetup
    (robot_setup.py: its model, joints, mapping, feet and terrain grid) when given, else builds
    a retargeter from the profile (a RobotProfile) and terrain path; the host
    Evaluator is built from it once per process, by the first clip that needs it (none while
    the device's figures cover every clip). The report is scored on the terrain each clip was
    solved against.
    """

    output: Path
    clips: list[Path]
    profile: RobotProfile
    terrain: str | None = None
    formats: tuple[str, ...] = ("seed",)
    beyondmimic_fps: int = 50
    csv_fps: float = 30.0
    retargeter: object = None
    evaluator: object = None
    robot: object = None  # robot_setup.RobotSetup, given to setup()
    quality: object = None  # metrics.labels.QualityLabels: sidecars from the device's figures
    sources: list | None = None
    record_settings: dict = field(default_factory=dict)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "retargeter": None, "evaluator": None, "robot": None}

    def setup(self, robot=None) -> None:
        if self.robot is not None or self.retargeter is not None:
            return
        if robot is not None:
            self.robot = robot
        else:
            from ..retargeter import from_profile

            self.retargeter = from_profile(self.profile, terrain_mesh_path=self.terrain)

    def host_evaluator(self):
        """The host Evaluator of the robot set up (built on first use)."""
        if self.evaluator is None:
            from ..metrics import evaluator_from_profile

            if self.robot is not None:
                self.evaluator = evaluator_from_profile(self.robot, self.profile, feet=self.robot.feet)
            else:
                self.evaluator = evaluator_from_profile(self.retargeter, self.profile)
        return self.evaluator

    def solved_terrain(self, prepared):
        """The terrain a clip was solved against (RobotSetup.solved_terrain)."""
        return (self.robot or self.retargeter.setup()).solved_terrain(prepared)

    def __call__(self, index: int, result) -> dict:
        from .. import dataset
        from ..export import write_atomic_text, write_outputs
        from ..preparation_record import PreparationRecord, record_path

        clip = self.clips[index]
        stem = dataset.output_stem(self.output, clip)
        robot = self.robot or self.retargeter
        model = robot.model if "beyondmimic" in self.formats else None  # a worker's loads on first use
        write_outputs(
            stem, self.formats, model, result.qpos, result.framerate,
            beyondmimic_fps=self.beyondmimic_fps, csv_fps=self.csv_fps, joint_names=robot.joints.names,
        )
        if self.sources is not None:
            record = PreparationRecord.of(result.prepared, self.sources[index], **self.record_settings)
            write_atomic_text(record_path(stem), record.to_json())
        from ..metrics.labels import covers

        started = time.perf_counter()
        if self.quality is not None and result.quality_figures is not None and covers(result.prepared):
            report = self.quality.report(result.quality_figures, str(clip), result.framerate, result.scale)
        else:
            report = self.host_evaluator().evaluate(result, self.solved_terrain(result.prepared), clip=str(clip))
        report_s = time.perf_counter() - started
        write_atomic_text(dataset.sidecar_path(stem), report.to_json(per_frame=False))
        return {"frames": len(result.qpos), "accepted": report.accepted, "report_s": report_s}


class Progress:
    """A one-line progress report on stderr: clips done (and failed), frames/s and the time
    left, estimated from the clips converted so far (none before the first)."""

    def __init__(self, total: int):
        self.total, self.done, self.failed, self.frames = total, 0, 0, 0
        self.started = time.perf_counter()
        self.last_print = 0.0
        self.interactive = sys.stderr.isatty()

    def update(self, frames: int, failed: bool = False) -> None:
        """One clip done: converted with `frames` frames, or failed."""
        self.done += 1
        self.failed += failed
        self.frames += frames
        now = time.perf_counter()
        if self.done < self.total and now - self.last_print < (0.2 if self.interactive else 10.0):
            return
        self.last_print = now
        line = f"[{self.done}/{self.total} clips" + (f", {self.failed} failed]" if self.failed else "]")
        converted = self.done - self.failed
        if converted:
            elapsed = now - self.started
            eta = elapsed / converted * (self.total - self.done)
            line += f" {self.frames / max(elapsed, 1e-9):,.0f} frames/s, ETA {eta:,.0f} s"
        print(("\r" + line) if self.interactive else line, end="" if self.interactive else "\n", file=sys.stderr)
        if self.interactive and self.done == self.total:
            print(file=sys.stderr)

    def note(self, message: str) -> None:
        """A message on its own line, not inside the progress line."""
        print(("\n" if self.interactive and self.done else "") + message, file=sys.stderr)


def batch_source(args: BatchArgs):
    """(SourceConfig of every clip, without a motion; profile source entry name or None) from
    --source-config, or else --source-type, --source and the deprecated --source-options; with
    --framerate and --terrain folded in. ValueError naming the flag for bad or clashing flags."""
    from ..data_sources.config import SourceConfig, load_source_config

    if args.source_config is not None:
        given = [flag for flag, value in (("--source-type", args.source_type), ("--source", args.source),
                                          ("--source-options", args.source_options)) if value is not None]
        if given:
            raise ValueError(f"--source-config cannot be combined with {', '.join(given)} (the config's keys say that)")
        config = load_source_config(args.source_config, batch=True)
        entry = config_entry(args.robot_config, config)
    else:
        if args.source_options is not None:
            warn_deprecated("--source-options", "--source-config FILE.yaml (the adapter option keys)", "batch")
        options = source_options(args.source_options)
        default_type = None if args.source is not None else "smplx"
        source_type, entry = choose_source(args.robot_config, args.source, args.source_type or default_type)
        config = SourceConfig(type=source_type, motion=None, options=options, source=entry)
    if args.framerate is not None:
        if not args.framerate > 0:
            raise ValueError(f"--framerate must be > 0, got {args.framerate}")
        config = dataclasses.replace(config, framerate=args.framerate)
    return dataclasses.replace(config, terrain=args.terrain or config.terrain), entry


def first_motion(configs: list):
    """The clip of the first config that loads (None when none does: each will fail on its own,
    with its reason). The batch's profile and target names follow it."""
    for config in configs:
        try:
            return config.load()
        except Exception:  # noqa: BLE001 - that clip fails in the run, with its reason
            continue
    return None


def default_glob(source_type: str) -> str:
    """The clip pattern of a source type: **/*<its first file ending> (data_sources.registry.
    FILE_FORMATS: .npy for smplx and joint_positions, .bvh, .amc, .p for omomo)."""
    from ..data_sources.registry import FILE_FORMATS

    return f"**/*{FILE_FORMATS[source_type][0][0]}"


def batch_main(argv: list[str]) -> int:
    """Convert the clips; exit 0 when every clip converted, 1 when any failed, 2 on bad flags.

    Where the run will have worker processes (--workers above 1, or by default at least
    cores.WORKER_CORES cores: batch.default_workers), their fork server (cores.fork_server)
    starts first, before this process imports JAX, and then the workers themselves
    (workers.HostWorkers, waiting for their set-up), so that their imports and start overlap the
    lead's own imports and set-up (profile, robot, programs)."""
    args = tyro.cli(BatchArgs, args=argv, prog="omniretarget-jax batch")
    with_workers = args.workers > 1 if args.workers is not None else usable_cores() >= WORKER_CORES
    with fork_server([__name__]) if with_workers else contextlib.nullcontext():
        from ..batch import host_worker_count
        from ..workers import HostWorkers
        from ..solve.programs import enable_compilation_cache

        count = args.workers if args.workers is not None else host_worker_count()
        with HostWorkers(count, [__name__]) if with_workers else contextlib.nullcontext() as host_workers:
            enable_compilation_cache()
            return convert(args, host_workers)


def convert(args: BatchArgs, host_workers=None) -> int:
    """batch_main's run over parsed flags, in host_workers (workers.HostWorkers, started and not
    yet set up) where given: their preparer is written as soon as the retargeter exists, before
    the solver program starts loading, so that they prepare while the lead sets up the rest."""
    from .. import dataset
    from ..batch import run_batch, warm_up_batch, worker_preparer
    from ..files import remove_stale_temporaries
    from ..metrics import evaluator_from_profile
    from ..metrics.device import device_quality
    from ..retargeter import from_profile
    from ..robot.profile import load_robot_config

    try:
        check_output_flags(args.beyondmimic_fps, args.csv_fps)
        template, entry = batch_source(args)
        if args.job_list:
            clips = dataset.read_job_list(args.job_list, args.input)
        else:
            pattern = args.glob or default_glob(template.type)
            clips = dataset.find_clips(args.input, pattern)
            if not clips:
                raise ValueError(f"--glob {pattern!r} matches no clip under {args.input}")
        if clips:  # the adapter's options, checked once (constructing an adapter reads no file)
            template.with_motion(args.input / clips[0]).data_source()
        clips = dataset.shard(clips, args.num_shards, args.shard_index)
        if args.scale_terrain and template.terrain is None:
            raise ValueError("--scale-terrain needs --terrain (or the source config's terrain)")
        profile = with_contact_flags(
            load_robot_config(args.robot_config, source=entry, robot_model=args.robot_model),
            args.penetration_resolver,
            args.replace_cylinders_with_capsules,
        )
        todo = [c for c in clips if not dataset.is_complete(dataset.output_stem(args.output, c), args.format)]
        sources = [template.with_motion(args.input / clip) for clip in todo]
        motion = first_motion(sources)
        names = profile.source_target_names
        if motion is not None:
            profile = with_source_entry(profile, template, motion)
            names = target_names_for(profile.joint_mapping, profile.source_target_names, motion, entry)
        terrain = None if template.terrain is None else str(template.terrain)
        retargeter = from_profile(profile, source_target_names=names, terrain_mesh_path=terrain)
        if host_workers is not None and todo:  # the workers prepare while the rest is set up
            host_workers.set_preparer(worker_preparer(retargeter, args.scale_terrain))
        if motion is not None:  # the solver program builds meanwhile too
            warm_up_batch(retargeter, motion, len(todo), args.max_batch)
        evaluator = evaluator_from_profile(retargeter, profile)
        try:
            quality = device_quality(retargeter, evaluator)
        except ValueError:  # settings the device figures do not cover (xyz_nudge): the host reports
            quality = None
    except (ValueError, FileNotFoundError) as error:
        print(f"omniretarget-jax batch: error: {error}", file=sys.stderr)
        return 2

    # One failures file per shard, rewritten by each run: it lists this run's failures.
    name = "failures.jsonl" if args.num_shards == 1 else f"failures_shard{args.shard_index}of{args.num_shards}.jsonl"
    failures_path = args.output / name
    failures_path.unlink(missing_ok=True)
    if args.output.is_dir():
        stale = remove_stale_temporaries(args.output)
        if stale:
            print(f"removed {stale} temporary files of an interrupted run")
    skipped = len(clips) - len(todo)
    print(f"{len(clips)} clips in shard {args.shard_index}/{args.num_shards}: {skipped} already done, {len(todo)} to convert")
    jobs = [
        ClipSource(config, profile.joint_mapping, profile.source_target_names, entry, tuple(retargeter.source_target_names))
        for config in sources
    ]
    settings = {
        "terrain_scaling": args.scale_terrain,
        "robot_config": args.robot_config,
        "robot_model": args.robot_model,
        "penetration_resolver": args.penetration_resolver,
        "replace_cylinders_with_capsules": args.replace_cylinders_with_capsules,
    }
    writer = ClipWriter(
        args.output, todo, profile, terrain, args.format, args.beyondmimic_fps, args.csv_fps,
        retargeter, evaluator, quality=None if quality is None else quality.labels, sources=sources,
        record_settings=settings,
    )
    progress = Progress(len(jobs))
    started = time.perf_counter()
    frames, rejected, evaluating, failed = 0, 0, 0.0, 0

    def fail(clip: Path, error: BaseException) -> None:
        nonlocal failed
        dataset.append_failure(failures_path, str(clip), error)
        progress.note(f"failed: {clip}: {type(error).__name__}: {error}")
        failed += 1
        progress.update(0, failed=True)

    items = run_batch(
        retargeter,
        jobs,
        workers=args.workers,
        host_workers=host_workers,
        max_batch=args.max_batch,
        enable_terrain_scaling=args.scale_terrain,
        finish=writer,
        quality=quality,
    )
    for item in items:
        clip = writer.clips[item.index]
        if item.error is not None:
            fail(clip, item.error)
            continue
        frames += item.finished["frames"]
        rejected += not item.finished["accepted"]
        evaluating += item.finished["report_s"]
        progress.update(item.finished["frames"])
    elapsed = time.perf_counter() - started
    converted = len(todo) - failed
    print(
        f"done: {converted} clips converted, {skipped} skipped, {failed} failed; "
        f"{frames} frames in {elapsed:.1f} s ({frames / max(elapsed, 1e-9):,.0f} frames/s)"
    )
    if converted:
        print(
            f"quality: {rejected} of {converted} clips fail the profile's quality thresholds "
            f"(reports: {evaluating / converted * 1e3:.0f} ms per clip; "
            f"summary: omniretarget-jax eval {args.output})"
        )
    if failed:
        print(f"failures: {failures_path}")
    return 1 if failed else 0
