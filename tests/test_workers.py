"""The host workers load no JAX or trimesh: their modules (cores.WORKER_MODULES) and every
preparation and finishing step of the converter's default path run without them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from worker_probe import HEAVY, HeavyModules

from omniretarget_jax import demo_motion
from omniretarget_jax.batch import run_batch
from omniretarget_jax.conversion import ClipWriter
from omniretarget_jax.cores import WORKER_MODULES


def test_the_workers_modules_import_no_jax():
    script = f"import json, sys\nfor m in {WORKER_MODULES!r}: __import__(m)\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    loaded = set(json.loads(done.stdout))
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_the_workers_prepare_and_finish_clips_without_jax(small_retargeter, small_profile, tmp_path):
    """run_batch with two worker processes and the converter's finishing step (ClipWriter, its
    sidecars from the device's figures): each clip is prepared, written and reported in a worker
    that has imported none of HEAVY (nor GLFW, MuJoCo's OpenGL back end, nor tyro) and has not
    loaded the robot's model (0.13 s and 78 MB a worker for the G1; the seed npz needs only the
    joint names)."""
    from omniretarget_jax.metrics import evaluator_from_profile
    from omniretarget_jax.metrics.device import device_quality

    paths = []
    for i, duration in enumerate((2.0, 2.1, 1.9)):
        paths.append(tmp_path / f"clip{i}.npy")
        np.save(paths[-1], demo_motion(duration=duration).positions)
    evaluator = evaluator_from_profile(small_retargeter, small_profile)
    quality = device_quality(small_retargeter, evaluator)
    writer = ClipWriter(
        tmp_path / "out", [Path(p.name) for p in paths], small_profile, None, ("seed",), 50, 30.0,
        small_retargeter, evaluator, quality=quality.labels,
    )  # fmt: skip
    items = list(run_batch(small_retargeter, paths, workers=2, max_batch=2, finish=HeavyModules(writer), quality=quality))
    assert [item.error for item in items] == [None] * 3
    for item in items:
        written, heavy, model_loaded = item.finished
        assert heavy == [] and not model_loaded and written["frames"] > 0, item.finished
    assert len(list((tmp_path / "out").glob("*_retargeted.npz"))) == 3
