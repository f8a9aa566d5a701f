"""The device quality figures (metrics/device.py) against the host Evaluator's report on the
demo clip (flat ground), their independence of padding, and the batch engine's figures
program. The shipped climbing clips, whole on their boxes, are compared in test_real_clips.py.

Tolerances and the comparison (each clip as solved and sunk 3 cm into the ground, so that
there is a terrain penetration to compare): quality_tolerances.py.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from quality_tolerances import SUPPORT_ERROR, check, device_figures
from robot_tracking import G1_PROFILE, clip_errors

from omniretarget_jax.demo import t_pose
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.metrics.device import device_quality
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.solve.buckets import stack_on_device
from omniretarget_jax.solve.device_rows import bucket_length


@pytest.fixture(scope="module")
def demo(g1_retargeter):
    """(DeviceQuality, Evaluator, the session's 2 s demo-clip result) of the shipped G1."""
    evaluator = evaluator_from_profile(g1_retargeter, load_robot_config(G1_PROFILE))
    result, _ = clip_errors(G1_PROFILE, "demo")
    return device_quality(g1_retargeter, evaluator), evaluator, result


def test_device_figures_of_the_demo_clip_are_the_host_reports(demo):
    quality, evaluator, result = demo
    check(quality, evaluator, result, None, "demo", SUPPORT_ERROR)
    assert quality.labels.settings["evaluated_on"].startswith("device")


def test_padded_frames_do_not_change_the_figures(demo, g1_retargeter):
    """The demo clip alone in its 64-frame bucket, and in a 96-frame batch beside a 90-frame
    clip with its padded frames 1 rad (and 1 m) away: the same figures."""
    quality, _, result = demo
    still = g1_retargeter.prepare(t_pose(num_frames=90))
    longer = type(result)(
        qpos=np.tile(np.asarray(still.problem.q_init), (90, 1)), framerate=result.framerate, scale=still.scale,
        joint_names=result.joint_names, diagnostics={}, prepared=still, timings={},
    )  # fmt: skip
    (alone,) = device_figures(quality, [result], padding=1.0)
    together, other = device_figures(quality, [result, longer], length=96, padding=1.0)
    assert int(together["frames"]) == len(result.qpos) and int(other["frames"]) == 90
    for name, value in alone.items():
        np.testing.assert_allclose(together[name], value, rtol=1e-5, atol=1e-6, err_msg=name)
    report = quality.labels.report(together, "demo", result.framerate, result.scale)
    assert report.figures["joint_speed_peak_rad_s"] < 10.0 and report.figures["joint_limit_violations"] == 0


def test_the_batch_engine_keeps_the_figures_program_and_warms_it_beside_the_solver(demo, g1_retargeter):
    """BatchSolver's figures program is kept on disk (a jax.export file, as the solver's) and
    gives the jitted figures; warm_up builds it in a thread of its own, while the solver's
    program is still being built."""
    import threading

    from omniretarget_jax.batch import BatchSolver
    from omniretarget_jax.solve.buckets import problem_spec_like
    from omniretarget_jax.cache import cache_folder, model_digest

    quality, _, result = demo
    r = g1_retargeter
    solver = BatchSolver(r.keypoints, r.params, r.scene, model_digest(r.model), quality)
    length = bucket_length(len(result.qpos))
    spec = problem_spec_like(result.prepared.problem, 2, length)
    release = threading.Event()
    building = solver._once

    def slow_solver_build(key, build):
        if key[0] == "solve":
            release.wait(120)
        return building(key, build)

    solver._once = slow_solver_build
    solver.warm_up(spec)
    deadline = threading.Event()
    for _ in range(600):  # the figures program, built while the solver's waits
        future = solver.programs.get(("figures", spec.targets.shape))
        if future is not None and future.done():
            break
        deadline.wait(0.2)
    built_beside = future is not None and future.done() and not release.is_set()
    release.set()
    assert built_beside, "the figures program was not built while the solver's was"
    assert list((cache_folder() / "programs").glob("batch_figures-*.jaxexport"))
    stacked = stack_on_device([result.prepared.problem] * 2, length, 2)
    qpos = np.zeros((2, length, result.qpos.shape[1]), np.float32)
    qpos[:, : len(result.qpos)] = result.qpos
    qpos[:, len(result.qpos) :] = result.qpos[-1]
    kept = future.result()(quality.model, quality.grid, jnp.asarray(qpos), stacked)
    jitted = quality.figures(jnp.asarray(qpos), stacked)
    for name, value in jitted.items():
        np.testing.assert_allclose(np.asarray(kept[name]), np.asarray(value), rtol=1e-6, atol=1e-7, err_msg=name)


def test_run_once_runs_the_kept_programs_without_solver_iterations(demo, g1_retargeter):
    """BatchSolver.run_once (the warm-up's first call of the programs, on an accelerator) runs
    the solver on zeros with no Gauss-Newton iteration and the figures program after it; the
    same program then solves a batch with the solver's own iterations."""
    from omniretarget_jax.batch import BatchSolver
    from omniretarget_jax.cache import model_digest
    from omniretarget_jax.solve.buckets import problem_spec_like

    quality, _, result = demo
    r = g1_retargeter
    solver = BatchSolver(r.keypoints, r.params, r.scene, model_digest(r.model), quality)
    length = bucket_length(len(result.qpos))
    spec = problem_spec_like(result.prepared.problem, 2, length)
    qpos, diagnostics, figures = solver.run_once(spec)
    assert qpos.shape == (2, length, result.qpos.shape[1]) and figures is not None
    assert not np.asarray(diagnostics["accepted"]).any()
    _, solved, _ = solver.solve(stack_on_device([result.prepared.problem] * 2, length, 2))
    assert np.asarray(solved["accepted"]).any()
    assert [key[0] for key in solver.programs] == ["solve", "figures"]  # the same two programs


def test_the_set_up_puts_its_arrays_on_the_device_without_compiling():
    """A retargeter and its device figures' model put their host arrays on the device as they
    are (jax.device_put), without a conversion program per array: on a GPU each costs a
    compilation in the lead's set-up."""
    import jax
    from jax._src import monitoring

    from omniretarget_jax import from_profile

    jax.clear_caches()  # programs of the same shapes built before would not be built again
    lowered = []

    def listener(event: str, seconds: float, **_) -> None:
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            lowered.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        retargeter = from_profile(load_robot_config(G1_PROFILE))
        device_quality(retargeter, evaluator_from_profile(retargeter, load_robot_config(G1_PROFILE)))
    finally:
        monitoring.unregister_event_duration_listener(listener)
    assert not lowered, f"{len(lowered)} programs lowered in the set-up"
