"""The device quality figures (metrics/device.py) against the host Evaluator's report, on the
demo clip (flat ground) and on 4 s of each shipped climbing clip with its boxes (skipped
without ../shared/data), and their independence of padding.

Tolerances (the device works in float32 and with the geometry metrics/device.py describes):
figures of counts and labels equal; tracking, energy, joint and foot figures within float32
round-off; terrain penetration depth within SUPPORT_ERROR on flat ground and TERRAIN_MESH_DEPTH
on the boxes; self-penetration depth (sphere model against MuJoCo's geoms) within SELF_DEPTH.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import shared_path
from robot_tracking import G1_PROFILE, clip_errors

from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.demo import t_pose
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.metrics.device import device_quality
from omniretarget_jax.retargeter import from_profile
from omniretarget_jax.robot import load_robot_config
from omniretarget_jax.solve.buckets import bucket_length, stack_on_device
from omniretarget_jax.solve.clip import MIN_LANES

SUPPORT_ERROR = 0.0015  # m: the support-point subset's lowest point on flat ground (1.3 mm for G1)
TERRAIN_MESH_DEPTH = 0.002  # m: subset points against the host's 1 cm surface samples on the boxes (measured: 1e-7)
SELF_DEPTH = 0.01  # m: spheres against the collision geoms
SINK = 0.03  # m
CLIMB_WINDOWS = {"seq_0": (2.0, 6.0), "seq_1": (4.0, 8.0)}  # s: the climb onto the boxes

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


def device_figures(quality, results: list, length: int | None = None, padding: float = 0.0) -> list[dict]:
    """Each result's device figures, the results solved together in one batch padded to length
    frames (default: their bucket); padded frames hold the last configuration plus padding
    (rad, and m on the base)."""
    length = length or bucket_length(max(len(r.qpos) for r in results))
    lanes = max(MIN_LANES, len(results))
    stacked = stack_on_device([r.prepared.problem for r in results], length, lanes)
    qpos = np.zeros((lanes, length, results[0].qpos.shape[1]), np.float32)
    for row, result in enumerate(results + [results[0]] * (lanes - len(results))):
        frames = len(result.qpos)
        qpos[row, :frames] = result.qpos
        qpos[row, frames:] = result.qpos[-1] + padding
    figures = quality.figures(jnp.asarray(qpos), stacked)
    return [{k: np.asarray(v[row]) for k, v in figures.items()} for row in range(len(results))]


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


@pytest.fixture(scope="module", params=sorted(CLIMB_WINDOWS))
def climb(request):
    """(DeviceQuality, Evaluator, result) of 4 s of a climbing clip on its boxes (mocap entry,
    terrain scaling on)."""
    seq = request.param
    folder = shared_path("mocap_climb", seq)
    motion = create_data_source("joint_positions", folder / "joints_120fps.npy").load()
    start, end = (int(s * motion.framerate) for s in CLIMB_WINDOWS[seq])
    assert motion.root_orientations is None and motion.root_translations is None and not motion.has_object
    motion = dataclasses.replace(motion, positions=motion.positions[start:end])
    profile = load_robot_config(source="mocap")
    retargeter = from_profile(profile, source_target_names=motion.target_names, terrain_mesh_path=str(folder / "terrain.obj"))
    evaluator = evaluator_from_profile(retargeter, profile)
    result = retargeter.retarget(motion, enable_terrain_scaling=True)
    return seq, device_quality(retargeter, evaluator), evaluator, retargeter.solved_terrain(result.prepared), result


def test_device_figures_of_the_climbing_clips_are_the_host_reports(climb):
    seq, quality, evaluator, terrain, result = climb
    check(quality, evaluator, result, terrain, seq, TERRAIN_MESH_DEPTH)
