"""Objects in the scene: ObjectTrack, MotionData's object fields through resample / scale /
ground, object points in the interaction mesh, the carry-a-box clip."""

from __future__ import annotations

import dataclasses
import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from omniretarget_jax import mesh
from omniretarget_jax.demo import CARRY_HAND_GAP, carry_box, demo_motion
from omniretarget_jax.export import write_scaled_object
from omniretarget_jax.metrics import evaluate
from omniretarget_jax.metrics.geometry import body_points, collision_surface
from omniretarget_jax.metrics.objects import body_object_distance, object_relation
from omniretarget_jax.motion import MotionData, ground, resample, scale
from omniretarget_jax.robot.bodies import body_frames
from omniretarget_jax.scene.objects import ObjectTrack, load_object_mesh, object_grid, sample_object_points
from omniretarget_jax.solve.constraints import object_distance
from omniretarget_jax.solve.problem import ObjectPose
from robot_tracking import ROBOT_MODELS, retargeter

G1 = ROBOT_MODELS / "unitree_g1" / "unitree_g1.json"


def spinning_box(num_frames: int = 5) -> ObjectTrack:
    """A unit box turning about +Z by 10 degrees a frame, moving along +X, scale 2."""
    angles = np.deg2rad(10.0) * np.arange(num_frames)
    return ObjectTrack(
        name="box",
        mesh=trimesh.creation.box(extents=(1.0, 1.0, 1.0)),
        rotations=Rotation.from_euler("z", angles[:, None]).as_matrix(),
        translations=np.stack([np.arange(num_frames) * 0.1, np.zeros(num_frames), np.ones(num_frames)], axis=1),
        scales=np.full(num_frames, 2.0),
    )


def motion_with_box(num_frames: int = 5) -> MotionData:
    track = spinning_box(num_frames)
    body = demo_motion(duration=num_frames / 30.0)
    points = track.to_world(sample_object_points(track.mesh, 8))
    return dataclasses.replace(body, object_points=points, object_track=track)


def test_track_maps_points_to_the_world_and_back():
    track = spinning_box()
    local = np.array([[0.5, 0.0, 0.0], [0.0, 0.5, 0.5]])
    world = track.to_world(local)
    assert world.shape == (5, 2, 3)
    expected = 2.0 * Rotation.from_euler("z", np.deg2rad(10.0)).apply(local[0]) + [0.1, 0.0, 1.0]
    np.testing.assert_allclose(world[1, 0], expected, atol=1e-12)
    np.testing.assert_allclose(track.to_object(world), np.broadcast_to(local, (5, 2, 3)), atol=1e-12)


def test_track_signed_distance_is_scaled_mesh_distance():
    track = spinning_box()
    outside = track.to_world(np.array([[0.75, 0.0, 0.0], [0.0, 0.0, 0.25]]))
    distance = track.signed_distance(outside)
    np.testing.assert_allclose(distance[:, 0], 2.0 * 0.25, atol=1e-9)  # 0.25 outside, times c = 2
    np.testing.assert_allclose(distance[:, 1], -2.0 * 0.25, atol=1e-9)  # inside


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rotations": np.zeros((5, 3))}, r"rotations must have shape \(T, 3, 3\)"),
        ({"rotations": np.tile(np.diag([1.0, 1.0, -1.0]), (5, 1, 1))}, r"rotations\[0\] is not a rotation"),
        ({"translations": np.zeros((4, 3))}, r"translations must have shape \(5, 3\)"),
        ({"translations": np.full((5, 3), np.nan)}, "non-finite translations at frame 0"),
        ({"scales": np.array([1.0, 1.0, 0.0, 1.0, 1.0])}, "scales must be > 0, got 0.0 at frame 2"),
        ({"mesh": trimesh.Trimesh()}, "mesh is empty"),
        ({"mesh": "box.obj"}, "must be a trimesh.Trimesh"),
        ({"name": ""}, "non-empty string"),
    ],
)
def test_track_rejects_bad_input_naming_the_key(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(spinning_box(), **change)


def test_motion_rejects_bad_object_fields_naming_the_key():
    good = motion_with_box()
    with pytest.raises(ValueError, match=r"object_points must have shape \(5, N, 3\)"):
        dataclasses.replace(good, object_points=good.object_points[:4])
    bad = good.object_points.copy()
    bad[3, 2, 1] = np.inf
    with pytest.raises(ValueError, match="non-finite object_points at frame 3"):
        dataclasses.replace(good, object_points=bad)
    with pytest.raises(ValueError, match="object_track has 4 frames, positions 5"):
        dataclasses.replace(good, object_track=spinning_box(4))
    with pytest.raises(ValueError, match="object_track needs object_points"):
        dataclasses.replace(good, object_points=None)
    with pytest.raises(ValueError, match="must be a scene.objects.ObjectTrack"):
        dataclasses.replace(good, object_track={"mesh": None})


def test_scale_and_ground_move_the_object_with_the_body():
    motion = motion_with_box()
    scaled = scale(motion, 0.5)
    np.testing.assert_allclose(scaled.object_points, 0.5 * motion.object_points)
    np.testing.assert_allclose(scaled.object_track.translations, 0.5 * motion.object_track.translations)
    np.testing.assert_allclose(scaled.object_track.scales, 1.0)  # 2.0 * 0.5
    assert scaled.object_track.mesh is motion.object_track.mesh
    # the object points still lie on the posed, scaled object
    local = sample_object_points(motion.object_track.mesh, 8)
    np.testing.assert_allclose(scaled.object_track.to_world(local), scaled.object_points, atol=1e-12)

    grounded, offset = ground(scaled, ["L_Foot", "R_Foot"])
    np.testing.assert_allclose(grounded.object_points[..., 2], scaled.object_points[..., 2] - offset)
    np.testing.assert_allclose(grounded.object_track.translations[:, 2], scaled.object_track.translations[:, 2] - offset)
    np.testing.assert_allclose(grounded.object_track.translations[:, :2], scaled.object_track.translations[:, :2])


def test_resample_interpolates_the_object_pose():
    motion = motion_with_box(5)  # 30 frames/s, turning 10 degrees a frame
    half = resample(dataclasses.replace(motion, framerate=30.0), 60.0)
    assert half.num_frames == 9 and half.object_points.shape == (9, 8, 3)
    track = half.object_track
    angle = Rotation.from_matrix(track.rotations[1]).as_euler("xyz")[2]
    assert angle == pytest.approx(np.deg2rad(5.0))
    np.testing.assert_allclose(track.translations[1], [0.05, 0.0, 1.0])
    np.testing.assert_allclose(half.object_points[2], motion.object_points[1])


def test_object_points_join_the_interaction_mesh():
    motion = carry_box(duration=0.5, object_points=12)
    keypoints = motion.positions[:, :14]
    plain = mesh.clip_laplacian_sqrt(keypoints, 10.0, 4, 0.3, workers=1)
    with_box = mesh.clip_laplacian_sqrt(keypoints, 10.0, 4, 0.3, workers=1, object_points=motion.object_points)
    assert with_box.shape == plain.shape == (15, 14, 14)
    # frame 0 by hand: vertices = keypoints, then the ground grid, then the object points
    vertices = np.concatenate([keypoints[0], mesh.ground_grid(keypoints[0], 4, 0.3), motion.object_points[0]])
    laplacian = mesh.uniform_laplacian(len(vertices), mesh.delaunay_edges(vertices))
    h = mesh.energy_matrix(laplacian, 14, 10.0)
    np.testing.assert_allclose(with_box[0].T @ with_box[0], h, atol=1e-9)
    assert not np.allclose(with_box[0], plain[0])
    with pytest.raises(ValueError, match=r"object_points must have shape \(15, N, 3\)"):
        mesh.clip_laplacian_sqrt(keypoints, 10.0, 4, 0.3, workers=1, object_points=motion.object_points[:3])


def test_carry_box_hands_hold_the_box():
    motion = carry_box(duration=2.0)
    assert motion.num_frames == 60 and motion.object_points.shape == (60, 40, 3)
    track = motion.object_track
    wrists = motion.positions[:, list(motion.indices_of(["L_Wrist", "R_Wrist"]))]
    np.testing.assert_allclose(track.signed_distance(wrists), CARRY_HAND_GAP, atol=1e-9)
    others = np.delete(motion.positions, motion.indices_of(["L_Wrist", "R_Wrist"]), axis=1)
    assert track.signed_distance(others).min() > CARRY_HAND_GAP  # no body joint inside the box
    np.testing.assert_allclose(track.signed_distance(motion.object_points), 0.0, atol=1e-9)
    assert motion.object_points[-1, :, 0].mean() - motion.object_points[0, :, 0].mean() > 0.5  # carried forward
    with pytest.raises(ValueError, match="duration must be in"):
        carry_box(duration=6.0)


def test_load_object_mesh_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="object mesh file not found"):
        load_object_mesh(tmp_path / "none.obj")
    (tmp_path / "box.dae").write_text("x")
    with pytest.raises(ValueError, match=r"box.dae: unsupported file type '.dae'"):
        load_object_mesh(tmp_path / "box.dae")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(ValueError, match="empty.obj"):
        load_object_mesh(tmp_path / "empty.obj")
    path = tmp_path / "box.obj"
    trimesh.creation.box().export(path)
    assert len(load_object_mesh(path).faces) == 12


# -- metrics ---------------------------------------------------------------------------------


def test_object_relation_and_its_shape_errors():
    source = np.zeros((3, 2, 3))
    robot = source.copy()
    robot[1, 0] = [0.03, 0.04, 0.0]  # 5 cm off on a contact frame
    robot[2, 1] = [1.0, 0.0, 0.0]  # off contact: not counted
    contact = np.array([[True, True], [True, False], [False, False]])
    relation = object_relation(source, robot, contact)
    assert relation.max == pytest.approx(0.05) and relation.mean == pytest.approx(0.05 / 3)
    assert np.isnan(relation.error[2]).all()
    assert object_relation(source, robot, np.zeros((3, 2), bool)).mean is None
    with pytest.raises(ValueError, match="contact"):
        object_relation(source, robot, contact[:2])


def test_body_object_distance_is_exact_inside_and_a_lower_bound_outside():
    model = retargeter(str(G1)).model
    surface = collision_surface(model, 0.02)
    rng = np.random.default_rng(0)
    qpos = np.tile(np.r_[0.0, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0, np.zeros(model.nq - 7)], (4, 1))
    qpos[:, 7:] = rng.uniform(-0.3, 0.3, (4, model.nq - 7))
    xpos, _, xmat = body_frames(model, qpos)
    box = ObjectTrack(  # a 0.4 m box through the right arm and hip, moving
        name="box",
        mesh=trimesh.creation.box(extents=(0.4, 0.4, 0.4)),
        rotations=np.tile(np.eye(3), (4, 1, 1)),
        translations=np.array([[0.0, -0.25, 0.8 + 0.05 * t] for t in range(4)]),
    )
    fast = body_object_distance(surface, xpos, xmat, box)
    exact = np.stack(
        [
            (box.signed_distance(body_points(xpos, xmat, b, surface.points[surface.body_ids == b])) - surface.radii[surface.body_ids == b]).min(axis=1)
            for b in surface.bodies
        ],
        axis=1,
    )
    assert (exact < 0).any() and (exact > 0.05).any()
    np.testing.assert_allclose(fast[exact < 0], exact[exact < 0], atol=1e-9)
    assert (fast <= exact + 1e-9).all()


def test_scaled_object_files(tmp_path):
    track = scale(motion_with_box(), 0.5).object_track  # scales 1.0
    track = dataclasses.replace(track, scales=np.array([1.0, 1.0, 2.0, 1.0, 1.0]))
    mesh_path, poses_path = write_scaled_object(tmp_path / "objects", track, 30.0, 0.5)
    assert sorted(p.name for p in (tmp_path / "objects").iterdir()) == ["box.obj", "box_poses.json"]
    poses = json.loads(poses_path.read_text())
    assert poses["frames"] == 5 and poses["source_to_robot_scale"] == 0.5 and poses["mesh"] == "box.obj"
    mesh = trimesh.load(mesh_path, force="mesh")
    v = np.asarray(mesh.vertices)
    for t in range(5):
        world = poses["scale"][t] * v @ np.array(poses["rotation"][t]).T + poses["translation"][t]
        expected = track.to_world(np.asarray(mesh.vertices) / track.scales[0])[t]
        np.testing.assert_allclose(world, expected, atol=1e-5)  # .obj keeps ~6 digits


def test_evaluator_reports_the_object_figures(g1_retargeter):
    rt = g1_retargeter
    result = rt.retarget(carry_box(duration=2.0))  # 60 frames: the bucket of robot_tracking's clips
    report = evaluate(rt, result)
    figures = report.figures
    assert figures["object_contact_frames"] == 120  # both wrists, every frame
    assert figures["object_contact_preservation"] >= 0.95
    # The largest of the wrist-box relation errors moves with the multiplier schedule (26 mm
    # with multiplier_interval 1000, 28 with 2, 32 with 3, the default); the mean is 20 mm in all.
    assert figures["object_relation_error_mean_m"] < 0.025 and figures["object_relation_error_max_m"] < 0.035
    assert 0.0 <= figures["object_penetration_max_depth_m"] < 0.05
    assert report.per_frame["object_penetration_depth_m"].shape == (60,)
    plain = evaluate(rt, rt.retarget(demo_motion(duration=2.0)))
    assert plain.figures["object_contact_preservation"] is None and plain.figures["object_penetration_duration"] is None


# -- the solver's robot-object constraint ----------------------------------------------------


def test_object_distance_matches_the_posed_mesh_and_its_gradient():
    track = spinning_box(3)
    grid = object_grid(track.mesh, 48)
    pose = ObjectPose(jnp.asarray(track.rotations[2], jnp.float32), jnp.asarray(track.translations[2], jnp.float32), jnp.float32(2.0))
    local = np.array([[0.7, 0.1, 0.0], [0.1, -0.2, 0.75], [0.2, 0.1, 0.1], [0.0, 0.0, -0.6]])  # near faces, inside
    world = track.to_world(local)[2]
    distance, gradient = object_distance(jax.tree.map(jnp.asarray, grid), pose, jnp.asarray(world, jnp.float32))
    np.testing.assert_allclose(distance, track.distance_at(world, np.full(4, 2)), atol=2e-3)
    step = 1e-3
    for axis in range(3):
        shift = np.zeros(3)
        shift[axis] = step
        up, _ = object_distance(grid, pose, jnp.asarray(world + shift, jnp.float32))
        down, _ = object_distance(grid, pose, jnp.asarray(world - shift, jnp.float32))
        np.testing.assert_allclose(gradient[:, axis], (up - down) / (2 * step), atol=2e-2)


def test_hard_constraint_keeps_the_robot_out_of_the_box(g1_retargeter):
    rt = g1_retargeter  # the default resolver: the hard constraints
    motion = carry_box(duration=2.0)
    result = rt.retarget(motion)
    assert result.prepared.problem.object is not None
    figures = evaluate(rt, result).figures
    assert figures["object_penetration_max_depth_m"] < 0.01
    assert figures["object_contact_preservation"] >= 0.95
    # The largest of the wrist-box relation errors moves with the multiplier schedule (26 mm
    # with multiplier_interval 1000, 28 with 2, 32 with 3, the default); the mean is 20 mm in all.
    assert figures["object_relation_error_mean_m"] < 0.025 and figures["object_relation_error_max_m"] < 0.035
    assert result.diagnostics["violation"].max() < 0.01
    streamed = np.stack(list(itertools.islice(rt.retarget_stream(motion), 8)))
    # Frame by frame the same solve; XLA orders the float32 arithmetic of the per-frame program and
    # of the scan slightly differently with the object, and the damped steps can amplify it
    # (measured: 3e-6 over 8 frames with one solver version, 2.4e-4 at the eighth with another).
    np.testing.assert_allclose(streamed, result.qpos[:8], rtol=0, atol=1e-3)
