"""The xyz_nudge post-process: lift out of the terrain, anchor stance feet, bounded smoothing."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from humanoid_urdf import write_humanoid_urdf

from omniretarget_jax.post import FootStabilization, sole_probe_positions, xyz_nudge
from omniretarget_jax.robot.collision import foot_sole_probes
from omniretarget_jax.robot.model import load_robot_model
from omniretarget_jax.scene import Terrain

FEET = ("left_foot", "right_foot")
FPS = 30.0


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    model = load_robot_model(write_humanoid_urdf(tmp_path_factory.mktemp("humanoid")))
    return model, foot_sole_probes(model, FEET)


def _standing_clip(model, probes, num_frames: int, sole_height: float) -> np.ndarray:
    """(T, nq) the default pose with the soles at sole_height, a little arm motion."""
    qpos = np.tile(model.qpos0, (num_frames, 1))
    soles = sole_probe_positions(model, qpos[:1], probes)
    lowest = min(p[..., 2].min() for p in soles.values())
    qpos[:, 2] += sole_height - lowest
    qpos[:, 8] = np.linspace(0.0, 0.5, num_frames)  # an arm joint moves
    return qpos


def _lowest(model, probes, qpos) -> np.ndarray:
    soles = sole_probe_positions(model, qpos, probes)
    return np.min(np.concatenate([p[..., 2] for p in soles.values()], axis=1), axis=1)


def test_sunk_clip_is_lifted_and_joints_kept(robot):
    model, probes = robot
    qpos = _standing_clip(model, probes, 40, sole_height=-0.03)
    qpos[:, 2] += 0.01 * np.sin(np.linspace(0, 6, 40))  # bobbing 1 cm
    settings = FootStabilization()
    soles = sole_probe_positions(model, qpos, probes)
    out, info = xyz_nudge(qpos, soles, None, settings, FPS)
    np.testing.assert_array_equal(out[:, 3:], qpos[:, 3:])  # orientation and joints unchanged
    assert np.all(_lowest(model, probes, out) >= settings.clearance - 1e-6)
    assert np.all(info["correction"][:, 2] >= 0.0)


def test_lift_on_a_step_terrain(robot):
    """Standing on a 0.2 m box (SDF grid), sunk 2 cm into its top."""
    model, probes = robot
    qpos = _standing_clip(model, probes, 20, sole_height=0.18)
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.2))
    box.apply_translation([qpos[0, 0], qpos[0, 1], 0.1])
    terrain = Terrain.from_mesh(box, qpos[:, :3], margin=0.5)
    soles = sole_probe_positions(model, qpos, probes)
    out, _ = xyz_nudge(qpos, soles, terrain, FootStabilization(), FPS)
    after = sole_probe_positions(model, out, probes)
    for pos in after.values():
        d, _ = terrain.lookup(pos.reshape(-1, 3))
        assert np.min(np.asarray(d)) >= 0.01 - 1e-5
    np.testing.assert_allclose(_lowest(model, probes, out), 0.21, atol=1e-5)


def test_sliding_stance_foot_is_anchored(robot):
    model, probes = robot
    num_frames = 40
    qpos = _standing_clip(model, probes, num_frames, sole_height=0.005)
    slide = np.clip((np.arange(num_frames) - 5) / 30.0, 0.0, 1.0) * 0.02  # 2 cm over 1 s
    qpos[:, 0] += slide
    soles = sole_probe_positions(model, qpos, probes)
    out, info = xyz_nudge(qpos, soles, None, FootStabilization(), FPS)
    assert all(info["stance"][f].all() for f in FEET)
    after = sole_probe_positions(model, out, probes)
    for name in FEET:
        xy = after[name][..., :2].mean(axis=1)
        before_xy = soles[name][..., :2].mean(axis=1)
        drift_before = np.linalg.norm(before_xy - before_xy[0], axis=1).max()
        drift_after = np.linalg.norm(xy[2:-2] - xy[0], axis=1).max()  # away from the clip's ends
        assert drift_before > 0.019
        assert drift_after < 1e-3, drift_after
    np.testing.assert_array_equal(out[:, 3:], qpos[:, 3:])


def test_swing_foot_is_not_anchored(robot):
    """A foot high above the ground is no stance foot: no xy correction."""
    model, probes = robot
    qpos = _standing_clip(model, probes, 30, sole_height=0.2)
    qpos[:, 0] += np.linspace(0.0, 0.3, 30)
    soles = sole_probe_positions(model, qpos, probes)
    out, info = xyz_nudge(qpos, soles, None, FootStabilization(), FPS)
    assert not any(info["stance"][f].any() for f in FEET)
    np.testing.assert_array_equal(out, qpos)


def test_smoothing_bounds_hold(robot):
    model, probes = robot
    rng = np.random.default_rng(0)
    num_frames = 120
    qpos = _standing_clip(model, probes, num_frames, sole_height=0.0)
    qpos[:, 2] += rng.uniform(-0.15, 0.02, num_frames)  # deep, jumpy sinking
    qpos[:, :2] += np.cumsum(rng.normal(0.0, 0.01, (num_frames, 2)), axis=0)
    settings = FootStabilization(vertical_speed=100.0)  # many stance runs
    out, info = xyz_nudge(qpos, sole_probe_positions(model, qpos, probes), None, settings, FPS)
    corr = info["correction"]
    limit, width = settings.max_correction, 2 * (settings.smoothing_window // 2) + 1
    assert np.all(corr[:, 2] >= 0.0) and np.all(corr[:, 2] <= limit + 1e-12)
    assert np.all(np.linalg.norm(corr[:, :2], axis=1) <= limit + 1e-12)
    assert np.all(np.abs(np.diff(corr[:, 2])) <= limit / width + 1e-12)
    assert np.all(np.linalg.norm(np.diff(corr[:, :2], axis=0), axis=1) <= 2 * limit / width + 1e-12)
    # where the needed lift is within the limit the feet clear the ground
    ok = info["lift_required"] <= limit
    assert ok.any() and np.all(_lowest(model, probes, out)[ok] >= settings.clearance - 1e-6)
    np.testing.assert_array_equal(out[:, 3:], qpos[:, 3:])


def test_settings_from_profile_block():
    settings = FootStabilization.from_dict({"clearance": 0.02, "smoothing_window": 7})
    assert settings.clearance == 0.02 and settings.smoothing_window == 7
    assert FootStabilization.from_dict(None) == FootStabilization()
    with pytest.raises(ValueError, match="clearence"):
        FootStabilization.from_dict({"clearence": 0.02})


def test_disabled_does_nothing(robot):
    model, probes = robot
    qpos = _standing_clip(model, probes, 10, sole_height=-0.05)
    soles = sole_probe_positions(model, qpos, probes)
    out, info = xyz_nudge(qpos, soles, None, FootStabilization(enabled=False), FPS)
    np.testing.assert_array_equal(out, qpos)
    assert not info["correction"].any()
