"""The dataset converter's timeline, and its speed against another checkout's.

    python scripts/converter_timeline.py --clips 4096 --output benchmarks/converter_timeline_gpu.json
    python scripts/converter_timeline.py --clips 4096 --code ../other-checkout   # its package instead

Writes bench clips (bench.py's bench_clips, 300 frames) and runs `batch_main` over them three
times (--runs) with one fresh compilation cache: a first run (compiling), then two with the
programs on disk. Each run reports frames/s and a timeline in seconds from batch_main's start:
the clip list ready (run_batch called), each batch handed to the Launcher, its stacking's start
and end in the stacking thread (BatchSolver.stack: stack, transfer), its dispatch's start and
end in the launch thread (BatchSolver.solve: program, call, the wait), each solved batch
collected, each program's build (compiled or loaded), the first prepare and finish job back
from the workers and the workers' set-up written; the lead process's CPU seconds, and its
Python threads' by name (bench.python_threads_cpu_s). --sweep N,M,...: the device solve alone
at those batch sizes afterwards.

--code DIR runs DIR's omniretarget_jax instead (run from inside DIR, so that the workers' fork
server, which imports from its working folder, imports DIR's package too); the timeline then
needs DIR's batch engine to have the same names (Launcher, BatchSolver), else frames/s only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path


def instrument(engine, events: list, start: list) -> None:
    """Wrap engine's (omniretarget_jax.batch) run_batch, Launcher.launch, BatchSolver.stack and
    BatchSolver.solve (or BatchSolver.launch, where a checkout has no stack step), Launcher.collect, BatchSolver._once (a program built or loaded), WorkerPool.arrived (jobs
    back from the workers) and HostWorkers.set_preparer and set_up (the workers' set-up
    written) so that each appends (s since start[0], thread, event, details) to
    events."""

    def mark(name: str, **details) -> None:
        events.append((round(time.perf_counter() - start[0], 3), threading.current_thread().name, name, details))

    # the launch thread's call: BatchSolver.solve where the stacking is a step of its own
    # (BatchSolver.stack, in the stacking thread), else BatchSolver.launch (stack and solve)
    split = hasattr(engine.BatchSolver, "stack") and hasattr(engine.BatchSolver, "solve")
    dispatched = "solve" if split else "launch"
    run_batch, launch, collect = engine.run_batch, engine.Launcher.launch, engine.Launcher.collect
    dispatch, stack = getattr(engine.BatchSolver, dispatched), getattr(engine.BatchSolver, "stack", None)
    once, arrived = getattr(engine.BatchSolver, "_once", None), getattr(engine.WorkerPool, "arrived", None)

    def timed_run_batch(*args, **kwargs):
        mark("clip list ready (run_batch)")
        yield from run_batch(*args, **kwargs)
        mark("run_batch ends")

    def timed_launch(self, clips, length):
        mark("batch handed to the launcher", clips=len(clips))
        return launch(self, clips, length)

    def timed_dispatch(self, *args):
        details = {"clips": len(args[0]), "lanes": args[2]} if len(args) == 3 else {"lanes": len(args[0].valid)}
        mark("dispatch starts", **details)
        outputs = dispatch(self, *args)
        mark("dispatch returns")
        return outputs

    def timed_stack(self, problems, length, batch):
        mark("stacking starts", clips=len(problems), lanes=batch)
        stacked = stack(self, problems, length, batch)
        mark("batch stacked")
        return stacked

    def timed_collect(self, *args, **kwargs):
        for solved in collect(self, *args, **kwargs):
            mark("solved batch collected", clips=len(solved.clips))
            yield solved

    def timed_once(self, key, build):
        def timed_build():
            mark("program build starts", program=key[0])
            program = build()
            mark("program ready", program=key[0])
            return program

        return once(self, key, timed_build)

    def timed_arrived(self, timeout):
        jobs = arrived(self, timeout)
        for kind in {tag[0] for tag, _ in jobs} - {e[3].get("job") for e in events}:
            mark("first worker job of its kind arrived", job=kind)
        return jobs

    def timed_method(cls, name: str, event: str) -> None:
        method = getattr(cls, name, None)
        if method is None:
            return

        def timed(self, *args, **kwargs):
            outcome = method(self, *args, **kwargs)
            mark(event)
            return outcome

        setattr(cls, name, timed)

    from omniretarget_jax.workers import HostWorkers

    timed_method(HostWorkers, "set_preparer", "workers' preparer written")
    timed_method(HostWorkers, "set_up", "workers' set-up written")
    if once is not None:
        engine.BatchSolver._once = timed_once
    if arrived is not None:
        engine.WorkerPool.arrived = timed_arrived
    engine.run_batch = timed_run_batch
    engine.Launcher.launch, engine.Launcher.collect = timed_launch, timed_collect
    setattr(engine.BatchSolver, dispatched, timed_dispatch)
    if split:
        engine.BatchSolver.stack = timed_stack


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=256)
    parser.add_argument("--code", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument("--runs", type=int, default=3, help="runs of batch_main (the first compiles)")
    parser.add_argument("--sweep", type=lambda s: [int(x) for x in s.split(",")], default=[])
    parser.add_argument("--output", type=Path, default=None)
    parser.add_argument("flags", nargs="*", help="more batch flags, after --")
    args = parser.parse_args()
    code = args.code.resolve()
    sys.path[:0] = [str(code), str(Path(__file__).resolve().parent)]
    os.chdir(code)
    import numpy as np

    import bench
    import omniretarget_jax
    from omniretarget_jax import batch as engine

    events, start = [], [0.0]
    timed = all(hasattr(engine, name) for name in ("Launcher", "BatchSolver"))
    if timed:
        instrument(engine, events, start)
    result = {"machine": bench.machine(), "package": omniretarget_jax.__file__, "clips": args.clips, "frames": 300}
    with tempfile.TemporaryDirectory() as work:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = f"{work}/cache"
        from omniretarget_jax.cli.batch import batch_main

        inputs, profile = bench.converter_inputs(Path(work), args.clips, 300, {})
        flags = ["--input", str(inputs), "--robot-config", str(profile), *args.flags]
        for run in ("first", "second", "third", "fourth")[: args.runs]:
            events.clear()
            start[0], codes, threads = time.perf_counter(), [], {}
            python, whole = bench.python_threads_cpu_s(lambda: codes.append(batch_main([*flags, "--output", f"{work}/out_{run}"])), threads)
            wall = time.perf_counter() - start[0]
            assert codes == [0]
            result[f"{run} run"] = {
                "frames_per_s": round(args.clips * 300 / wall),
                "wall_s": round(wall, 2),
                "lead_cpu_s": {"process": round(whole, 1), "python threads": round(python, 1), "by thread": threads},
                "timeline": list(events),
            }
            print(f"{run} run: {args.clips * 300 / wall:,.0f} frames/s", flush=True)
            if args.output:  # each run's figures kept as soon as they exist
                args.output.write_text(json.dumps(result, indent=1) + "\n")
        if args.sweep:
            import jax

            from omniretarget_jax import from_profile, load_robot_config
            from omniretarget_jax.solve.device_rows import bucket_length

            retargeter = from_profile(load_robot_config(profile))
            clips = sorted(inputs.iterdir())[: min(256, args.clips)]
            prepared = [item.result.prepared for item in engine.run_batch(retargeter, [np.load(p) for p in clips])]
            length = bucket_length(max(p.problem.num_frames for p in prepared))
            solver = engine.BatchSolver(retargeter.keypoints, retargeter.params, retargeter.scene)
            result["device_solve_frames_per_s_by_batch_size"] = {}
            for size in args.sweep:
                group = (prepared * (size // len(prepared) + 1))[:size]
                jax.block_until_ready(solver.launch(group, length, size))
                started = time.perf_counter()
                jax.block_until_ready(solver.launch(group, length, size))
                rate = size * 300 / (time.perf_counter() - started)
                result["device_solve_frames_per_s_by_batch_size"][str(size)] = round(rate)
                print(f"device solve, batch {size}: {rate:,.0f} frames/s", flush=True)
    text = json.dumps(result, indent=1)
    if args.output:
        args.output.write_text(text + "\n")
    else:
        print(text)


if __name__ == "__main__":
    main()
