"""Quality metrics: each metric on a hand-made case with a known answer, and evaluate() on a
retargeted demo clip."""

import json

import mujoco
import numpy as np
import pytest
import trimesh
from robot_tracking import ROBOT_MODELS, clip_errors, retargeter

from omniretarget_jax.metrics import (
    QualityReport,
    QualityThresholds,
    body_terrain_distance,
    collision_surface,
    contact_preservation,
    evaluator_from_profile,
    foot_sliding,
    interaction_energy,
    joint_limits,
    joint_rates,
    penetration,
    self_collision_model,
    self_contact_distance,
    summarize,
    summary_table,
    tracking_error,
)
from omniretarget_jax.metrics.geometry import body_points
from omniretarget_jax.metrics.self_collision import poses_and_self_contact
from omniretarget_jax.post import sole_probe_positions
from omniretarget_jax.robot.bodies import body_frames
from omniretarget_jax.robot.profile import load_robot_config
from omniretarget_jax.robot.collision import foot_sole_probes
from omniretarget_jax.scene import Terrain

G1 = str(ROBOT_MODELS / "unitree_g1" / "unitree_g1.json")


# -- pure metrics ------------------------------------------------------------------------------


def test_penetration_of_known_distances():
    distance = np.array([[0.05, 0.02], [-0.005, 0.1], [-0.03, -0.01], [0.0, -0.02]])
    figures = penetration(distance, tolerance=0.01)
    np.testing.assert_allclose(figures.depth, [0.0, 0.005, 0.03, 0.02])
    assert figures.frames == 2 and figures.duration == 0.5
    assert figures.max_depth == pytest.approx(0.03)
    assert figures.worst.tolist() == [1, 0, 0, 1]
    with pytest.raises(ValueError, match=r"\(T, N\)"):
        penetration(np.zeros(3))


def test_foot_sliding_counts_contact_frames_where_the_robot_foot_moves():
    t = 6
    source = np.zeros((t, 2, 3))
    source[:, 1, 0] = 0.05 * np.arange(t)  # right toe moves 5 cm per frame: never in contact
    robot = np.zeros((t, 2, 3))
    robot[:, 0, 0] = np.cumsum([0.0, 0.005, 0.005, 0.02, 0.0, 0.0])  # one 2 cm slide
    robot[:, 0, 2] = np.linspace(0.0, 0.1, t)  # vertical motion does not count as sliding
    figures = foot_sliding(robot, source, framerate=30.0)
    assert figures.stance_frames == (5, 0)  # frames 1..5; frame 0 has no motion
    assert figures.sliding_frames == 1 and figures.duration == pytest.approx(0.2)
    assert figures.max_speed == pytest.approx(0.6)
    assert figures.sliding[:, 0].tolist() == [False, False, False, True, False, False]
    # At 60 frames/s the thresholds are speeds (0.3 m/s): 0.8 cm per frame is 0.48 m/s.
    moving = np.zeros((4, 2, 3))
    moving[:, :, 0] = 0.008 * np.arange(4)[:, None]
    assert foot_sliding(moving, moving, framerate=60.0).stance_frames == (0, 0)
    assert foot_sliding(moving, moving, framerate=30.0).stance_frames == (3, 3)


def test_foot_sliding_stance_from_the_horizontal_source_step():
    """A source toe that lifts 2 cm in a frame while moving 0.5 cm horizontally is in contact
    (METHOD.md section 4: horizontal motion <= 1 cm): a robot toe sliding 3 cm sideways in
    that frame is sliding; the source's vertical motion does not take the frame out."""
    source = np.zeros((3, 2, 3))
    source[:, 0, 2] = [0.0, 0.02, 0.04]  # lifts 2 cm per frame
    source[:, 0, 0] = [0.0, 0.005, 0.01]  # while moving 0.5 cm forward
    robot = np.zeros((3, 2, 3))
    robot[:, 0, 1] = [0.0, 0.03, 0.03]  # slides 3 cm sideways, then stands
    figures = foot_sliding(robot, source, framerate=30.0)
    assert figures.stance_frames == (2, 2)
    assert figures.sliding[:, 0].tolist() == [False, True, False]
    assert figures.sliding_frames == 1 and figures.duration == pytest.approx(0.25)


def test_contact_preservation_of_known_distances():
    source = np.array([[0.0, 0.5], [0.05, 0.5], [0.09, 0.08]])
    robot = np.array([[0.02, 0.0], [0.3, 0.0], [0.1, 0.2]])
    figures = contact_preservation(source, robot, distance=0.1)
    assert figures.contacts == 4 and figures.preserved == 2 and figures.preservation == 0.5
    assert contact_preservation(np.ones((2, 2)), np.zeros((2, 2))).preservation is None


def test_joint_limit_violations():
    q = np.array([[0.0, 0.5], [1.2, -0.1], [0.9, -0.5]])
    figures = joint_limits(q, lower=np.array([-1.0, -0.2]), upper=np.array([1.0, np.inf]))
    assert figures.violations == 2  # joint 0 by 0.2 at frame 1, joint 1 by 0.3 at frame 2
    assert figures.worst == pytest.approx(0.3) and figures.worst_joint == 1
    assert figures.margin_min == pytest.approx(-0.3)


def test_joint_rates_of_polynomials_are_exact():
    f = 10.0
    t = np.arange(8) / f
    q = np.stack([3.0 * t, 2.0 * t**2], axis=1)  # speeds 3 and 4 t, accelerations 0 and 4
    figures = joint_rates(q, f, speed_limits=np.array([2.0, np.inf]), acceleration_limits=2.0)
    np.testing.assert_allclose(figures.speed[:, 0], 3.0)
    np.testing.assert_allclose(figures.speed[1:-1, 1], 4.0 * t[1:-1])
    np.testing.assert_allclose(figures.acceleration[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(figures.acceleration[:, 1], 4.0)
    assert figures.speed_peak == pytest.approx(3.0) and figures.speed_peak_joint == 0
    assert figures.speed_ratio == pytest.approx(1.5)  # 3 rad/s against 2
    assert figures.speed_violations == 8  # joint 0 at every frame; joint 1 has no limit
    assert figures.acceleration_ratio == pytest.approx(2.0) and figures.acceleration_violations == 8


def test_tracking_error_and_interaction_energy():
    targets = np.zeros((2, 3, 3))
    points = targets.copy()
    points[0, 1] = [0.03, 0.04, 0.0]  # 5 cm off
    points[1, 2] = [0.0, 0.0, 0.01]
    figures = tracking_error(points, targets)
    assert figures.max == pytest.approx(0.05)
    assert figures.mean == pytest.approx(0.06 / 6)
    np.testing.assert_allclose(figures.per_point, [0.0, 0.025, 0.005])
    c = np.broadcast_to(2.0 * np.eye(3), (2, 3, 3))  # E = |C (P - S)|^2 = 4 |P - S|^2
    np.testing.assert_allclose(interaction_energy(c, points, targets), [4 * 0.0025, 4 * 0.0001])


# -- geometry: collision points against the terrain, self-collision ---------------------------

SHAPES = """
<mujoco>
  <asset><mesh name="cube" vertex="-1 -1 -1  1 -1 -1  -1 1 -1  1 1 -1  -1 -1 1  1 -1 1  -1 1 1  1 1 1"
                 scale="0.05 0.05 0.05"/></asset>
  <worldbody>
    <body name="box"><freejoint/><geom type="box" size="0.1 0.2 0.3"/></body>
    <body name="ball"><freejoint/><geom type="sphere" size="0.07"/></body>
    <body name="capsule"><freejoint/><geom type="capsule" size="0.04 0.2"/></body>
    <body name="cylinder"><freejoint/><geom type="cylinder" size="0.05 0.1"/></body>
    <body name="mesh"><freejoint/><geom type="mesh" mesh="cube"/></body>
  </worldbody>
</mujoco>
"""


def _rotation_x(angle):
    return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


def test_collision_geometry_against_flat_ground_is_exact():
    model = mujoco.MjModel.from_xml_string(SHAPES)
    qpos = model.qpos0.copy().reshape(5, 7)
    angle = 0.6
    for body in range(5):
        qpos[body, :3] = [body, 0.0, 0.5]
        qpos[body, 3:] = _rotation_x(angle)
    c, s = np.cos(angle), np.sin(angle)
    lowest = 0.5 - np.array([
        0.2 * s + 0.3 * c,  # box: |R_zy| b + |R_zz| c
        0.07,  # sphere
        0.2 * c + 0.04,  # capsule: half length along the tilted axis, plus radius
        0.1 * c + 0.05 * s,  # cylinder: axis part plus rim part
        0.05 * (s + c),  # cube mesh
    ])
    xpos, _, xmat = body_frames(model, qpos.reshape(1, -1))
    distance = body_terrain_distance(collision_surface(model), xpos, xmat, None, near=np.inf)
    np.testing.assert_allclose(distance[0], lowest, atol=1.1e-4)  # cylinder rims: 0.1 mm
    np.testing.assert_allclose(distance[0, [0, 1, 2, 4]], lowest[[0, 1, 2, 4]], atol=1e-12)
    # A body far above the ground gets a lower bound of at least `near`, not its distance.
    far = body_terrain_distance(collision_surface(model), xpos, xmat, None, near=0.05)
    assert np.all(far[0] <= lowest + 1e-12) and np.all(far[0] >= 0.05)


def test_collision_geometry_against_a_terrain_mesh_is_within_the_sample_spacing():
    """A box link whose bottom face lies across the top edge of a terrain block, tilted so
    that none of its corners is inside the block: only surface samples find the depth."""
    from scipy.spatial.transform import Rotation

    from omniretarget_jax.scene import mesh_signed_distance

    model = mujoco.MjModel.from_xml_string(SHAPES)
    block = trimesh.creation.box(extents=[1.0, 1.0, 0.4])
    block.apply_translation([0.5, 0.0, 0.2])  # top face z = 0.4, top edge along y at x = 0
    rotation = Rotation.from_euler("y", -0.2) * Rotation.from_euler("z", 90, degrees=True)
    centre = np.array([0.0, 0.0, 0.38]) + rotation.apply([0.0, 0.0, 0.3])  # bottom centre 2 cm low
    qpos = model.qpos0.copy().reshape(5, 7)
    qpos[1:, :3] = 5.0  # the other shapes far away
    qpos[0, :3] = centre
    qpos[0, 3:] = np.roll(rotation.as_quat(), 1)
    corners = centre + rotation.apply(np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * [0.1, 0.2, 0.3])
    inside = (corners[:, 0] > 0) & (corners[:, 0] < 1) & (np.abs(corners[:, 1]) < 0.5) & (corners[:, 2] < 0.4)
    assert not inside.any()
    # the true depth: exact distances of the bottom face sampled every millimetre
    u, v = np.meshgrid(np.linspace(-0.1, 0.1, 201), np.linspace(-0.2, 0.2, 401))
    face = centre + rotation.apply(np.stack([u.ravel(), v.ravel(), np.full(u.size, -0.3)], axis=-1))
    exact = min(mesh_signed_distance(block, face)[0].min(), face[:, 2].min())
    assert exact < -0.01

    terrain = Terrain.from_mesh(block, points=np.array([[-0.3, -0.3, 0.3], [0.3, 0.3, 0.5]]), margin=0.02, spacing=0.005)
    xpos, _, xmat = body_frames(model, qpos.reshape(1, -1))
    support = body_terrain_distance(collision_surface(model), xpos, xmat, terrain, near=np.inf)
    sampled = body_terrain_distance(collision_surface(model, 0.01), xpos, xmat, terrain, near=np.inf)
    grid = terrain.grid.error_bound
    assert support[0, 0] > 0.0  # the corners miss it
    assert exact - grid <= sampled[0, 0] <= exact + 0.01 + grid


SELF = """
<mujoco>
  <worldbody>
    <body name="a"><freejoint/><geom type="box" size="0.1 0.1 0.1"/>
      <body name="b" pos="0.3 0 0"><joint name="slide_b" type="slide" axis="1 0 0" range="-1 1"/>
        <geom type="box" size="0.05 0.05 0.05"/>
        <body name="c" pos="0.3 0 0"><joint name="slide_c" type="slide" axis="1 0 0" range="-1 1"/>
          <geom type="box" size="0.1 0.1 0.1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_self_penetration_between_non_adjacent_bodies():
    model = mujoco.MjModel.from_xml_string(SELF)
    checker = self_collision_model(model)
    assert checker.pair_count == 1  # a-c; a-b and b-c are parent and child
    qpos = np.tile(model.qpos0, (2, 1))
    qpos[0, 7:] = [-0.2, 0.0]  # b 5 cm into a (adjacent: not counted), c 20 cm from a
    qpos[1, 7:] = [0.0, -0.45]  # c spans x in [0.05, 0.25]: 5 cm into a (and into b)
    distance, pairs = self_contact_distance(checker, qpos)
    assert distance[0] == 0.0 and pairs[0].tolist() == [-1, -1]
    assert distance[1] == pytest.approx(-0.05, abs=1e-6)
    names = [model.geom_bodyid[g] for g in pairs[1]]
    assert [model.body(b).name for b in names] == ["a", "c"]


# -- evaluate() on a retargeted clip ------------------------------------------------------------


@pytest.fixture(scope="module")
def demo():
    """The G1 retargeter, its 3 s demo-clip result and tracking errors (cached, shared with the
    robot-profile tests), and that clip's report."""
    result, errors = clip_errors(G1, "demo")
    evaluator = evaluator_from_profile(retargeter(G1), load_robot_config(G1))
    return evaluator, result, errors, evaluator.evaluate(result, clip="demo")


def test_evaluate_a_retargeted_demo_clip(demo):
    evaluator, result, errors, report = demo
    figures = report.figures
    assert report.frames == len(result.qpos) == 60 and report.scale == result.scale  # robot_tracking.DEMO_SECONDS
    # tracking: the same figures as tests/robot_tracking.py (the solver's float32 kinematics)
    assert figures["tracking_error_mean_m"] == pytest.approx(errors.mean(), abs=1e-5)
    assert figures["tracking_error_max_m"] == pytest.approx(errors.max(), abs=1e-5)
    # terrain: the sole probes are points of the collision geometry, so no shallower than them
    model = evaluator.model
    soles = sole_probe_positions(model, result.qpos, foot_sole_probes(model, list(evaluator.feet)))
    lowest = np.stack([p[..., 2].min(axis=1) for p in soles.values()], axis=1)  # (T, 2)
    assert np.all(report.per_frame["foot_clearance_m"] <= lowest + 1e-12)
    assert np.all(report.per_frame["penetration_depth_m"] >= -lowest.min(axis=1) - 1e-12)
    assert figures["penetration_max_depth_m"] == pytest.approx(report.per_frame["penetration_depth_m"].max())
    # joints: the retargeter clips to the limits
    assert figures["joint_limit_violations"] == 0 and figures["joint_limit_margin_min_rad"] >= 0
    # the profile's speed limits are 20 to 37 rad/s
    peak = figures["joint_speed_peak_rad_s"]
    assert peak / 37.0 - 1e-12 <= figures["joint_speed_peak_ratio"] <= peak / 20.0 + 1e-12
    assert figures["joint_acceleration_peak_ratio"] == pytest.approx(figures["joint_acceleration_peak_rad_s2"] / 500.0)
    # source side: a walk has stance on both feet; the Laplacian term is part of the objective
    assert figures["stance_frames_left"] > 20 and figures["stance_frames_right"] > 20
    assert 0.0 <= figures["foot_sliding_duration"] <= 1.0
    assert 0.5 < figures["contact_preservation"] <= 1.0
    energy = report.per_frame["laplacian_energy"]
    assert np.all(energy <= result.diagnostics["energy"] * (1 + 1e-4) + 1e-7)
    assert set(figures["tracking_error_per_point_m"]) == set(evaluator.mapping.target_names)


def _per_frame_self_contact(checker, qpos):
    """The per-frame reference: mj_kinematics + mj_collision on each frame, every contact read."""
    data = mujoco.MjData(checker.model)
    distance, pairs = np.zeros(len(qpos)), np.full((len(qpos), 2), -1)
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(checker.model, data)
        mujoco.mj_collision(checker.model, data)
        geoms = np.sort(np.asarray(data.contact.geom, dtype=np.int64).reshape(-1, 2), axis=1)
        dist = np.asarray(data.contact.dist, dtype=np.float64).reshape(-1)
        for (a, b), d in zip(geoms, dist):
            if d < 0 and checker.allowed[a, b] and d < distance[t]:
                distance[t], pairs[t] = d, (a, b)
    return distance, pairs


def _per_body_terrain_distance(surface, xpos, xmat, terrain, near, exact_bodies):
    """The per-body reference of body_terrain_distance: every body's bound and points alone."""
    terrain = Terrain.flat() if terrain is None else terrain
    out = np.empty((len(xpos), len(surface.bodies)))
    for column, body in enumerate(surface.bodies):
        mine = surface.body_ids == body
        local, radii = surface.points[mine], surface.radii[mine]
        centre = 0.5 * (local.min(axis=0) + local.max(axis=0))
        reach = float(np.max(np.linalg.norm(local - centre, axis=1) + radii))
        out[:, column] = terrain.grid_distance(body_points(xpos, xmat, body, centre[None])[:, 0]) - reach
        rows = np.arange(len(xpos)) if body in exact_bodies else np.flatnonzero(out[:, column] < near)
        if len(rows):
            z = terrain.grid_distance(body_points(xpos[rows], xmat[rows], body, local))
            out[rows, column] = (z - radii).min(axis=1)
    return out


def test_one_pass_figures_equal_the_per_frame_computation(demo):
    """The report's one MuJoCo pass (poses and self-contacts) and its all-bodies terrain
    distances give the figures of the per-frame, per-body computation, on the demo clip and on
    random poses (many self-contacts), on flat ground and on a terrain mesh."""
    from omniretarget_jax.scene import generate

    evaluator, result, _, report = demo
    model, checker = evaluator.model, evaluator.self_collision
    rng = np.random.default_rng(0)
    poses = np.tile(result.qpos[:1], (40, 1))
    poses[:, 7:] = rng.uniform(evaluator.joints.lower, evaluator.joints.upper, size=(40, model.nq - 7))
    qpos = np.concatenate([result.qpos, poses])
    xpos, xmat, distance, pairs = poses_and_self_contact(checker, qpos)
    reference_xpos, _, reference_xmat = body_frames(model, qpos)
    np.testing.assert_array_equal(xpos, reference_xpos)
    np.testing.assert_array_equal(xmat, reference_xmat)
    reference_distance, reference_pairs = _per_frame_self_contact(checker, qpos)
    assert (reference_distance < -1e-3).sum() >= 5  # the test sees self-penetration
    np.testing.assert_array_equal(distance, reference_distance)
    np.testing.assert_array_equal(pairs, reference_pairs)
    np.testing.assert_array_equal(self_contact_distance(checker, qpos)[0], reference_distance)

    feet = evaluator.foot_body_ids
    flat = body_terrain_distance(evaluator.support, xpos, xmat, None, exact_bodies=feet)
    reference = _per_body_terrain_distance(evaluator.support, xpos, xmat, None, 0.1, feet)
    assert ((reference < 0.1) & ~np.isin(evaluator.support.bodies, feet)).sum() > 100  # exact rows
    np.testing.assert_allclose(flat, reference, rtol=0, atol=1e-6)
    stairs = generate.stairs(start=-0.3)
    terrain = Terrain.from_mesh(stairs, points=xpos[:, 1], margin=0.5, spacing=0.02)
    sampled = evaluator.sampled
    mesh = body_terrain_distance(sampled, xpos[::4], xmat[::4], terrain, exact_bodies=feet)
    reference = _per_body_terrain_distance(sampled, xpos[::4], xmat[::4], terrain, 0.1, feet)
    assert (reference < 0.1).sum() > 50
    np.testing.assert_allclose(mesh, reference, rtol=0, atol=1e-6)

    # and the report of the clip: every figure as before (terrain, self-penetration)
    figures = report.figures
    clip_xpos, _, clip_xmat = body_frames(model, result.qpos)
    clearance = np.stack(
        [_per_body_terrain_distance(evaluator.support, clip_xpos, clip_xmat, None, 0.1, feet)[:, c].min(axis=1)
         for c in evaluator.foot_columns], axis=1,
    )
    np.testing.assert_allclose(report.per_frame["foot_clearance_m"], clearance, rtol=0, atol=1e-6)
    self_pen = penetration(_per_frame_self_contact(checker, result.qpos)[0][:, None], evaluator.settings.penetration_tolerance)
    assert figures["self_penetration_max_depth_m"] == pytest.approx(self_pen.max_depth, abs=1e-6)
    assert figures["self_penetration_duration"] == self_pen.duration


def test_report_json_round_trip_and_thresholds(demo):
    evaluator, result, _, report = demo
    again = QualityReport.from_dict(json.loads(report.to_json()))
    assert again.figures == json.loads(json.dumps(report.figures))
    np.testing.assert_allclose(again.per_frame["penetration_depth_m"], report.per_frame["penetration_depth_m"])
    assert "per_frame" not in json.loads(report.to_json(per_frame=False))
    strict = QualityThresholds(max_tracking_error_max_m=0.001, min_contact_preservation=1.01)
    reasons = strict.reasons(report.figures)
    assert any(r.startswith("tracking_error_max_m ") for r in reasons)
    assert any(r.startswith("contact_preservation ") and "< 1.01" in r for r in reasons)
    lenient = QualityThresholds(**{name: None for name in QualityThresholds.__dataclass_fields__})
    assert lenient.reasons(report.figures) == []
    with pytest.raises(ValueError, match=r"quality_thresholds: unknown keys"):
        QualityThresholds.from_dict({"max_penetration": 0.1})
    summary = summarize([report, again])
    assert summary["clips"] == 2 and summary["figures"]["tracking_error_mean_m"]["clips"] == 2
    assert "| tracking_error_mean_m | 2 |" in summary_table(summary)


def test_evaluate_without_the_source(demo):
    evaluator, result, _, report = demo
    robot_only = evaluator.evaluate_motion(result.qpos, result.framerate)
    for name in ("penetration_max_depth_m", "self_penetration_max_depth_m", "joint_speed_peak_rad_s"):
        assert robot_only.figures[name] == report.figures[name]
    for name in ("tracking_error_mean_m", "foot_sliding_duration", "contact_preservation"):
        assert robot_only.figures[name] is None
    assert robot_only.scale is None and not robot_only.settings["source"]
    with pytest.raises(ValueError, match="prepared source"):
        evaluator.evaluate_motion(result.qpos[:50], result.framerate, result.prepared)
    with pytest.raises(ValueError, match=r"demo: the quality report needs at least 3 frames .*, the motion has 2$"):
        evaluator.evaluate_motion(result.qpos[:2], result.framerate, clip="demo")


def test_summary_table_has_no_rows_for_figures_no_clip_has():
    from omniretarget_jax.metrics import FIGURES

    figures = {name: None for name in FIGURES}
    figures.update(tracking_error_mean_m=0.02, penetration_max_depth_m=0.001)
    reports = [QualityReport(clip, 10, 30.0, 1.0, dict(figures)) for clip in ("a", "b")]
    table = summary_table(summarize(reports))
    rows = [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert sorted(rows) == ["figure", "penetration_max_depth_m", "tracking_error_mean_m"]
    assert "object_penetration_max_depth_m" in table.splitlines()[-1] and "No clip has:" in table
    assert not any(line.startswith("| object_") for line in table.splitlines())
