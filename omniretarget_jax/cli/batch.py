"""`omniretarget-jax batch`: convert a folder of clips, resumably, in shards for clusters."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from ..conversion import ClipSource, ClipWriter
from ..cores import WORKER_CORES, fork_server, usable_cores
from ..data_sources.entries import choose_source, config_entry, target_names_for
from ..robot.profile import robot_config_help
from ..settings import ResolverName
from .retarget import (
    OutputFormat,
    check_output_flags,
    source_options,
    warn_deprecated,
    with_contact_flags,
    with_source_entry,
)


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
    with fork_server([ClipWriter.__module__]) if with_workers else contextlib.nullcontext():
        from ..batch import host_worker_count
        from ..workers import HostWorkers
        from ..solve.programs import enable_compilation_cache

        count = args.workers if args.workers is not None else host_worker_count()
        with HostWorkers(count, [ClipWriter.__module__]) if with_workers else contextlib.nullcontext() as host_workers:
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
        retargeter, evaluator, quality=None if quality is None else quality.labels, source=template,
        input=args.input, record_settings=settings,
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
