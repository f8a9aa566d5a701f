"""The batch command as a user runs it: `python -m omniretarget_jax batch` in a fresh process
per run, timed from the process's start (imports, the workers' fork server, program loading
included), over bench clips (bench.py's converter_inputs: 300 frames, the shipped G1 profile).

    python scripts/converter_cli.py --clips 4096 --output benchmarks/converter_cli_gpu.json

Three runs (--runs) with one fresh compilation cache: the first compiles, the others load the
programs from disk. Each run: its wall seconds, frames/s from those, its exit status and the
command's own summary lines.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

USER_ENVIRONMENT = dict(os.environ)  # the runs' environment, before this process's below
os.environ["JAX_PLATFORMS"] = "cpu"  # this process only writes the clips: no accelerator memory taken
sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench  # noqa: E402

MACHINE = "import jax, os, platform; d = jax.devices()[0]; print(f'{platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__} on {d.device_kind} x{jax.device_count()}')"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clips", type=int, default=64)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--output", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        inputs, profile = bench.converter_inputs(work, args.clips, args.frames, {})
        environment = dict(USER_ENVIRONMENT, JAX_COMPILATION_CACHE_DIR=str(work / "cache"))
        runs = []
        for run in range(args.runs):
            command = [sys.executable, "-m", "omniretarget_jax", "batch", "--input", str(inputs),
                       "--robot-config", str(profile), "--output", str(work / f"out_{run}")]  # fmt: skip
            started = time.perf_counter()
            done = subprocess.run(command, env=environment, capture_output=True, text=True)
            wall = time.perf_counter() - started
            summary = [line for line in done.stdout.splitlines() if line.startswith(("done:", "quality:"))]
            runs.append({
                "run": run, "exit_status": done.returncode, "wall_s": round(wall, 2),
                "frames_per_s (from process start)": round(args.clips * args.frames / wall, 1),
                "summary": summary or done.stderr.splitlines()[-5:],
            })  # fmt: skip
            print(json.dumps(runs[-1]), flush=True)
    machine = subprocess.run([sys.executable, "-c", MACHINE], env=USER_ENVIRONMENT, capture_output=True, text=True).stdout.strip()
    result = {"machine": machine, "clips": f"{args.clips} x {args.frames} frames (bench_clips), G1 default profile", "runs": runs}
    if args.output:
        args.output.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
