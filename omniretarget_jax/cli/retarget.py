"""`omniretarget-jax retarget`: one clip in, its outputs (seed npz, beyondmimic npz, csv) out."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ..robot.profile import RobotProfile, robot_config_help, with_retargeting
from ..settings import ResolverName
from ..data_sources.entries import choose_source, config_entry, target_names_for

OutputFormat = Literal["seed", "beyondmimic", "csv"]  # export.FORMATS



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
    """Retarget one clip onto a robot, on flat ground or a terrain mesh."""

    robot_config: Annotated[Path | None, tyro.conf.arg(help=robot_config_help())] = None
    robot_model: Path | None = None
    """URDF or MJCF of the profile's robot to load instead of the profile's model file (the
    profile's mapping and settings are kept; bodies it names must exist in this file)."""
    source_config: Path | None = None
    """YAML source configuration: adapter type, motion file, adapter options, the profile source
    entry for the joint mapping, terrain, framerate (templates in configs/). Default: the
    built-in demo clip."""
    output: Path | None = None
    """Output path; its name is normalised to <name>_retargeted and each format adds its ending
    (.npz, _beyondmimic.npz, .csv). Default: <motion name>_retargeted.npz."""
    format: tuple[OutputFormat, ...] = ("seed",)
    """Output formats, one or several: seed (the seed's npz), beyondmimic (npz for
    whole-body-tracking trainers), csv (Unitree-style rows, no header)."""
    beyondmimic_fps: int = 50
    """Frame rate of the beyondmimic npz (resampled)."""
    csv_fps: float = 30.0
    """Frame rate of the csv (resampled)."""
    save_video: Path | None = None
    """Render the robot, the ground and the scaled source keypoints to this mp4 (offscreen
    MuJoCo; MUJOCO_GL selects egl (default) or osmesa; needs imageio-ffmpeg)."""
    vis: bool = False
    """After writing, serve an interactive viewer in the browser (viser): timeline, robot,
    ground, source keypoints and interaction mesh; Ctrl-C ends it. Needs viser."""
    vis_port: int = 8080
    """Port of the --vis viewer (on this machine, http://localhost:PORT)."""
    scaled_objects: Path | None = None
    """Write the clip's object as retargeted (scaled with the motion, grounded) into this
    folder: <object>.obj (the mesh at robot size) and <object>_poses.json (per-frame
    translation, rotation matrix, scale). Needs a source with an object mesh (e.g. omomo)."""
    framerate: float | None = None
    """Frame rate of the source clip, overriding what the file or source config says."""
    terrain: Path | None = None
    """Terrain mesh (.obj, .stl, .ply, .gltf, .glb; metres, +Z up, the motion's world frame),
    overriding the source config's `terrain`. Default: flat ground at z = 0."""
    output_scaled_terrain: Path | None = None
    """Scale the terrain with the motion (source-to-robot scale, about the origin), solve on
    it, and write the scaled mesh here (format from the suffix). Needs a terrain."""
    penetration_resolver: ResolverName | None = None
    """Contact handling, overriding the profile's retargeting.penetration_resolver (the shipped
    profiles: hard_constraint): hard_constraint (non-penetration, foot sticking, self-collision
    in the solve), xyz_nudge (base-translation post-process), none (neither; about 3x faster)."""
    replace_cylinders_with_capsules: bool = False
    """Swap the robot's cylinder collision geoms for capsules before its sphere model is built
    (IsaacLab/PhysX convention)."""
    motion: Path | None = None
    """Deprecated, use --source-config: the source clip (.npy/.npz read as SMPL-X, .bvh as BVH,
    unless --source says otherwise)."""
    source: str | None = None
    """Deprecated, use --source-config (keys type and source): an adapter type or a robot-profile
    source entry name."""
    source_options: str | None = None
    """Deprecated, use --source-config (adapter option keys): adapter options as a JSON object."""
    model_dir: Path | None = None
    """Deprecated, use --source-config (key model_directory): the SMPL-X model folder."""
    smplx_motion: Annotated[Path | None, tyro.conf.arg(aliases=("--smplx_motion",))] = None
    """Deprecated alias of --motion."""
    smplx_model_dir: Annotated[Path | None, tyro.conf.arg(aliases=("--smplx_model_dir",))] = None
    """Deprecated alias of --model-dir."""


def check_output_flags(beyondmimic_fps: int, csv_fps: float) -> None:
    """ValueError naming the flag when an output frame rate is not > 0."""
    if beyondmimic_fps <= 0:
        raise ValueError(f"--beyondmimic-fps must be > 0, got {beyondmimic_fps}")
    if not csv_fps > 0:
        raise ValueError(f"--csv-fps must be > 0, got {csv_fps}")


# Legacy flag (RetargetArgs field) -> (spelling, replacement named in its DeprecationWarning).
LEGACY_FLAGS = {
    "motion": ("--motion", "--source-config FILE.yaml (key 'motion')"),
    "smplx_motion": ("--smplx_motion", "--source-config FILE.yaml (key 'motion')"),
    "source": ("--source", "--source-config FILE.yaml (keys 'type' and 'source')"),
    "source_options": ("--source-options", "--source-config FILE.yaml (the adapter option keys)"),
    "model_dir": ("--model-dir", "--source-config FILE.yaml (key 'model_directory')"),
    "smplx_model_dir": ("--smplx_model_dir", "--source-config FILE.yaml (key 'model_directory')"),
}


def warn_deprecated(flag: str, replacement: str, command: str = "retarget") -> None:
    """A DeprecationWarning for a legacy flag, also printed to stderr (Python hides them)."""
    message = f"{flag} is deprecated; use {replacement}"
    warnings.warn(message, DeprecationWarning, stacklevel=3)
    print(f"omniretarget-jax {command}: warning: {message}", file=sys.stderr)


def resolve_source(args: RetargetArgs):
    """(SourceConfig or None for the demo clip, robot-profile source entry name or None).

    --source-config is read as is; the legacy flags (each with a DeprecationWarning) are turned
    into the same SourceConfig. The profile entry is the config's `source`, else the entry whose
    type is the config's type, else None (the profile's active source).
    """
    from ..data_sources.config import SourceConfig, load_source_config

    used = [field for field in LEGACY_FLAGS if getattr(args, field) is not None]
    if args.source_config is not None:
        if used:
            flags = ", ".join(LEGACY_FLAGS[f][0] for f in used)
            raise ValueError(f"--source-config cannot be combined with the deprecated {flags}")
        config = load_source_config(args.source_config)
        return config, config_entry(args.robot_config, config)
    for field in used:
        warn_deprecated(*LEGACY_FLAGS[field])

    def one_of(a: str, b: str):
        first, second = getattr(args, a), getattr(args, b)
        if first is not None and second is not None and first != second:
            raise ValueError(f"{LEGACY_FLAGS[a][0]} and {LEGACY_FLAGS[b][0]} name different values")
        return first if first is not None else second

    motion = one_of("motion", "smplx_motion")
    model_dir = one_of("model_dir", "smplx_model_dir")
    options = source_options(args.source_options)
    if model_dir is not None:
        options["model_directory"] = str(model_dir)
    if motion is None:
        if options:
            raise ValueError("--model-dir and --source-options need a motion file (--source-config)")
        return None, args.source

    suffix_type = "bvh" if motion.suffix.lower() == ".bvh" else "smplx"
    source_type, profile_source = choose_source(args.robot_config, args.source, None if args.source else suffix_type)
    return SourceConfig(type=source_type, motion=motion, options=options, source=profile_source), profile_source


def source_options(text: str | None) -> dict:
    """The adapter options of the deprecated --source-options JSON object ({} when absent);
    ValueError naming the flag for invalid JSON or another JSON value."""
    if text is None:
        return {}
    try:
        options = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"--source-options: invalid JSON: {error}") from None
    if not isinstance(options, dict):
        raise ValueError(f"--source-options must be a JSON object, got {text!r}")
    return options


def with_source_entry(profile: RobotProfile, config, motion) -> RobotProfile:
    """The profile with the source config's joint_mapping, height_estimation and base_orientation
    applied (SourceConfig.apply_to_profile); the profile itself when it has none of them."""
    from ..data_sources.config import SOURCE_ENTRY_KEYS
    from ..robot.model import body_names, load_robot_model

    if config is None or all(getattr(config, key) is None for key in SOURCE_ENTRY_KEYS):
        return profile
    bodies = body_names(load_robot_model(profile.urdf_path)) if config.joint_mapping is not None else []
    return config.apply_to_profile(profile, motion.target_names, bodies)


def with_contact_flags(profile: RobotProfile, resolver: str | None, capsules: bool) -> RobotProfile:
    """The profile with --penetration-resolver and --replace-cylinders-with-capsules applied to
    its retargeting settings (with_retargeting; the flags win over the profile)."""
    settings = {}
    if resolver is not None:
        settings["penetration_resolver"] = resolver
    if capsules:
        settings["replace_cylinders_with_capsules"] = True
    return with_retargeting(profile, **settings)


def retarget_main(argv: list[str]) -> int:
    """Parse the flags, retarget, write the .npz and print a summary."""
    args = tyro.cli(RetargetArgs, args=argv, prog="omniretarget-jax retarget")
    from ..solve.programs import enable_compilation_cache

    enable_compilation_cache()
    from .. import demo
    from ..export import output_stem, write_atomic_text, write_outputs, write_scaled_object
    from ..preparation_record import PreparationRecord, record_path
    from ..retargeter import from_profile
    from ..robot.profile import load_robot_config
    from ..scene.terrain import write_terrain

    try:
        check_output_flags(args.beyondmimic_fps, args.csv_fps)
        config, profile_source = resolve_source(args)
        profile = with_contact_flags(
            load_robot_config(args.robot_config, source=profile_source, robot_model=args.robot_model),
            args.penetration_resolver,
            args.replace_cylinders_with_capsules,
        )
        terrain = args.terrain or (config.terrain if config is not None else None)
        if config is None:
            motion, name = demo.demo_motion(), "demo"
        else:
            framerate = args.framerate if args.framerate is not None else config.framerate
            config = dataclasses.replace(config, framerate=framerate, terrain=terrain)
            motion, name = config.load(), config.motion.stem
            profile = with_source_entry(profile, config, motion)
        if args.scaled_objects is not None and motion.object_track is None:
            raise ValueError(f"--scaled-objects: the source {motion.source} has no object mesh and pose (an omomo source has)")
        if args.output_scaled_terrain is not None and terrain is None:
            raise ValueError("--output-scaled-terrain needs a terrain mesh (--terrain or the source config's terrain)")
        retargeter = from_profile(
            profile,
            source_target_names=target_names_for(profile.joint_mapping, profile.source_target_names, motion, profile_source),
            terrain_mesh_path=None if terrain is None else str(terrain),
        )
        output = args.output or Path(name)
        scaling = args.output_scaled_terrain is not None
        result = retargeter.retarget(motion, framerate=args.framerate, enable_terrain_scaling=scaling)
        record = record_path(output_stem(output))
        record.unlink(missing_ok=True)  # never beside outputs it does not describe
        paths = write_outputs(
            output, args.format, retargeter.model, result.qpos, result.framerate,
            beyondmimic_fps=args.beyondmimic_fps, csv_fps=args.csv_fps,
        )
        if config is not None:
            paths["preparation record"] = write_atomic_text(record, PreparationRecord.of(
                result.prepared, config, terrain_scaling=scaling, robot_config=args.robot_config,
                robot_model=args.robot_model, penetration_resolver=args.penetration_resolver,
                replace_cylinders_with_capsules=args.replace_cylinders_with_capsules,
            ).to_json())
        if args.scaled_objects is not None:
            paths.update(zip(("object mesh", "object poses"), write_scaled_object(
                args.scaled_objects, result.prepared.motion.object_track, result.framerate, result.scale,
            )))
        if scaling:
            terrain_path = write_terrain(result.prepared.terrain.mesh, args.output_scaled_terrain)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"omniretarget-jax retarget: error: {error}", file=sys.stderr)
        return 1
    frames = len(result.qpos)
    print(f"robot: {profile.name} ({retargeter.get_robot_dof()} joints)")
    print(f"source-to-robot scale: {result.scale:.4f}")
    print(f"frames: {frames} at {result.framerate:g} frames/s")
    timings = result.timings
    ready = seconds_since_process_start() - (time.perf_counter() - timings["solve_started"])
    print(f"ready to solve after: {ready:.2f} s (process start-up, preparation, compilation)")
    print(f"solve: {timings['solve']:.2f} s ({frames / timings['solve']:.0f} frames/s)")
    for path in paths.values():
        print(f"wrote: {path}")
    if scaling:
        print(f"wrote scaled terrain: {terrain_path}")
    solved_terrain = result.prepared.terrain.mesh  # the mesh solved against (None: flat ground)
    if args.save_video is not None:
        from ..viz.video import save_video

        started = time.perf_counter()
        try:
            video = save_video(
                args.save_video, retargeter.robot_path, result.qpos, result.framerate,
                keypoints=result.prepared.motion.positions, terrain=solved_terrain,
            )
        except (RuntimeError, ValueError, OSError) as error:
            print(f"omniretarget-jax retarget: error: --save-video {args.save_video}: {error}", file=sys.stderr)
            return 1
        print(f"video: {video} ({frames} frames in {time.perf_counter() - started:.1f} s)")
    if args.vis:
        from ..viz.viewer import MotionViewer

        try:
            viewer = MotionViewer.from_result(retargeter, result, terrain=solved_terrain, port=args.vis_port)
        except (RuntimeError, OSError) as error:
            print(f"omniretarget-jax retarget: error: --vis: {error}", file=sys.stderr)
            return 1
        try:
            print(f"viewer: {viewer.url} (Ctrl-C to stop)", flush=True)
            viewer.run()
        except KeyboardInterrupt:
            pass
        finally:
            viewer.stop()
    return 0
