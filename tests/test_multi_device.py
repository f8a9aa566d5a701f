"""The batch engine on several devices: four host CPU devices stand in for GPUs. On the small
test humanoid (conftest.py): the sharding does not depend on the robot."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

SCRIPT = r"""
FIGURES = ("tracking_error_mean_m", "laplacian_energy_max", "penetration_max_depth_m", "self_penetration_max_depth_m")
import json, sys
import jax
import numpy as np
from omniretarget_jax import demo_motion, from_profile, load_robot_config
from omniretarget_jax.batch import run_batch
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.metrics.device import device_quality
assert jax.local_device_count() == 4, jax.devices()
profile = load_robot_config(sys.argv[1])
retargeter = from_profile(profile)
quality = device_quality(retargeter, evaluator_from_profile(retargeter, profile))
clips = [demo_motion(duration=d) for d in (2.0, 2.05, 1.9)]
items = sorted(run_batch(retargeter, clips, workers=0, quality=quality), key=lambda item: item.index)
results = [item.result for item in items]
figures = [{k: float(r.quality_figures[k]) for k in FIGURES} for r in results]
print(json.dumps([[r.qpos.tolist() for r in results], figures]))
"""


def test_clips_sharded_over_four_devices_match_one_device(small_profile, small_retargeter):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    command = [sys.executable, "-c", SCRIPT, small_profile.profile_path]
    completed = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    qpos, figures = json.loads(completed.stdout.strip().splitlines()[-1])
    from omniretarget_jax import demo_motion
    from omniretarget_jax.metrics import evaluator_from_profile
    from omniretarget_jax.metrics.device import device_quality

    for clip, q in zip([demo_motion(duration=d) for d in (2.0, 2.05, 1.9)], qpos):
        np.testing.assert_allclose(np.asarray(q)[:, 7:], small_retargeter.retarget(clip).qpos[:, 7:], rtol=0, atol=1e-4)
    # the device quality figures of the sharded batch, against one device's report
    evaluator = evaluator_from_profile(small_retargeter, small_profile)
    quality = device_quality(small_retargeter, evaluator)
    for clip, q, row in zip([demo_motion(duration=d) for d in (2.0, 2.05, 1.9)], qpos, figures):
        report = evaluator.evaluate(small_retargeter.result_from(np.asarray(q), {}, small_retargeter.prepare(clip)))
        assert quality.labels.settings["evaluated_on"].startswith("device")
        for name in ("tracking_error_mean_m", "laplacian_energy_max", "penetration_max_depth_m"):
            assert row[name] == pytest.approx(report.figures[name], rel=1e-3, abs=2e-3), name
