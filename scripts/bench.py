"""Benchmark of the one-clip retargeter: G1, flat ground, the demo clip at 30 frames/s.

    python scripts/bench.py [--output benchmarks/core_cpu.json] [--repeats 5]

Measures, in one run:
- compile time: the first retarget() with an empty compilation cache (a fresh temporary one);
- frames/s after compilation: retarget() end to end (host preparation + solve) and solve alone,
  median of --repeats runs;
- the CLI started twice as a subprocess sharing one compilation cache: seconds before its solve
  starts ("ready to solve after"), the second run being the one that loads cached programs;
- peak resident memory of this process.
Results are written as JSON to --output and printed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", type=Path, default=Path("benchmarks/core_cpu.json"))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as cache_dir, tempfile.TemporaryDirectory() as out_dir:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = cache_dir
        import jax

        from omniretarget_jax import demo_motion, from_profile, load_robot_config

        retargeter = from_profile(load_robot_config())
        motion = demo_motion()
        started = time.perf_counter()
        first = retargeter.retarget(motion)
        first_call = time.perf_counter() - started

        end_to_end, solve_only = [], []
        for _ in range(args.repeats):
            started = time.perf_counter()
            result = retargeter.retarget(motion)
            end_to_end.append(time.perf_counter() - started)
            solve_only.append(result.timings["solve"])
        frames = len(result.qpos)

        cli_cold = cli_ready_seconds(cache_dir + "/cli", out_dir)
        cli_warm = cli_ready_seconds(cache_dir + "/cli", out_dir)

    figures = {
        "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.processor() or platform.platform()}",
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "clip": f"demo clip, {frames} frames at {result.framerate:g} frames/s, G1, flat ground",
        "first_call_s (compile + prepare + solve, empty cache)": round(first_call, 2),
        "frames_per_s_end_to_end (median)": round(frames / statistics.median(end_to_end), 1),
        "frames_per_s_solve_only (median)": round(frames / statistics.median(solve_only), 1),
        "host_prepare_s (median, overlapped with nothing after compile)": round(
            statistics.median(e - s for e, s in zip(end_to_end, solve_only)), 3
        ),
        "cli_ready_to_solve_s (first run, empty cache)": cli_cold,
        "cli_ready_to_solve_s (second run, cached)": cli_warm,
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "reference (shared/METHOD.md, 2-core CPU)": "6 to 8 frames/s",
        "first_clip_mean_energy": float(first.diagnostics["energy"].mean()),
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(figures, indent=2) + "\n")
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    main()
