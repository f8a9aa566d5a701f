"""The batch engine on several devices: four host CPU devices stand in for GPUs. On the small
test humanoid (conftest.py): the sharding does not depend on the robot."""

import json
import os
import subprocess
import sys

import numpy as np

SCRIPT = r"""
import json, sys
import jax
import numpy as np
from omniretarget_jax import demo_motion, from_profile
assert jax.local_device_count() == 4, jax.devices()
retargeter = from_profile(json.loads(sys.argv[1]))
clips = [demo_motion(duration=d) for d in (2.0, 2.05, 1.9)]
results = retargeter.retarget_batch(clips, workers=0)
print(json.dumps([r.qpos.tolist() for r in results]))
"""


def test_clips_sharded_over_four_devices_match_one_device(small_profile, small_retargeter):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    command = [sys.executable, "-c", SCRIPT, json.dumps(small_profile)]
    completed = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    sharded = [np.asarray(q) for q in json.loads(completed.stdout.strip().splitlines()[-1])]
    from omniretarget_jax import demo_motion

    for clip, q in zip([demo_motion(duration=d) for d in (2.0, 2.05, 1.9)], sharded):
        np.testing.assert_allclose(q[:, 7:], small_retargeter.retarget(clip).qpos[:, 7:], rtol=0, atol=1e-4)
