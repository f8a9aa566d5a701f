"""Benchmarks: G1, clips at 30 frames/s. Results are written as JSON and printed.

    python scripts/bench.py core    [--output benchmarks/core_cpu.json] [--repeats 5]
    python scripts/bench.py terrain [--output benchmarks/terrain_cpu.json] [--repeats 3]
    python scripts/bench.py batch [--output benchmarks/batch_cpu.json] [--clips 64] [--frames 300]
                                  [--sweep 1,4,16,64] [--loop-clips 64] [--topology-interval N] [--grid N]
                                  [--resolver R] [--sweep-resolvers none,hard_constraint]
    python scripts/bench.py quality [--output benchmarks/quality_cpu.json] [--repeats 5]
    python scripts/bench.py objects [--output benchmarks/objects_cpu.json] [--repeats 3]
    python scripts/bench.py prep [--output benchmarks/prep_cpu.json] [--clips 16] [--repeats 3]
                                 [--topology-interval N] [--grid N]
    python scripts/bench.py topology [--output benchmarks/topology_cpu.json] [--clips 8] [--grid N]
    python scripts/bench.py lead    --clips 32 [--output benchmarks/lead_cpu.json] [--frames 300]

core measures the one-clip retargeter on the demo clip, in one run:
- compile time: the first retarget() with an empty compilation cache (a fresh temporary one);
- frames/s after compilation: retarget() end to end (host preparation + solve) and solve alone,
  median of --repeats runs;
- the CLI started twice as a subprocess sharing one compilation cache: seconds before its solve
  starts ("ready to solve after"), the second run being the one that loads cached programs;
- peak resident memory of this process.

terrain measures contact quality with penetration_resolver "hard_constraint" against "none"
(the same clips, the same run) on the climbing clips (../shared/data/mocap_climb/seq_0 and
seq_1, whole, their boxes scaled with the motion) and on the demo walk carried over generated
stairs, slope and step terrains (scene/generate.py, scaled with the motion), with the figures of
shared/METHOD.md section 4 computed here on the host in float64 (exact libigl distances to the
terrain mesh, MuJoCo kinematics):
- penetration duration: fraction of frames where a collision sphere is deeper than 1 cm in the
  terrain; max depth: the deepest sphere over the clip;
- foot-sliding duration: among the frames where a source toe moved <= 1 cm horizontally since
  the previous frame, the fraction where the robot's toe (the midpoint of its foot's two front
  sole probes) moved more than 1 cm horizontally;
- self-penetration: frames where two spheres of the self-collision pairs overlap by more than
  1 cm, and the deepest overlap;
and, for the climbing clips with hard_constraint, issue 23 item 6's figures by the quality report
(metrics.evaluate, each clip against its own scaled source and terrain) beside the item's targets
(ITEM6_TARGETS; the reference's figures on the issue's other whole clips A and B in
ITEM6_REFERENCE): penetration max and duration, self-penetration max and share of frames,
foot-sliding duration, contact preservation, tracking error mean and max, and floating frames
(both robot feet more than 3 cm above every surface while a source foot point, sole or toe, is
within 3 cm of one), and the worst tracked point (its target, frame and distance, and how near
that target comes to, or how deep it lies inside, the robot's own links off its limb where it
is more than 15 cm away: worst_tracked_point);
and the speed of the flat-ground demo clip (the core benchmark's clip) with every constraint on
against "none": frames/s end to end (retarget(): host preparation + solve) and of the solve,
medians of --repeats runs alternating between the two.

batch measures the dataset converter end to end (files in, files out) on --clips clips of
--frames frames against a one-clip loop over the same files in the same run (with the lead
process's CPU seconds: the rest ran in the worker processes), then the frames/s of the device
solve alone for each batch size of --sweep, with the peak device memory, for the profile's
penetration resolver (--resolver overrides it for the whole run) and for each of
--sweep-resolvers.

quality measures the quality report of the demo clip (300 frames, G1, flat ground, the profile's
limits and thresholds) as the batch converter computes it for its sidecars: the one-time
Evaluator set-up, the report per clip (median of --repeats) against retarget() of the same clip,
and the clip's figures.

objects measures the carry-a-box clip (demo.carry_box(), 4 s, 120 frames: stand, walk 2.1 m
with a box held in front) with penetration_resolver "hard_constraint" (robot-object
non-penetration through the object's SDF grid, with the terrain's constraints) against "none",
in the same run: the quality report's object figures (penetration depth of the robot's
collision geometry in the box, exact libigl distances; hand contact preservation; hand relation
error), the terrain and self-penetration figures, the tracking error, and the seconds of
retarget() after compilation (median of --repeats) and of the first call (compilation, with an
empty temporary compilation cache).

prep measures the host work per clip of the batch converter on one core (numpy single-threaded,
mesh_threads=1, time.process_time()), in microseconds per frame, on --clips bench clips of
--frames frames (the batch benchmark's clips, .npy files read by the smplx source): Preparer(job)
whole and stage by stage (load, resample, height estimate, scale, ground, mesh vertices,
Delaunay, adjacency / Laplacian / H, the square root of H, base orientation, stance), then, on the
solved clips, the converter's finishing step (conversion.py ClipWriter: seed npz, quality report
from the figures computed on the device with the solve, JSON sidecar, preparation record, each
clip with its source as the converter writes it) whole and stage by stage,
with the host Evaluator's report beside it (what `eval` computes, and the sidecar before), and
the device figures' own cost on this CPU (metrics/device.py batch_figures on the --clips clips
as one batch, compiled: process CPU time over every XLA thread, and wall time).

topology measures how often the interaction mesh's topology could be reused, on --clips bench
clips of --frames frames prepared as the converter prepares them (flat ground): for frames n
apart (n = 1, 2, 4, 8), the fraction of frame pairs whose Delaunay tetrahedra (sets of sorted
vertex 4-tuples; also with the vertices moved by a fixed joggle, 1e-4 of the frame's extent,
under which the Delaunay tetrahedralisation is unique: the ground grid's cospherical ties broken
the same way in every frame), whose graphs (edge sets: what the uniform Laplacian, H and C depend on) and
whose tetrahedra with a keypoint are the same; and the CPU cost of the Delaunay calls (one core,
time.process_time()) per frame at topology_interval 1 and 4, with the cost at interval 1 if
every frame whose tetrahedra equal the previous frame's were skipped for free (the most that
reusing an unchanged topology can save). Then, for topology_interval 1, 4, 8 and 16, what the
interval costs in the solution: the solutions' interaction-mesh energy scored on the per-frame
mesh (interval 1's), its change against interval 1, the tracking error, and the preparation's
CPU per frame, on the bench clips and on the climbing clips (../shared/data/mocap_climb, real
motion capture on a box terrain; skipped when absent).

lead measures the converter's lead process (batch.run_batch with worker processes), the CPU
milliseconds it spends per clip in each stage of its per-clip path (time.process_time of this
process: every thread of the lead, none of the workers'), on --clips bench clips of --frames
frames solved as one batch (the CPU default, 32), G1, the default profile:
- receive: a prepared clip arriving from a worker process (a real one-worker pool, jobs of
  batch.CLIPS_PER_JOB clips: the job pickled down the worker's pipe, the wait, its ClipOnFile
  unpickled);
- stack_on_device: the batch's problems read from their clip files into the stacked arrays
  and put on the device (per clip);
- device_get: the solved batch back on the host (per clip);
- write_solved: a solved batch's arrays written once for the finishing workers (per clip);
- hand over: a solved clip sent to a worker's finishing step (ClipWriter; a real pool, jobs of
  batch.CLIPS_PER_JOB clips; its PreparedClip read there from the clip file), and of that the
  pickling of its arguments alone;
- wake-ups: run_batch's wait on the pool ending at a solved batch's wake() (one a batch), and
  solved() of a launched batch, two a job (a preparation job, a finishing job) of
  batch.CLIPS_PER_JOB clips;
and, once per run, the lead's set-up (from_profile, the Evaluator) and a clip prepared by the
lead (what each clip would cost it if it prepared them). Then the lead's CPU per clip inside
the real converter (run_batch with worker processes and ClipWriter over the clips and over the
clips four times, compiled: its Python threads' CPU, sampled from /proc, and the whole process's,
which adds XLA's threads; per clip the difference of the two runs over the added clips, apart
from what a run costs once, the threads that load the programs left out) and the predicted end-to-end bound of a 16-core host: min(frames / lead CPU per clip,
15 workers / benchmarks/prep_cpu.json's prepare_plus_finishing_us_per_frame). On the CPU backend the device is this
process: device_get and the transfer in stack are host copies here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The reference implementation's speed, working install (shared/METHOD.md section 1).
REFERENCE_SPEED = "0.47 to 0.86 s per frame (1.2 to 2.1 frames/s), one core, G1 on the climbing clips with its constraints"


def cli_ready_seconds(cache_dir: str, output_dir: str) -> float:
    """Run the retarget CLI once; return its 'ready to solve after' figure (seconds)."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache_dir)
    completed = subprocess.run(
        [sys.executable, "-m", "omniretarget_jax", "retarget", "--output", f"{output_dir}/demo.npz"],
        env=env, capture_output=True, text=True, check=True,
    )
    match = re.search(r"ready to solve after: ([0-9.]+) s", completed.stdout)
    if not match:
        raise RuntimeError(f"unexpected CLI output:\n{completed.stdout}\n{completed.stderr}")
    return float(match.group(1))


def timed_retargets(retargeters: dict, motion, repeats: int) -> dict:
    """{name: (last result, end-to-end seconds, solve seconds)} of `repeats` compiled
    retarget() calls of each retargeter, alternated so that all see the same machine load."""
    runs = {name: (None, [], []) for name in retargeters}
    for _ in range(repeats):
        for name, retargeter in retargeters.items():
            started = time.perf_counter()
            result = retargeter.retarget(motion)
            _, end_to_end, solve_only = runs[name]
            end_to_end.append(time.perf_counter() - started)
            solve_only.append(result.timings["solve"])
            runs[name] = (result, end_to_end, solve_only)
    return runs


def machine() -> str:
    import jax

    device = jax.devices()[0]
    return f"{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} on {device.device_kind} x{jax.device_count()}"


def core(args) -> dict:
    """The one-clip figures (see the module docstring)."""
    with tempfile.TemporaryDirectory() as cache_dir, tempfile.TemporaryDirectory() as out_dir:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = cache_dir
        from omniretarget_jax import enable_compilation_cache

        enable_compilation_cache()
        from omniretarget_jax import demo_motion, from_profile, load_robot_config

        retargeter = from_profile(load_robot_config())
        motion = demo_motion()
        started = time.perf_counter()
        first = retargeter.retarget(motion)
        first_call = time.perf_counter() - started

        result, end_to_end, solve_only = timed_retargets({"core": retargeter}, motion, args.repeats)["core"]
        frames = len(result.qpos)

        cli_cold = cli_ready_seconds(cache_dir + "/cli", out_dir)
        cli_warm = cli_ready_seconds(cache_dir + "/cli", out_dir)

    return {
        "machine": machine(),
        "clip": f"demo clip, {frames} frames at {result.framerate:g} frames/s, G1, flat ground",
        "first_call_s (compile + prepare + solve, empty cache)": round(first_call, 2),
        "frames_per_s_end_to_end (median)": round(frames / statistics.median(end_to_end), 1),
        "frames_per_s_solve_only (median)": round(frames / statistics.median(solve_only), 1),
        "host_prepare_s (median, retarget() minus solve)": round(
            statistics.median(e - s for e, s in zip(end_to_end, solve_only)), 3
        ),
        "cli_ready_to_solve_s (first run, empty cache)": cli_cold,
        "cli_ready_to_solve_s (second run, cached)": cli_warm,
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "reference (shared/METHOD.md section 1)": REFERENCE_SPEED,
        "first_clip_mean_energy": float(first.diagnostics["energy"].mean()),
    }


def bench_clips(count: int, frames: int, seed: int = 0) -> list:
    """count distinct clips of frames frames: windows of a long demo clip, turned and moved."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from omniretarget_jax import demo_motion

    rng = np.random.default_rng(seed)
    long_clip = demo_motion(duration=60.0).positions  # (1800, 22, 3)
    clips = []
    for _ in range(count):
        start = rng.integers(0, len(long_clip) - frames)
        window = long_clip[start : start + frames]
        turn = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
        moved = turn.apply(window.reshape(-1, 3)).reshape(window.shape)
        moved[..., :2] += rng.uniform(-2.0, 2.0, size=2)
        clips.append(moved)
    return clips


def write_bench_clips(folder: Path, count: int, frames: int) -> list[Path]:
    """bench_clips(count, frames) written as folder/clipNNNNN.npy (folder made here)."""
    import numpy as np

    folder.mkdir()
    paths = [folder / f"clip{i:05d}.npy" for i in range(count)]
    for path, clip in zip(paths, bench_clips(count, frames)):
        np.save(path, clip)
    return paths


def converter_inputs(work: Path, count: int, frames: int, settings: dict) -> tuple[Path, Path]:
    """(work/clips, work/profile.json): write_bench_clips there and the converter_profile of
    settings, the batch command's --input and --robot-config."""
    inputs, profile = work / "clips", work / "profile.json"
    write_bench_clips(inputs, count, frames)
    profile.write_text(json.dumps(converter_profile(settings)))
    return inputs, profile


def converter_profile(settings: dict) -> dict:
    """The shipped G1 profile as a JSON-ready dict (RobotProfile.to_json_dict, the flat schema)
    with the `retargeting` settings that are not None replaced."""
    from omniretarget_jax import load_robot_config, with_retargeting

    return with_retargeting(load_robot_config(), **{k: v for k, v in settings.items() if v is not None}).to_json_dict()


def batch(args) -> dict:
    """The dataset-converter figures (see the module docstring)."""
    import numpy as np

    frames = args.clips * args.frames
    with tempfile.TemporaryDirectory() as work:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = f"{work}/cache"
        from omniretarget_jax import enable_compilation_cache

        enable_compilation_cache()
        import jax

        from omniretarget_jax import from_profile, load_robot_config, with_retargeting
        from omniretarget_jax import dataset
        from omniretarget_jax.batch import run_batch
        from omniretarget_jax.workers import WorkerPool
        from omniretarget_jax.cores import usable_cores
        from omniretarget_jax.cli.batch import batch_main
        from omniretarget_jax.export import write_atomic_text, write_seed_npz
        from omniretarget_jax.metrics import evaluator_from_profile

        settings = {
            "topology_interval": args.topology_interval,
            "ground_grid_size": args.grid,
            "penetration_resolver": args.resolver,
        }
        inputs, profile = converter_inputs(Path(work), args.clips, args.frames, settings)
        flags = ["--input", str(inputs), "--robot-config", str(profile)]

        started = time.perf_counter()
        assert batch_main([*flags, "--output", f"{work}/out_cold"]) == 0
        cold = time.perf_counter() - started
        print(f"converter, first run: {frames / cold:.0f} frames/s", flush=True)
        started = time.perf_counter()
        codes = []
        lead_threads: dict = {}
        lead_python, lead_cpu = python_threads_cpu_s(
            lambda: codes.append(batch_main([*flags, "--output", f"{work}/out_warm"])), lead_threads
        )
        warm = time.perf_counter() - started
        assert codes == [0]
        print(f"converter, second run: {frames / warm:.0f} frames/s", flush=True)

        retargeter = from_profile(load_robot_config(profile))
        evaluator = evaluator_from_profile(retargeter, load_robot_config(profile))
        loop_clips = sorted(inputs.iterdir())[: min(args.clips, args.loop_clips)]
        retargeter.retarget(loop_clips[0])  # compile outside the timing
        started = time.perf_counter()
        for path in loop_clips:
            result = retargeter.retarget(path)
            stem = dataset.output_stem(Path(work) / "loop", Path(path.name))
            write_seed_npz(stem, result.qpos, result.joint_names, result.framerate)
            report = evaluator.evaluate(result, clip=str(path))
            write_atomic_text(dataset.sidecar_path(stem), report.to_json(per_frame=False))
        loop = time.perf_counter() - started
        loop_fps = len(loop_clips) * args.frames / loop
        print(f"one-clip loop: {loop_fps:.0f} frames/s", flush=True)

        workers = usable_cores()
        files = sorted(inputs.iterdir())
        from omniretarget_jax.workers import prepare_in_worker

        # the converter's worker processes, each given the RobotSetup once (as run_batch does)
        with WorkerPool(workers, dataclasses.replace(retargeter.setup(), mesh_threads=1)) as pool:
            pool.map(prepare_in_worker, [(path,) for path in files[:workers]], 1)  # start the workers
            started = time.perf_counter()
            pool.map(prepare_in_worker, [(path,) for path in files], 4)
            prepare_only = time.perf_counter() - started
        print(f"host preparation alone: {frames / prepare_only:.0f} frames/s on {workers} workers", flush=True)

        prepared = [item.result.prepared for item in run_batch(retargeter, [np.load(p) for p in sorted(inputs.iterdir())[: max(args.sweep)]])]
        from omniretarget_jax.batch import BatchSolver
        from omniretarget_jax.solve.device_rows import bucket_length

        length = bucket_length(max(p.problem.num_frames for p in prepared))
        resolver = retargeter.settings.solve.penetration_resolver
        sweeps = {}
        for name in dict.fromkeys([resolver, *args.sweep_resolvers]):
            other = with_retargeting(load_robot_config(profile), penetration_resolver=name)
            solving = retargeter if name == resolver else from_profile(other)
            solver = BatchSolver(solving.keypoints, solving.params, solving.scene)
            sweep = sweeps[name] = {}
            for size in args.sweep:
                group = (prepared * (size // len(prepared) + 1))[:size]
                jax.block_until_ready(solver.launch(group, length, size))  # compile
                started = time.perf_counter()
                jax.block_until_ready(solver.launch(group, length, size))
                elapsed = time.perf_counter() - started
                sweep[str(size)] = round(size * args.frames / elapsed, 1)
                print(f"device solve ({name}), batch {size}: {sweep[str(size)]:.0f} frames/s", flush=True)
        stats = jax.devices()[0].memory_stats() or {}

    return {
        "machine": machine(),
        "clips": f"{args.clips} clips x {args.frames} frames at 30 frames/s (demo windows), G1, flat ground",
        "settings": {k: retargeter.settings.to_flat_dict()[k] for k in settings},
        "host_prepare_frames_per_s (worker processes alone, no device)": round(frames / prepare_only, 1),
        "host_workers": workers,
        "converter_frames_per_s (first run, compiling)": round(frames / cold, 1),
        "converter_frames_per_s (second run, compiled)": round(frames / warm, 1),
        "converter_lead_process_cpu_s (second run)": round(lead_cpu, 1),
        "converter_lead_python_threads_cpu_ms_per_clip (second run)": round(lead_python / args.clips * 1e3, 3),
        "converter_lead_python_threads_cpu_s_by_thread (second run)": lead_threads,
        "converter_wall_s (second run)": round(warm, 1),
        "one_clip_loop_frames_per_s (same files, same run)": round(loop_fps, 1),
        "one_clip_loop_clips": len(loop_clips),
        "converter_speedup_over_loop": round(frames / warm / loop_fps, 2),
        "device_solve_frames_per_s_by_batch_size": sweeps,
        "peak_device_memory_mib": round(stats.get("peak_bytes_in_use", 0) / 2**20, 1) if stats else None,
        "peak_host_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def quality(args) -> dict:
    """The quality-report figures (see the module docstring)."""
    from omniretarget_jax import demo_motion, from_profile, load_robot_config
    from omniretarget_jax.metrics import evaluator_from_profile

    profile = load_robot_config()
    retargeter = from_profile(profile)
    motion = demo_motion()
    retargeter.retarget(motion)  # compile
    retarget_s, report_s = [], []
    started = time.perf_counter()
    evaluator = evaluator_from_profile(retargeter, profile)
    setup = time.perf_counter() - started
    for _ in range(args.repeats):
        started = time.perf_counter()
        result = retargeter.retarget(motion)
        retarget_s.append(time.perf_counter() - started)
        started = time.perf_counter()
        report = evaluator.evaluate(result, clip="demo")
        report_s.append(time.perf_counter() - started)
    return {
        "machine": machine(),
        "clip": f"demo clip, {report.frames} frames at {report.framerate:g} frames/s, G1, flat ground",
        "evaluator_setup_s (once per dataset)": round(setup, 3),
        "report_s_per_clip (median)": round(statistics.median(report_s), 4),
        "retarget_s_per_clip (median, end to end)": round(statistics.median(retarget_s), 3),
        "report": report.to_dict(per_frame=False),
    }


def contact_figures(retargeter, contact, result, source_toes) -> dict:
    """METHOD.md section 4 figures of one result (see the module docstring); contact: the
    retargeter's robot.contact.ContactModel; source_toes (T, 2, 3) the source's toe targets."""
    import mujoco
    import numpy as np

    from omniretarget_jax.metrics.evaluate import toe_point
    from omniretarget_jax.robot.collision import sphere_world_centers

    model, data = retargeter.model, mujoco.MjData(retargeter.model)
    feet = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name, _, _ in contact.probes]
    toes_local = [toe_point(local) for _, _, local in contact.probes]
    centres, toes = [], []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        centres.append(sphere_world_centers(data, contact.spheres))
        toes.append([data.xpos[b] + data.xmat[b].reshape(3, 3) @ o for b, o in zip(feet, toes_local)])
    centres, toes = np.asarray(centres), np.asarray(toes)  # (T, S, 3), (T, 2, 3)
    radii = np.asarray(contact.spheres.radii)
    frames, spheres = centres.shape[:2]
    clearance = result.prepared.terrain.distance(centres.reshape(-1, 3))
    depth = np.maximum(0.0, -(clearance.reshape(frames, spheres) - radii).min(axis=1))  # (T,)
    source_step = np.linalg.norm(np.diff(source_toes[..., :2], axis=0), axis=-1)  # (T-1, 2), horizontal
    robot_step = np.linalg.norm(np.diff(toes[..., :2], axis=0), axis=-1)
    contact_frames = source_step <= 0.01
    i, j = contact.self_pairs[:, 0], contact.self_pairs[:, 1]
    overlap = np.maximum(0.0, -(np.linalg.norm(centres[:, i] - centres[:, j], axis=-1) - radii[i] - radii[j]).min(axis=1))
    return {
        "frames": int(frames),
        "penetration_duration": round(float(np.mean(depth > 0.01)), 4),
        "max_penetration_depth_mm": round(1000 * float(depth.max()), 2),
        "foot_sliding_duration": round(float((contact_frames & (robot_step > 0.01)).sum() / max(contact_frames.sum(), 1)), 4),
        "largest_stance_toe_step_mm": round(1000 * float(robot_step[contact_frames].max(initial=0.0)), 2),
        "self_penetration_frames": int((overlap > 0.01).sum()),
        "max_self_penetration_mm": round(1000 * float(overlap.max()), 2),
        "energy_mean": round(float(np.mean(result.diagnostics["energy"])), 4),
    }


# Issue 23 item 6: its targets on the shipped climbing clips (whole, with their boxes), and the
# reference implementation's figures on the unseen whole climbing clips A and B (753 and
# 601 frames; other clips of the same kind, not seq_0 / seq_1; its table gives no other figures).
ITEM6_TARGETS = {
    "penetration_max_mm <= 5": lambda f: f["penetration_max_mm"] <= 5,
    "penetration_duration == 0": lambda f: f["penetration_duration"] == 0,
    "self_penetration_max_mm <= 10": lambda f: f["self_penetration_max_mm"] <= 10,
    "foot_sliding_duration == 0": lambda f: f["foot_sliding_duration"] == 0,
    "contact_preservation >= 0.9": lambda f: f["contact_preservation"] >= 0.9,
    "tracking_error_mean_cm <= 3.5": lambda f: f["tracking_error_mean_cm"] <= 3.5,
    "tracking_error_max_cm <= 15": lambda f: f["tracking_error_max_cm"] <= 15,
    "floating_frames == 0": lambda f: f["floating_frames"] == 0,
}
ITEM6_REFERENCE = {
    "whole clip A": {"floating_frames": 0, "contact_preservation": 0.96, "foot_sliding_duration": 0.0,
                     "tracking_error_max_cm": 24.2, "self_penetration_max_mm": 75.0},
    "whole clip B": {"floating_frames": 1, "contact_preservation": 0.96, "foot_sliding_duration": 0.0,
                     "tracking_error_max_cm": 26.8},
}


def source_foot_distance(retargeter, prepared, toe_names) -> "np.ndarray":
    """(T, P) signed distances to the terrain of the source's foot points: each foot target's
    sole (the target lowered by its robot point's height above the sole, foot_keypoint_heights)
    and the toe targets toe_names."""
    import numpy as np

    clip = prepared.motion
    feet = list(retargeter.foot_keypoint_heights)
    soles = clip.positions[:, clip.indices_of(feet)].copy()
    soles[..., 2] -= np.array([retargeter.foot_keypoint_heights[n] for n in feet])
    points = np.concatenate([soles, clip.positions[:, clip.indices_of(list(toe_names))]], axis=1)
    distance = prepared.terrain.distance(points.reshape(-1, 3))
    return distance.reshape(points.shape[:2])


def floating_frames(robot_clearance, source_distance, height: float = 0.03) -> int:
    """Frames where both robot feet (clearance (T, 2)) are more than height above every surface
    while a source foot point (source_distance (T, P)) is within height of one."""
    return int(((robot_clearance.min(axis=1) > height) & (source_distance.min(axis=1) <= height)).sum())


def worst_tracked_point(retargeter, result, far: float = 0.15) -> dict:
    """The mapped point farthest from its target over the clip (its source target, frame and
    distance), the frames where it is more than `far` (m) from its target, and the clearance
    (cm; < 0: inside) of its target from the robot's own body in those frames, at their
    smallest: to the collision spheres (robot.contact) of the links off the point's limb (not
    its body, its ancestors below the floating base, nor its descendants)."""
    import mujoco
    import numpy as np

    from omniretarget_jax.robot.collision import sphere_world_centers

    model, mapping, spheres = retargeter.model, retargeter.mapping, retargeter.contact.spheres
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) for name in mapping.body_names]
    data, points = mujoco.MjData(model), []
    for q in result.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        points.append(data.xpos[bodies] + np.einsum("kij,kj->ki", data.xmat[bodies].reshape(-1, 3, 3), mapping.offsets))
    targets = np.asarray(result.prepared.problem.targets)
    error = np.linalg.norm(np.asarray(points) - targets, axis=-1)
    worst, k = np.unravel_index(error.argmax(), error.shape)
    limb, b = {bodies[k]}, bodies[k]
    while model.body_parentid[b] > 1:  # up to, not including, the floating base (body 1)
        b = int(model.body_parentid[b])
        limb.add(b)
    limb |= {c for c in range(model.nbody) if bodies[k] in _ancestors(model, c)}
    sphere_bodies = np.asarray(spheres.body_ids)
    off_limb = np.array([int(b) not in limb for b in sphere_bodies])
    frames = np.nonzero(error[:, k] > far)[0] if error[worst, k] > far else np.array([worst])
    clearance = []
    for t in frames:
        data.qpos[:] = result.qpos[t]
        mujoco.mj_kinematics(model, data)
        gap = np.linalg.norm(sphere_world_centers(data, spheres) - targets[t, k], axis=1) - np.asarray(spheres.radii)
        clearance.append((gap[off_limb].min(), int(t), int(sphere_bodies[off_limb][gap[off_limb].argmin()])))
    smallest, at, link = min(clearance)
    return {
        "target": mapping.target_names[k],
        "frame": int(worst),
        "error_cm": round(100 * float(error[worst, k]), 2),
        f"frames farther than {100 * far:.0f} cm": [int(frames.min()), int(frames.max()), len(frames)],
        "target clearance from the robot's own links there, smallest (cm)": round(100 * float(smallest), 2),
        "at frame, link": [at, mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, link)],
    }


def _ancestors(model, body: int) -> set:
    """body and every body above it."""
    chain = {body}
    while body > 0:
        body = int(model.body_parentid[body])
        chain.add(body)
    return chain


def item6_figures(retargeter, profile, result, toe_names) -> dict:
    """Issue 23 item 6's figures of one result, by the quality report (metrics.evaluate against
    the clip's own scaled source and terrain) and floating_frames."""
    from omniretarget_jax.metrics.evaluate import evaluator_from_profile

    report = evaluator_from_profile(retargeter, profile).evaluate(result, retargeter.solved_terrain(result.prepared))
    f = report.figures
    figures = {
        "penetration_max_mm": round(1000 * f["penetration_max_depth_m"], 2),
        "penetration_duration": round(f["penetration_duration"], 4),
        "self_penetration_max_mm": round(1000 * f["self_penetration_max_depth_m"], 2),
        "self_penetration_duration": round(f["self_penetration_duration"], 4),
        "foot_sliding_duration": round(f["foot_sliding_duration"], 4),
        "contact_preservation": round(f["contact_preservation"], 3),
        "tracking_error_mean_cm": round(100 * f["tracking_error_mean_m"], 2),
        "tracking_error_max_cm": round(100 * f["tracking_error_max_m"], 2),
        "floating_frames": floating_frames(
            report.per_frame["foot_clearance_m"], source_foot_distance(retargeter, result.prepared, toe_names)
        ),
    }
    met = {name: bool(test(figures)) for name, test in ITEM6_TARGETS.items()}
    return {**figures, "targets met": met, "worst tracked point": worst_tracked_point(retargeter, result)}


def terrain_cases(work: Path) -> list:
    """(name, terrain path, motion, profile source entry, source toe names) of the benchmark."""
    import trimesh  # noqa: F401 - generate needs it

    from omniretarget_jax.data_sources import create_data_source
    from omniretarget_jax.demo import demo_motion, on_terrain
    from omniretarget_jax.scene import generate, write_terrain

    cases = []
    climb = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap_climb"
    for seq in ("seq_0", "seq_1"):
        if (climb / seq).is_dir():
            motion = create_data_source("joint_positions", climb / seq / "joints_120fps.npy").load()
            cases.append((f"climb {seq}", climb / seq / "terrain.obj", motion, "mocap", ("LeftToeBase", "RightToeBase")))
        else:
            print(f"skipped climb {seq}: {climb / seq} is absent", flush=True)
    walk = demo_motion(4.5)
    for name, mesh in (("stairs", generate.stairs()), ("slope", generate.slope()), ("step", generate.step())):
        path = write_terrain(mesh, work / f"{name}.obj")
        cases.append((f"demo walk over {name}", path, on_terrain(walk, mesh), "smplx", ("L_Foot", "R_Foot")))
    return cases


def terrain(args) -> dict:
    """Contact quality on terrains and the constraint cost on flat ground (module docstring)."""
    with tempfile.TemporaryDirectory() as work:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = f"{work}/cache"
        from omniretarget_jax import enable_compilation_cache

        enable_compilation_cache()
        import numpy as np

        from omniretarget_jax import demo_motion, from_profile, load_robot_config, with_retargeting
        from omniretarget_jax.robot.contact import build_contact_model

        clips = {}
        for name, terrain_path, motion, source, toe_names in terrain_cases(Path(work)):
            profile = load_robot_config(source=source)
            figures = {}
            for resolver in ("none", "hard_constraint"):
                profile = with_retargeting(profile, penetration_resolver=resolver)
                retargeter = from_profile(profile, source_target_names=motion.target_names, terrain_mesh_path=str(terrain_path))
                result = retargeter.retarget(motion, enable_terrain_scaling=True)
                contact = retargeter.contact or build_contact_model(retargeter.model, profile.retargeting.scene.foot_bodies)
                clip = result.prepared.motion
                toes = clip.positions[:, [clip.index_of(n) for n in toe_names]]
                figures[resolver] = contact_figures(retargeter, contact, result, toes)
                figures[resolver]["solve_s"] = round(result.timings["solve"], 2)
            if name.startswith("climb"):
                figures["issue 23 item 6 (hard_constraint)"] = item6_figures(retargeter, profile, result, toe_names)
            grid = retargeter.terrain.grid
            figures["terrain"] = {
                "grid_nodes": list(np.shape(grid.values)),
                "grid_spacing_mm (unscaled terrain)": round(1000 * float(grid.spacing), 2),
                "source_to_robot_scale": round(result.scale, 4),
            }
            clips[name] = figures
            print(name, json.dumps(figures), flush=True)

        motion = demo_motion()
        retargeters = {}
        for resolver in ("none", "hard_constraint"):
            profile = with_retargeting(load_robot_config(), penetration_resolver=resolver)
            retargeters[resolver] = from_profile(profile)
            retargeters[resolver].retarget(motion)  # compile
        runs = timed_retargets(retargeters, motion, args.repeats)
        frames = len(motion.positions)
        speed = {
            resolver: {
                "frames_per_s_end_to_end (median)": round(frames / statistics.median(end_to_end), 1),
                "frames_per_s_solve_only (median)": round(frames / statistics.median(solve_only), 1),
            }
            for resolver, (_, end_to_end, solve_only) in runs.items()
        }
        ratio = {
            key: round(speed["none"][key] / speed["hard_constraint"][key], 2) for key in speed["none"]
        }
    targets = {
        "penetration_duration == 0": all(c["hard_constraint"]["penetration_duration"] == 0 for c in clips.values()),
        "max_penetration_depth_mm <= 5": all(c["hard_constraint"]["max_penetration_depth_mm"] <= 5 for c in clips.values()),
        "foot_sliding_duration == 0": all(c["hard_constraint"]["foot_sliding_duration"] == 0 for c in clips.values()),
        "self_penetration_frames == 0": all(c["hard_constraint"]["self_penetration_frames"] == 0 for c in clips.values()),
        "slowdown (end to end) <= 2x": ratio["frames_per_s_end_to_end (median)"] <= 2.0,
        "slowdown (solve only) <= 2x": ratio["frames_per_s_solve_only (median)"] <= 2.0,
    }
    return {
        "machine": machine(),
        "clips (G1, hard_constraint against none, terrain scaled with the motion)": clips,
        "flat ground speed (demo clip, 300 frames)": {**speed, "slowdown (none / hard_constraint)": ratio},
        "targets met": targets,
        "issue 23 item 6 reference (other clips)": ITEM6_REFERENCE,
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def objects(args) -> dict:
    """The carry-a-box figures (see the module docstring)."""
    from omniretarget_jax import carry_box, from_profile, load_robot_config, with_retargeting
    from omniretarget_jax.metrics import evaluator_from_profile

    keys = (
        "object_penetration_duration", "object_penetration_max_depth_m", "object_penetration_worst_body",
        "object_contact_preservation", "object_contact_frames", "object_relation_error_mean_m",
        "object_relation_error_max_m", "penetration_duration", "penetration_max_depth_m",
        "self_penetration_max_depth_m", "foot_sliding_duration", "tracking_error_mean_m", "tracking_error_max_m",
    )
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench-objects-")  # compile from scratch
    from omniretarget_jax import enable_compilation_cache

    enable_compilation_cache()
    motion = carry_box()
    runs = {}
    for resolver in ("none", "hard_constraint"):
        profile = with_retargeting(load_robot_config(), penetration_resolver=resolver)
        retargeter = from_profile(profile)
        started = time.perf_counter()
        result = retargeter.retarget(motion)
        first = time.perf_counter() - started
        seconds = []
        for _ in range(args.repeats):
            started = time.perf_counter()
            result = retargeter.retarget(motion)
            seconds.append(time.perf_counter() - started)
        report = evaluator_from_profile(retargeter, profile).evaluate(result, clip="carry_box")
        runs[resolver] = {
            "retarget_s (median, after compilation)": round(statistics.median(seconds), 3),
            "first_retarget_s (compilation + solve)": round(first, 2),
            **{key: report.figures[key] for key in keys},
        }
    hard = runs["hard_constraint"]
    return {
        "machine": machine(),
        "clip": f"demo.carry_box(): {motion.num_frames} frames at {motion.framerate:g} frames/s, box"
        f" {[round(x, 3) for x in motion.metadata['box_extents']]} m, G1, flat ground",
        "targets (hard_constraint)": {
            "object penetration <= 1 cm": hard["object_penetration_max_depth_m"] <= 0.01,
            "object contact preservation >= 0.95": hard["object_contact_preservation"] >= 0.95,
            "hands within 3 cm of their source relation": hard["object_relation_error_max_m"] <= 0.03,
        },
        **runs,
    }


def prep_stages(preparer, job) -> dict:
    """{stage: process_time seconds} of preparer(job) (prepare.prepare_clip on flat ground, no
    object), its steps run here one by one as prepare_clip runs them."""
    import numpy as np

    from omniretarget_jax import mesh
    from omniretarget_jax.motion import as_motion_data, estimate_source_height, ground, resample, scale
    from omniretarget_jax.prepare import (
        DEFAULT_BASE_ORIENTATION, DEFAULT_HEIGHT_ESTIMATION, base_orientation_targets, stance_flags, yaw_only,
    )

    preparation = preparer.settings.preparation
    height = {**DEFAULT_HEIGHT_ESTIMATION, **(preparer.height_estimation or {})}
    base = {**DEFAULT_BASE_ORIENTATION, **(preparer.base_orientation or {})}
    seconds = {}
    clock = [time.process_time()]

    def lap(stage):
        now = time.process_time()
        seconds[stage] = now - clock[0]
        clock[0] = now

    motion = as_motion_data(job, target_names=preparer.source_target_names)
    lap("load (.npy, MotionData)")
    motion = resample(motion, preparation.framerate)
    lap("resample")
    source_height = estimate_source_height(motion, height["head"], height["feet"], height["head_top_offset"])
    lap("height estimate")
    motion = scale(motion, preparer.robot_height / source_height)
    lap("scale")
    feet = list(preparer.foot_keypoint_heights)
    motion, _ = ground(motion, feet, foot_heights=list(preparer.foot_keypoint_heights.values()))
    keypoints = motion.positions[:, [motion.index_of(n) for n in preparer.mapping.target_names]]
    lap("ground, keypoints")
    vertices = mesh.mesh_vertices(keypoints, preparation.ground_grid_size, preparation.ground_grid_margin, preparation.topology_interval)
    lap("ground grid (mesh vertices)")
    simplices = mesh.frame_simplices(vertices, workers=1)
    lap("Delaunay")
    h = mesh.energy_matrices(simplices, vertices.shape[1], keypoints.shape[1], preparation.laplacian_weight)
    lap("adjacency, Laplacian, H")
    np.repeat(mesh.matrix_sqrt(h), preparation.topology_interval, axis=0)[: len(keypoints)].astype(np.float32)
    lap("square root C (mesh.matrix_sqrt, float32)")
    quats = base_orientation_targets(motion.positions, *(motion.index_of(base[k]) for k in ("pelvis", "left_hip", "right_hip", "spine")))
    np.concatenate([motion.positions[0, motion.index_of(base["pelvis"])], yaw_only(quats[0]), preparer.neutral_joints])
    lap("base orientation, q_init")
    stance_flags(motion, list(height["feet"]), preparation.stance_speed)
    lap("stance")
    return seconds


def prep(args) -> dict:
    """Per-stage CPU cost of host preparation and finishing, one core (module docstring)."""
    for variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = "1"  # one core, as in a batch worker (before numpy is imported)
    import dataclasses

    import numpy as np

    with tempfile.TemporaryDirectory() as work:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = f"{work}/cache"
        from omniretarget_jax import enable_compilation_cache

        enable_compilation_cache()
        from omniretarget_jax import from_profile, load_robot_config, with_retargeting
        from omniretarget_jax.conversion import ClipWriter
        from omniretarget_jax.data_sources import create_data_source
        from omniretarget_jax.data_sources.config import SourceConfig
        from omniretarget_jax.export import write_atomic_text, write_outputs
        from omniretarget_jax.preparation_record import PreparationRecord, record_path
        from omniretarget_jax.metrics import evaluator_from_profile
        from omniretarget_jax.metrics.device import device_quality
        from omniretarget_jax.batch import run_batch
        from omniretarget_jax.solve.buckets import stack_on_device
        from omniretarget_jax.solve.device_rows import bucket_length
        from omniretarget_jax import dataset
        import jax

        settings = {"topology_interval": args.topology_interval, "ground_grid_size": args.grid}
        profile = with_retargeting(load_robot_config(), **{k: v for k, v in settings.items() if v is not None})
        retargeter = from_profile(profile)
        evaluator = evaluator_from_profile(retargeter, profile)
        files = write_bench_clips(Path(work) / "clips", args.clips, args.frames)
        jobs = [create_data_source("smplx", path, {}) for path in files]  # as the converter reads them
        preparer = dataclasses.replace(retargeter.setup(), mesh_threads=1)
        preparer(jobs[0])  # imports, first calls

        frames = args.clips * args.frames
        total, stages = 0.0, {}
        for _ in range(args.repeats):
            started = time.process_time()
            for job in jobs:
                preparer(job)
            total += time.process_time() - started
            for job in jobs:
                for stage, s in prep_stages(preparer, job).items():
                    stages[stage] = stages.get(stage, 0.0) + s
        per_frame = lambda s: round(1e6 * s / (frames * args.repeats), 2)  # noqa: E731
        prep_table = {stage: per_frame(s) for stage, s in stages.items()}
        prep_table["sum of the stages"] = per_frame(sum(stages.values()))
        prep_table["Preparer(job), whole"] = per_frame(total)
        print(json.dumps(prep_table, indent=2), flush=True)

        quality = device_quality(retargeter, evaluator)
        items = sorted(run_batch(retargeter, jobs, quality=quality), key=lambda item: item.index)  # the solve, not timed
        results = [item.result for item in items]
        # as the converter writes them: with the clips' source, so a preparation record too
        source = SourceConfig(type="smplx", motion=None)
        record_settings = {
            "terrain_scaling": False, "robot_config": None, "robot_model": None, "penetration_resolver": None,
            "replace_cylinders_with_capsules": False,
        }
        writer = ClipWriter(
            Path(work) / "out", [Path(p.name) for p in files], profile, None, retargeter=retargeter,
            evaluator=evaluator, quality=quality.labels, source=source, input=files[0].parent,
            record_settings=record_settings,
        )
        finish = {"quality report from the device figures": 0.0, "npz write": 0.0, "JSON sidecar": 0.0, "preparation record": 0.0}
        host_report, whole = 0.0, 0.0
        for repeat in range(args.repeats):
            output = Path(work) / f"out{repeat}"  # new files every time, as the converter writes
            for index, result in enumerate(results):
                stem = dataset.output_stem(output, Path(files[index].name))
                started = time.process_time()
                write_outputs(stem, ("seed",), evaluator.model, result.qpos, result.framerate)
                npz = time.process_time()
                report = quality.labels.report(result.quality_figures, str(files[index]), result.framerate, result.scale)
                metrics = time.process_time()
                write_atomic_text(dataset.sidecar_path(stem), report.to_json(per_frame=False))
                sidecar = time.process_time()
                record = PreparationRecord.of(result.prepared, source.with_motion(files[index]), **record_settings)
                write_atomic_text(record_path(stem), record.to_json())
                ended = time.process_time()
                evaluator.evaluate(result, writer.solved_terrain(result.prepared), clip=str(files[index]))
                host_report += time.process_time() - ended
                finish["npz write"] += npz - started
                finish["quality report from the device figures"] += metrics - npz
                finish["JSON sidecar"] += sidecar - metrics
                finish["preparation record"] += ended - sidecar
            writer.output = Path(work) / f"writer{repeat}"
            started = time.process_time()
            for index, result in enumerate(results):
                writer(index, result)
            whole += time.process_time() - started
        finish_table = {stage: per_frame(s) for stage, s in finish.items()}
        finish_table["sum of the stages"] = per_frame(sum(finish.values()))
        finish_table["ClipWriter(index, result), whole"] = per_frame(whole)
        finish_table["host Evaluator.evaluate (eval; not in the converter)"] = per_frame(host_report)
        print(json.dumps(finish_table, indent=2), flush=True)

        length = bucket_length(max(r.prepared.problem.num_frames for r in results))
        stacked = stack_on_device([r.prepared.problem for r in results], length, len(results))
        qpos = np.stack([np.concatenate([r.qpos, np.repeat(r.qpos[-1:], length - len(r.qpos), 0)]) for r in results])
        qpos = jax.device_put(qpos.astype(np.float32))
        jax.block_until_ready(quality.figures(qpos, stacked))  # compiled
        cpu, wall = 0.0, 0.0
        for _ in range(args.repeats):
            started, started_wall = time.process_time(), time.perf_counter()
            jax.block_until_ready(quality.figures(qpos, stacked))
            cpu += time.process_time() - started
            wall += time.perf_counter() - started_wall
        device_table = {"CPU time (all threads)": per_frame(cpu), "wall": per_frame(wall)}
        print(json.dumps(device_table, indent=2), flush=True)

    return {
        "machine": machine(),
        "clips": f"{args.clips} clips x {args.frames} frames at 30 frames/s (bench_clips, .npy read by the smplx source), G1, flat ground",
        "settings": {k: retargeter.settings.to_flat_dict()[k] for k in settings},
        "timing": f"time.process_time() in one process, numpy single-threaded, mesh_threads=1; {args.repeats} repeats",
        "host_prepare_us_per_frame": prep_table,
        "finishing_us_per_frame (seed npz, quality sidecar, preparation record)": finish_table,
        "prepare_plus_finishing_us_per_frame": round(prep_table["Preparer(job), whole"] + finish_table["ClipWriter(index, result), whole"], 2),
        f"device_quality_figures_us_per_frame (CPU backend, {len(results)} clips in one batch)": device_table,
    }


def topology(args) -> dict:
    """Topology reuse fractions and Delaunay costs (see the module docstring)."""
    import dataclasses

    import numpy as np

    from omniretarget_jax import from_profile, load_robot_config, mesh, with_retargeting

    profile = load_robot_config()
    if args.grid is not None:
        profile = with_retargeting(profile, ground_grid_size=args.grid)
    retargeter = from_profile(profile)
    preparation = retargeter.settings.preparation
    preparer = dataclasses.replace(retargeter.setup(), mesh_threads=1)
    keypoints = [preparer(clip).problem.targets for clip in bench_clips(args.clips, args.frames)]
    num_keypoints = keypoints[0].shape[1]
    frames = [mesh.mesh_vertices(k, preparation.ground_grid_size, preparation.ground_grid_margin) for k in keypoints]

    seconds = {1: 0.0, 4: 0.0}
    for interval in seconds:
        started = time.process_time()
        for vertices in frames:
            mesh.frame_simplices(vertices[::interval], workers=1)
        seconds[interval] = time.process_time() - started
    def tetrahedra_sets(vertices):
        return [{tuple(t) for t in np.sort(s, axis=1)} for s in mesh.frame_simplices(vertices, workers=1)]

    def joggled(vertices):
        """vertices (T, V, 3) + 1e-4 x each frame's extent x one fixed uniform(-1, 1) offset per vertex."""
        offsets = np.random.default_rng(0).uniform(-1.0, 1.0, vertices.shape[1:])
        return vertices + 1e-4 * np.ptp(vertices, axis=1).max(axis=-1)[:, None, None] * offsets

    tetrahedra = [tetrahedra_sets(v) for v in frames]
    tetrahedra_joggled = [tetrahedra_sets(joggled(v)) for v in frames]

    def edges(tets):
        return {tuple(e) for t in tets for e in np.array(t)[mesh.TETRAHEDRON_EDGES]}

    def with_keypoint(tets):
        return {t for t in tets if t[0] < num_keypoints}

    def fraction(same_pair, pairs):
        return round(float(np.mean([same_pair(a, b) for a, b in pairs])), 3)

    same = {}
    for lag in (1, 2, 4, 8):
        pairs = [(a, b) for clip in tetrahedra for a, b in zip(clip[:-lag], clip[lag:])]
        pairs_joggled = [(a, b) for clip in tetrahedra_joggled for a, b in zip(clip[:-lag], clip[lag:])]
        same[f"{lag} frame(s) apart"] = {
            "tetrahedra": fraction(lambda a, b: a == b, pairs),
            "tetrahedra, fixed joggle (unique Delaunay)": fraction(lambda a, b: a == b, pairs_joggled),
            "graph (edges)": fraction(lambda a, b: edges(a) == edges(b), pairs),
            "tetrahedra with a keypoint": fraction(lambda a, b: with_keypoint(a) == with_keypoint(b), pairs),
        }
    total = sum(len(k) for k in keypoints)
    unchanged = same["1 frame(s) apart"]["tetrahedra"]
    per_frame = lambda s: round(1e6 * s / total, 1)  # noqa: E731
    quality = {"bench clips (flat ground)": interval_quality(profile, bench_clips(args.clips, args.frames), None)}
    climb = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap_climb"
    for seq in ("seq_0", "seq_1"):
        if (climb / seq).is_dir():
            from omniretarget_jax.data_sources import create_data_source

            motion = create_data_source("joint_positions", climb / seq / "joints_120fps.npy").load()
            quality[f"climb {seq} (mocap, box terrain)"] = interval_quality(
                load_robot_config(source="mocap"), [motion], climb / seq / "terrain.obj"
            )
        else:
            print(f"skipped climb {seq}: {climb / seq} is absent", flush=True)
    return {
        "machine": machine(),
        "clips": f"{args.clips} clips x {args.frames} frames at 30 frames/s (bench_clips), G1, flat ground, "
        f"{num_keypoints} keypoints + {preparation.ground_grid_size}x{preparation.ground_grid_size} ground grid",
        "timing": "time.process_time() in one process, numpy single-threaded, one thread",
        "fraction of frame pairs with the same": same,
        "delaunay_us_per_frame": {
            "topology_interval 1": per_frame(seconds[1]),
            "topology_interval 4": per_frame(seconds[4]),
            "topology_interval 1, unchanged frames skipped for free": per_frame((1.0 - unchanged) * seconds[1]),
        },
        "solution quality by topology_interval (the per-frame mesh's energy)": quality,
    }


def interval_quality(profile, motions: list, terrain_path, intervals=(1, 4, 8, 16)) -> dict:
    """For each topology_interval: the solutions' interaction-mesh energy on the per-frame mesh
    (interval 1's C), its change against interval 1, the tracking error and the preparation's
    CPU microseconds per frame (one thread, after a first call), over motions solved on
    terrain_path (None: flat)."""
    import numpy as np

    from omniretarget_jax import from_profile, with_retargeting
    from omniretarget_jax.metrics import evaluator_from_profile

    names = motions[0].target_names if hasattr(motions[0], "target_names") else None
    terrain = None if terrain_path is None else str(terrain_path)
    scaled = terrain is not None
    rows, reference = {}, None
    for interval in intervals:
        settings = with_retargeting(profile, topology_interval=interval)
        retargeter = from_profile(settings, source_target_names=names, terrain_mesh_path=terrain)
        preparer = dataclasses.replace(retargeter.setup(scaled), mesh_threads=1)
        preparer(motions[0])  # one-time set-up (terrain caches) out of the timing
        started = time.process_time()
        prepared = [preparer(m) for m in motions]
        prepare_s = time.process_time() - started
        if reference is None:  # interval 1: the per-frame mesh every solution is scored on
            evaluator = evaluator_from_profile(retargeter, settings)
            reference = [(p, retargeter.solved_terrain(p)) for p in prepared]
        figures = []
        for motion, (scored_on, terrain_of) in zip(motions, reference):
            result = retargeter.retarget(motion, enable_terrain_scaling=scaled)
            figures.append(evaluator.evaluate_motion(result.qpos, result.framerate, scored_on, terrain_of).figures)
        energy = float(np.mean([f["laplacian_energy_mean"] for f in figures]))
        frames = sum(p.problem.num_frames for p in prepared)
        rows[f"topology_interval {interval}"] = {
            "laplacian_energy_mean": round(energy, 5),
            "tracking_error_mean_cm": round(100 * float(np.mean([f["tracking_error_mean_m"] for f in figures])), 3),
            "tracking_error_max_cm": round(100 * max(f["tracking_error_max_m"] for f in figures), 2),
            "host_prepare_us_per_frame": round(1e6 * prepare_s / frames, 1),
        }
    first = rows[f"topology_interval {intervals[0]}"]["laplacian_energy_mean"]
    for row in rows.values():
        row["energy_vs_interval_1_percent"] = round(100 * (row["laplacian_energy_mean"] / first - 1), 2)
    return rows


def cpu_ms(function, count: int = 1) -> float:
    """CPU milliseconds of this process (all its threads) per call, over count calls."""
    started = time.process_time()
    for _ in range(count):
        function()
    return (time.process_time() - started) / count * 1e3


def steady_cpu_ms(function, repeats: int = 5) -> float:
    """Median CPU milliseconds of `repeats` calls after one untimed call."""
    function()
    return statistics.median(cpu_ms(function) for _ in range(repeats))


def thread_cpu_s(tid: int, ticks: int) -> float:
    """CPU seconds thread `tid` of this process has run: /proc's schedstat (nanoseconds on the
    CPU), or where that is missing stat's user and system ticks (1 / ticks s each)."""
    task = Path(f"/proc/self/task/{tid}")
    try:
        return int((task / "schedstat").read_text().split()[0]) * 1e-9
    except (OSError, ValueError, IndexError):
        fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / ticks


def python_threads_cpu_s(run, by_thread: dict | None = None) -> tuple[float, float]:
    """(CPU seconds of this process's Python threads, CPU seconds of the whole process) while
    run() runs: the main thread and every threading.Thread (executor and pool threads
    included), sampled every 20 ms from /proc (schedstat's nanoseconds where the kernel has it,
    else stat's 10-ms ticks), and a thread started meanwhile also as it ends (its
    time.thread_time() at the end of Thread.run, so that a thread that ends loses none of its
    last 20 ms); the whole process adds XLA's own threads (on the CPU backend: the solve).
    by_thread, if given, receives the Python threads' CPU seconds by name (numbers dropped:
    "Thread-6 (_program)" counts as "Thread- (_program)")."""
    import threading

    ticks = os.sysconf("SC_CLK_TCK")
    seen: dict[int, float] = {}
    names: dict[int, str] = {}
    stop = threading.Event()
    thread_run = threading.Thread.run

    def run_to_its_end(thread) -> None:
        try:
            thread_run(thread)
        finally:
            seen[thread.native_id] = max(seen.get(thread.native_id, 0.0), time.thread_time())
            names[thread.native_id] = re.sub(r"\d+", "", thread.name)

    def sample() -> None:
        for thread in threading.enumerate():
            if thread is sampler or thread.native_id is None:
                continue
            try:
                seconds = thread_cpu_s(thread.native_id, ticks)
            except OSError:
                continue
            seen[thread.native_id] = max(seen.get(thread.native_id, 0.0), seconds)
            names[thread.native_id] = re.sub(r"\d+", "", thread.name)

    def watch() -> None:
        while not stop.wait(0.02):
            sample()

    sampler = threading.Thread(target=watch, daemon=True)
    sample()
    start = dict(seen)
    started = time.process_time()
    sampler.start()
    threading.Thread.run = run_to_its_end
    try:
        run()
    finally:
        threading.Thread.run = thread_run
        sample()
        stop.set()
        sampler.join()
    whole = time.process_time() - started
    used = {tid: v - start.get(tid, 0.0) for tid, v in seen.items()}
    if by_thread is not None:
        for tid, seconds in used.items():
            by_thread[names[tid]] = round(by_thread.get(names[tid], 0.0) + seconds, 4)
    return sum(used.values()), whole


def lead_cpu_per_clip(threads: dict, threads_more: dict, added: int) -> float:
    """CPU seconds per added clip of the lead's Python threads ({name: CPU s} of a run and of a
    run of `added` more clips), the programs' build threads (batch.PROGRAM_THREAD: their
    loading, once per run, varies by more than a run's clips cost) left out."""
    from omniretarget_jax.batch import PROGRAM_THREAD

    clip_threads = lambda by_name: sum(cpu for name, cpu in by_name.items() if not name.startswith(PROGRAM_THREAD))  # noqa: E731
    return (clip_threads(threads_more) - clip_threads(threads)) / added


def converter_lead(retargeter, profile, jobs, workers: int, frames: int, work: str) -> dict:
    """The lead process's CPU per clip inside the real converter: run_batch with `workers`
    worker processes and the CLI's finishing step (ClipWriter, seed npz and sidecar) over jobs
    and over jobs four times (each after a first run that compiles); its Python threads' CPU and the
    whole process's. Per clip: the difference of the two runs over the added clips (what each
    further clip costs the lead, lead_cpu_per_clip), apart from what a run costs once (its
    set-up, the workers' start, the programs' loading)."""
    from omniretarget_jax.batch import run_batch
    from omniretarget_jax.conversion import ClipWriter
    from omniretarget_jax.metrics import evaluator_from_profile
    from omniretarget_jax.metrics.device import device_quality

    evaluator = evaluator_from_profile(retargeter, profile)
    quality = device_quality(retargeter, evaluator)  # the sidecars' figures on the device, as the CLI

    # The second run's clips: the jobs this many times, so that the added clips' lead CPU (about
    # 0.3 ms each) stands out of /proc's 10-ms ticks of each thread.
    REPEATS = 4

    def run(clips: list, name: str) -> tuple[float, float, float, float]:
        """(Python threads' CPU s, the same by thread name, the process's CPU s, wall s)."""
        names = [Path(f"clip{i:05d}.npy") for i in range(len(clips))]
        writer = ClipWriter(
            Path(work) / name, names, profile, None, retargeter=retargeter, evaluator=evaluator, quality=quality.labels
        )
        items, threads = [], {}
        started = time.perf_counter()
        python, whole = python_threads_cpu_s(
            lambda: items.extend(run_batch(retargeter, clips, workers=workers, finish=writer, quality=quality)), threads
        )
        assert all(item.error is None for item in items), [item.error for item in items if item.error]
        return python, threads, whole, time.perf_counter() - started

    run(jobs, "converter_compile")
    python, threads, whole, wall = run(jobs, "converter_once")
    python2, threads2, whole2, wall2 = run(jobs * REPEATS, f"converter_{REPEATS}_times")
    added = (REPEATS - 1) * len(jobs)
    per_clip = lead_cpu_per_clip(threads, threads2, added)
    return {
        "workers": workers,
        "clips": f"{len(jobs)}, then {REPEATS * len(jobs)}",
        # the programs' loading (their own threads, once per run) left out of the difference
        "lead_python_threads_cpu_ms_per_clip": round(per_clip * 1e3, 3),
        "lead_python_threads_cpu_ms_per_clip_by_thread": {
            name: round((threads2.get(name, 0.0) - threads.get(name, 0.0)) / added * 1e3, 3) for name in sorted({*threads, *threads2})
        },
        "lead_python_threads_cpu_s_by_thread (the two runs)": [threads, threads2],
        "lead_python_threads_cpu_s_once_per_run": round(python - per_clip * len(jobs), 2),
        "lead_python_threads_cpu_ms_per_clip (run of the first clips, once-per-run costs included)": round(python / len(jobs) * 1e3, 3),
        "lead_process_cpu_ms_per_clip (with XLA's threads: the solve on the CPU backend)": round((whole2 - whole) / added * 1e3, 3),
        "wall_s": [round(wall, 2), round(wall2, 2)],
        "frames_per_s": round(REPEATS * len(jobs) * frames / wall2, 1),
    }


def host_bound(lead_ms_per_clip: float, host_us_per_frame: float | None, frames: int, cores: int) -> dict:
    """Predicted end-to-end frames/s bound of a host of `cores` cores: min(the lead's bound,
    frames / lead CPU per clip; the workers' bound, (cores - 1) * 1e6 / host us per frame
    (preparation + finishing, bench.py prep's prepare_plus_finishing_us_per_frame)). A lead CPU
    per clip of 0 or less (the difference of two runs, lost in the machine's noise) gives no
    lead bound (None)."""
    lead = frames / lead_ms_per_clip * 1e3 if lead_ms_per_clip > 0 else None
    workers = None if host_us_per_frame is None else (cores - 1) * 1e6 / host_us_per_frame
    known = [bound for bound in (lead, workers) if bound is not None]
    return {
        "cores": cores,
        "lead_bound_frames_per_s": None if lead is None else round(lead),
        "workers_bound_frames_per_s": None if workers is None else round(workers),
        "end_to_end_bound_frames_per_s": round(min(known)) if known else None,
    }


def lead(args) -> dict:
    """The lead process's CPU per clip by stage (see the module docstring)."""
    import pickle

    with tempfile.TemporaryDirectory() as work:
        import jax

        from omniretarget_jax import from_profile, load_robot_config
        from omniretarget_jax import batch as engine
        from omniretarget_jax import workers
        from omniretarget_jax.conversion import ClipWriter
        from omniretarget_jax.cores import usable_cores
        from omniretarget_jax.data_sources import create_data_source
        from omniretarget_jax.metrics import evaluator_from_profile
        from omniretarget_jax.solve.buckets import stack_on_device
        from omniretarget_jax.solve.device_rows import bucket_length
        from omniretarget_jax.cache import model_digest

        profile = load_robot_config()
        started = time.process_time()
        retargeter = from_profile(profile)
        setup_retargeter = time.process_time() - started
        started = time.process_time()
        evaluator = evaluator_from_profile(retargeter, profile)
        setup_evaluator = time.process_time() - started

        files = write_bench_clips(Path(work) / "clips", args.clips, args.frames)
        names = [Path(path.name) for path in files]
        jobs = [create_data_source("smplx", path, {}) for path in files]
        preparer = dataclasses.replace(retargeter.setup(), mesh_threads=1)
        lead_prepare = cpu_ms(lambda: preparer(jobs[0]), 3)
        writer = ClipWriter(Path(work) / "out", names, profile, None, ("seed",), 50, 30.0, retargeter, evaluator)

        folder = tempfile.mkdtemp(prefix="bench-clips-", dir=workers.clip_file_folder())
        paths = [f"{folder}/{i}.pkl" for i in range(len(jobs))]
        with workers.WorkerPool(1, preparer, workers.Finisher(preparer, writer), [ClipWriter.__module__]) as pool:
            pool.map(workers.prepare_in_worker, [(jobs[0],)], 1)  # the worker is up
            per_job = workers.CLIPS_PER_JOB  # clips per worker job, as run_batch sends them
            receive = time.process_time()
            prepared = pool.map(workers.prepare_in_worker, list(zip(jobs, paths)), per_job)
            receive = (time.process_time() - receive) / len(jobs) * 1e3
            assert all(isinstance(clip, workers.ClipOnFile) for clip in prepared), prepared

            length = bucket_length(max(p.problem.num_frames for p in prepared))
            solver = engine.BatchSolver(retargeter.keypoints, retargeter.params, retargeter.scene, lambda: model_digest(retargeter.model))
            batch = len(prepared)
            problems = [p.problem for p in prepared]
            stages = {"stack_on_device": steady_cpu_ms(lambda: jax.block_until_ready(stack_on_device(problems, length, batch))) / batch}
            outputs = jax.block_until_ready(solver.launch(prepared, length, batch))
            stages["device_get"] = steady_cpu_ms(lambda: jax.device_get(outputs)) / batch
            qpos, diagnostics, figures = jax.device_get(outputs)
            solved = engine.Solved(list(enumerate(prepared)), qpos, diagnostics, figures)
            stages["write_solved"] = steady_cpu_ms(lambda: workers.write_solved(f"{folder}/solved", solved)) / batch
            _, rows = workers.write_solved(f"{folder}/solved", solved)
            stages["pickle finishing arguments"] = statistics.median(
                steady_cpu_ms(lambda: pickle.dumps((i, r, path, None)), 3) for i, (r, path) in enumerate(zip(rows, paths))
            )
            pool.map(workers.finish_in_worker, [(0, rows[0], None, workers.read_clip(paths[0]))], 1)  # set up
            hand_over = time.process_time()
            calls = [(i, r, path, None) for i, (r, path) in enumerate(zip(rows, paths))]
            finished = pool.map(workers.finish_in_worker, calls, per_job)
            assert all(isinstance(outcome, dict) for outcome in finished), finished
            hand_over = (time.process_time() - hand_over) / batch * 1e3
            woken = cpu_ms(lambda: (pool.wake(), pool.arrived(None)), 1000)
        shutil.rmtree(folder)

        leaves = jax.tree.leaves(outputs)
        solved = cpu_ms(lambda: all(leaf.is_ready() for leaf in leaves), 1000)
        wake_ups_per_clip = woken / batch + 2 * solved / workers.CLIPS_PER_JOB
        converter = converter_lead(retargeter, profile, jobs, max(2, usable_cores()), args.frames, work)
        print(json.dumps(converter, indent=2), flush=True)

    per_clip = {
        "receive a prepared clip from a worker (pool, pipe, its ClipOnFile)": receive,
        "stack_on_device (problem rows read from the clip files, transfer; per clip of the batch)": stages["stack_on_device"],
        "device_get (per clip of the batch)": stages["device_get"],
        "write_solved (the solved batch's arrays, once; per clip)": stages["write_solved"],
        "hand over to a finishing worker (pool, pickling, pipe)": hand_over,
        "  of which pickling the finishing arguments": stages["pickle finishing arguments"],
        "one wake-up (a solved batch's wake() and the pool's wait ending)": woken,
        "one solved()": solved,
        "wake-ups per clip (one a batch; solved() twice a job of CLIPS_PER_JOB clips)": wake_ups_per_clip,
    }
    prep_file = Path("benchmarks/prep_cpu.json")
    host_us = json.loads(prep_file.read_text())["prepare_plus_finishing_us_per_frame"] if prep_file.exists() else None
    measured = converter["lead_python_threads_cpu_ms_per_clip"]
    bound = host_bound(measured, host_us, args.frames, 16)
    if bound["lead_bound_frames_per_s"] is None:
        print(f"the lead's CPU per added clip came out {measured} ms (noise): no lead bound; run again on a quieter machine", flush=True)
    if bound["end_to_end_bound_frames_per_s"] is not None:
        print(f"predicted end-to-end bound, 16 cores: {bound['end_to_end_bound_frames_per_s']:,} frames/s", flush=True)
    total = receive + stages["stack_on_device"] + stages["device_get"] + stages["write_solved"] + hand_over + wake_ups_per_clip
    return {
        "machine": machine(),
        "clips": f"{args.clips} clips x {args.frames} frames (bench_clips), one batch of {batch} padded to {length} frames, G1 default profile",
        "lead_cpu_ms_per_clip": {k: round(v, 3) for k, v in per_clip.items()},
        "lead_cpu_ms_per_clip_total (receive, stack_on_device, device_get, write_solved, hand over, wake-ups)": round(total, 3),
        "lead_frames_per_s_bound (frames per clip / total)": round(args.frames / total * 1e3),
        "converter (run_batch with worker processes and ClipWriter, second run)": converter,
        "host_us_per_frame (benchmarks/prep_cpu.json prepare_plus_finishing_us_per_frame)": host_us,
        "predicted_bound_16_cores": bound,
        "once per run": {
            "from_profile_cpu_s": round(setup_retargeter, 2),
            "evaluator_cpu_s": round(setup_evaluator, 2),
            "a clip prepared by the lead (while the workers start), cpu_ms": round(lead_prepare, 1),
        },
        "payload_bytes": {
            "clip file": len(pickle.dumps(prepared[0], protocol=pickle.HIGHEST_PROTOCOL)),
            "from a worker (pipe)": len(pickle.dumps(paths[0])),
            "finishing arguments to a worker (pipe)": len(pickle.dumps((0, rows[0], paths[0], None))),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", choices=["core", "batch", "terrain", "quality", "objects", "prep", "topology", "lead"])
    parser.add_argument("--output", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--clips", type=int, default=64)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--loop-clips", type=int, default=64, help="clips in the one-clip loop baseline")
    parser.add_argument("--sweep", type=lambda s: [int(x) for x in s.split(",")], default=[1, 4, 16, 64])
    parser.add_argument("--topology-interval", type=int, default=None, help="default: the profile's")
    parser.add_argument("--grid", type=int, default=None, help="default: the profile's")
    parser.add_argument("--resolver", default=None, help="penetration resolver (default: the profile's)")
    parser.add_argument(
        "--sweep-resolvers", type=lambda s: [x for x in s.split(",") if x], default=[],
        help="more penetration resolvers for the device-solve sweep",
    )
    args = parser.parse_args()
    modes = {
        "core": core, "batch": batch, "terrain": terrain, "quality": quality, "objects": objects,
        "prep": prep, "topology": topology, "lead": lead,
    }
    figures = modes[args.mode](args)
    import jax

    output = args.output or Path(f"benchmarks/{args.mode}_{jax.default_backend()}.json")
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
