"""Tolerances of the device quality figures (metrics/device.py) against the host Evaluator's
report, shared by test_device_quality.py, test_real_clips.py and the converter tests: counts
and labels equal; tracking, energy, joint and foot figures within float32 round-off; terrain
penetration depth within SUPPORT_ERROR on flat ground and TERRAIN_MESH_DEPTH on the climbing
boxes; self-penetration depth (the sphere model against MuJoCo's geoms) within SELF_DEPTH.
check() compares one result's reports as solved and sunk SINK into the ground.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from omniretarget_jax.solve.buckets import stack_on_device
from omniretarget_jax.solve.device_rows import bucket_length

SUPPORT_ERROR = 0.0015  # m: the support-point subset's lowest point on flat ground (1.3 mm for G1)
TERRAIN_MESH_DEPTH = 0.002  # m: subset points against the host's 1 cm surface samples on the boxes (measured on the whole climbing clips sunk 3 cm: 1.3e-7)
SELF_DEPTH = 0.01  # m: spheres against the collision geoms
SINK = 0.03  # m: check()'s second comparison, the robot lowered into the ground

EXACT = (
    "stance_frames_left", "stance_frames_right", "contact_frames", "joint_limit_violations",
    "joint_limit_worst_joint", "joint_speed_violations", "joint_acceleration_violations",
    "joint_speed_peak_joint", "joint_acceleration_peak_joint", "foot_sliding_duration",
)  # fmt: skip
ROUND_OFF = {  # figure -> (relative, absolute) tolerance
    "tracking_error_mean_m": (1e-4, 1e-6),
    "tracking_error_max_m": (1e-4, 1e-6),
    "laplacian_energy_mean": (1e-3, 1e-6),
    "laplacian_energy_max": (1e-3, 1e-6),
    "joint_limit_worst_violation_rad": (0.0, 1e-6),
    "joint_limit_margin_min_rad": (0.0, 1e-5),
    "joint_speed_peak_rad_s": (1e-4, 1e-4),
    "joint_speed_peak_ratio": (1e-4, 1e-6),
    "joint_acceleration_peak_rad_s2": (1e-3, 1e-2),
    "joint_acceleration_peak_ratio": (1e-3, 1e-5),
    "foot_sliding_max_speed_m_s": (1e-3, 1e-4),
}


def compare(host, device, depth_tolerance: float) -> None:
    """Assert the device report's figures within the tolerances of the module docstring."""
    h, d = host.figures, device.figures
    assert h.keys() == d.keys()
    assert host.frames == device.frames and host.accepted == device.accepted
    for name in EXACT:
        assert d[name] == h[name], name
    for name, (rel, tol) in ROUND_OFF.items():
        assert d[name] == pytest.approx(h[name], rel=rel, abs=tol), name
    assert d["tracking_error_per_point_m"].keys() == h["tracking_error_per_point_m"].keys()
    for point, value in h["tracking_error_per_point_m"].items():
        assert d["tracking_error_per_point_m"][point] == pytest.approx(value, rel=1e-4, abs=1e-6), point
    assert d["contact_preservation"] == pytest.approx(h["contact_preservation"], abs=2.0 / max(h["contact_frames"], 1))
    assert d["penetration_max_depth_m"] == pytest.approx(h["penetration_max_depth_m"], abs=depth_tolerance)
    assert d["self_penetration_max_depth_m"] == pytest.approx(h["self_penetration_max_depth_m"], abs=SELF_DEPTH)
    for name in ("penetration_duration", "self_penetration_duration"):
        assert d[name] == pytest.approx(h[name], abs=0.05), name
    if h["penetration_max_depth_m"] > 2 * depth_tolerance:
        assert d["penetration_worst_body"] == h["penetration_worst_body"]
    for name, value in h.items():  # figures the report lacks (object ones), not labels of the models
        if value is None and name != "self_penetration_worst_pair":
            assert d[name] is None, name


def device_figures(quality, results: list, length: int | None = None, padding: float = 0.0) -> list[dict]:
    """Each result's device figures, the results solved together in one batch padded to length
    frames (default: their bucket); padded frames hold the last configuration plus padding
    (rad, and m on the base)."""
    length = length or bucket_length(max(len(r.qpos) for r in results))
    lanes = len(results)  # the figures need no MIN_LANES (the solver does)
    stacked = stack_on_device([r.prepared.problem for r in results], length, lanes)
    qpos = np.zeros((lanes, length, results[0].qpos.shape[1]), np.float32)
    for row, result in enumerate(results + [results[0]] * (lanes - len(results))):
        frames = len(result.qpos)
        qpos[row, :frames] = result.qpos
        qpos[row, frames:] = result.qpos[-1] + padding
    figures = quality.figures(jnp.asarray(qpos), stacked)
    return [{k: np.asarray(v[row]) for k, v in figures.items()} for row in range(len(results))]


def check(quality, evaluator, result, terrain, clip: str, depth_tolerance: float) -> None:
    """compare() the host and device reports of a result, and of it sunk SINK into the ground
    (base height lowered: a penetration to compare)."""
    sunk = result.qpos.copy()
    sunk[:, 2] -= SINK
    for motion, name in ((result, clip), (dataclasses.replace(result, qpos=sunk), f"{clip} sunk")):
        host = evaluator.evaluate(motion, terrain, clip=name)
        (row,) = device_figures(quality, [motion])
        device = quality.labels.report(row, name, result.framerate, result.scale)
        printed(name, host, device)
        compare(host, device, depth_tolerance)
    assert host.figures["penetration_max_depth_m"] > SINK / 2


def printed(clip: str, host, device) -> None:
    for name in ("penetration_max_depth_m", "self_penetration_max_depth_m", "penetration_duration",
                 "self_penetration_duration", "foot_sliding_max_speed_m_s", "joint_acceleration_peak_rad_s2"):  # fmt: skip
        print(f"{clip} {name}: host {host.figures[name]!r} device {device.figures[name]!r}")


def first_frames(result, num_frames: int):
    """result (a RetargetResult without a moving object) cut to its first num_frames frames:
    qpos, diagnostics, and its prepared clip's per-frame problem fields, motion and scene
    points, as if the clip had been that long."""
    prepared, problem, motion = result.prepared, result.prepared.problem, result.prepared.motion
    assert problem.object is None and motion.root_orientations is None and motion.root_translations is None
    cut = lambda a: np.asarray(a)[:num_frames]  # noqa: E731
    problem = problem_first_frames(problem, num_frames)
    scene_points = None if prepared.scene_points is None else cut(prepared.scene_points)
    motion = dataclasses.replace(motion, positions=cut(motion.positions))
    prepared = dataclasses.replace(prepared, problem=problem, motion=motion, scene_points=scene_points)
    diagnostics = {k: cut(v) for k, v in result.diagnostics.items()}
    return dataclasses.replace(result, qpos=cut(result.qpos), diagnostics=diagnostics, prepared=prepared)


def problem_first_frames(problem, num_frames: int):
    """A ClipProblem's first num_frames frames (the clip cut short, its settings kept)."""
    cut = lambda a: np.asarray(a)[:num_frames]  # noqa: E731
    return dataclasses.replace(
        problem,
        targets=cut(problem.targets),
        laplacian_sqrt=np.asarray(problem.laplacian_sqrt)[: -(-num_frames // problem.topology_interval)],
        base_quat_target=cut(problem.base_quat_target),
        stance=cut(problem.stance),
        valid=cut(problem.valid),
    )
