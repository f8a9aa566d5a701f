"""The retargeting settings by stage (settings.py): the flat profile block sorted into
PreparationSettings, SolveSettings, SceneSettings and FootStabilization, its defaults, its
round trip, its errors, and each stage's function taking only its own settings."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from omniretarget_jax.settings import (
    KEY_STAGES,
    RETARGETING_KEYS,
    STAGES,
    FootStabilization,
    PreparationSettings,
    Resolver,
    RetargetingSettings,
    SceneSettings,
    SolveSettings,
)

# Every setting of the flat block and its default (the OmniRetarget reference code's values,
# as the profiles have always read them).
DEFAULTS = {
    "laplacian_weight": 10.0,
    "smoothness_weight": 0.2,
    "orientation_weight": 1.0,
    "joint_prior_weights": {"waist_yaw_joint": 0.2, "waist_roll_joint": 0.2},
    "untracked_joint_prior_weight": 0.1,
    "iterations": 6,
    "first_frame_iterations": 50,
    "max_step": 0.2,
    "damping": 1e-2,
    "ground_grid_size": 6,
    "ground_grid_margin": 0.3,
    "topology_interval": 16,
    "framerate": 30.0,
    "penetration_resolver": "hard_constraint",
    "penetration_tolerance": -0.002,
    "object_penetration_tolerance": 0.005,
    "sticking_tolerance": 0.001,
    "sticking_contact_distance": 0.01,
    "self_collision_tolerance": 0.005,
    "self_collision": True,
    "foot_sticking": True,
    "stance_speed": 0.3,
    "constraint_penalty": 1000.0,
    "multiplier_interval": 3,
    "terrain_sample_points": 100,
    "terrain_sample_radius": 0.5,
    "terrain_grid_spacing": 0.01,
    "terrain_grid_max_nodes": 8_000_000,
    "object_grid_nodes": 48,
    "replace_cylinders_with_capsules": False,
    "foot_stabilization": dataclasses.asdict(FootStabilization()),
}

# A value other than the default for every flat key, and the stage that must hold it.
CHANGED = {
    "preparation": {
        "framerate": 50.0, "stance_speed": 0.25, "laplacian_weight": 3.0, "ground_grid_size": 4,
        "ground_grid_margin": 0.5, "topology_interval": 8, "terrain_sample_points": 60, "terrain_sample_radius": 0.4,
    },
    "solve": {
        "smoothness_weight": 0.3, "orientation_weight": 2.0, "joint_prior_weights": {"torso": 0.5},
        "untracked_joint_prior_weight": 0.2, "iterations": 4, "first_frame_iterations": 20, "max_step": 0.1,
        "damping": 0.02, "penetration_resolver": "xyz_nudge", "penetration_tolerance": 0.0,
        "object_penetration_tolerance": 0.004, "sticking_tolerance": 0.002, "sticking_contact_distance": 0.02,
        "self_collision_tolerance": 0.004, "self_collision": False, "foot_sticking": False,
        "constraint_penalty": 500.0, "multiplier_interval": 2,
    },
    "scene": {
        "terrain_grid_spacing": 0.02, "terrain_grid_max_nodes": 1_000_000, "object_grid_nodes": 32,
        "replace_cylinders_with_capsules": True, "foot_bodies": ["left_foot", "right_foot"],
        "collision_detection_threshold": 0.1,
    },
}  # fmt: skip


def test_the_stages_split_the_flat_keys_without_overlap():
    names = [f.name for cls in STAGES.values() for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names))  # one stage per key
    assert set(names) | {"foot_stabilization"} == RETARGETING_KEYS
    assert {stage: set(keys) for stage, keys in CHANGED.items()} == {
        stage: {f.name for f in dataclasses.fields(cls)} for stage, cls in STAGES.items()
    }
    assert all(KEY_STAGES[key] == stage for stage, keys in CHANGED.items() for key in keys)


def test_the_defaults_are_the_reference_settings():
    assert RetargetingSettings().to_flat_dict() == DEFAULTS
    assert RetargetingSettings.from_flat(None) == RetargetingSettings.from_flat({}) == RetargetingSettings()
    assert RetargetingSettings().scene.foot_bodies is None and RetargetingSettings().scene.collision_detection_threshold is None


def test_from_flat_routes_each_key_to_its_stage_and_round_trips():
    flat = {key: value for keys in CHANGED.values() for key, value in keys.items()}
    flat["foot_stabilization"] = {"clearance": 0.02, "smoothing_window": 7}
    settings = RetargetingSettings.from_flat(flat)
    assert settings.preparation == PreparationSettings(**CHANGED["preparation"])
    assert settings.solve == SolveSettings(**CHANGED["solve"])
    assert settings.scene == SceneSettings(**CHANGED["scene"])
    assert settings.foot_stabilization == FootStabilization(clearance=0.02, smoothing_window=7)
    assert settings.solve.penetration_resolver is Resolver.XYZ_NUDGE
    assert settings.scene.foot_bodies == ("left_foot", "right_foot")
    written = json.loads(json.dumps(settings.to_flat_dict()))  # JSON-ready
    assert written == {**flat, "foot_stabilization": dataclasses.asdict(settings.foot_stabilization)}
    assert RetargetingSettings.from_flat(written) == settings


def test_replace_flat_changes_only_the_given_keys():
    settings = RetargetingSettings.from_flat({"iterations": 4, "foot_bodies": ["l", "r"]})
    changed = settings.replace_flat({"topology_interval": 8, "foot_stabilization": FootStabilization(enabled=False)})
    assert changed.preparation == PreparationSettings(topology_interval=8)
    assert changed.solve == settings.solve and changed.scene == settings.scene
    assert changed.foot_stabilization == FootStabilization(enabled=False)


@pytest.mark.parametrize(
    "flat, message",
    [
        ({"topology_intervl": 8}, r"where: unknown settings \['topology_intervl'\] \(closest known: 'topology_intervl' -> 'topology_interval'\)"),
        ({"foot_bodys": ["l", "r"]}, r"where: unknown settings \['foot_bodys'\].*'foot_bodys' -> 'foot_bodies'"),
        ({"foot_stabilization": {"clearence": 0.1}}, r"where.foot_stabilization: unknown settings \['clearence'\].*-> 'clearance'"),
        ({"foot_stabilization": 3}, r"where.foot_stabilization: must be an object, got 3"),
        ({"foot_stabilization": {"min_stance_frames": 3.5}}, r"where.foot_stabilization: min_stance_frames must be an integer, got 3.5"),
        ({"foot_stabilization": {"enabled": "yes"}}, r"where.foot_stabilization: enabled must be true or false, got 'yes'"),
        ({"iterations": 2.5}, r"where: iterations must be an integer, got 2.5"),
        ({"self_collision": 1}, r"where: self_collision must be true or false, got 1"),
        ({"framerate": "30"}, r"where: framerate must be a number, got '30'"),
        ({"joint_prior_weights": {"torso": "high"}}, r"where: joint_prior_weights must be an object of a string -> a number"),
        ({"foot_bodies": "left_foot"}, r"where: foot_bodies must be a list of a string or null, got 'left_foot'"),
        ({"collision_detection_threshold": "x"}, r"where: collision_detection_threshold must be a number or null"),
        ({"untracked_joint_prior_weight": -1.0}, r"where: untracked_joint_prior_weight must be finite and >= 0, got -1.0"),
    ],
)
def test_a_bad_key_or_value_names_the_block_and_the_key(flat, message):
    with pytest.raises(ValueError, match=message):
        RetargetingSettings.from_flat(flat, "where")


def test_each_stage_holds_only_its_own_settings():
    with pytest.raises(ValueError, match="solve must be SolveSettings, got PreparationSettings"):
        RetargetingSettings(solve=PreparationSettings())


def test_each_stage_function_takes_only_its_own_settings():
    from omniretarget_jax.prepare import prepare_clip
    from omniretarget_jax.solve.problem import solver_params

    names = ("waist_yaw_joint", "knee")
    params = solver_params(SolveSettings(iterations=4), names, ("knee",))
    assert int(params.iterations) == 4 and params.joint_prior.tolist() == pytest.approx([0.2, 0.1])
    for other in (PreparationSettings(), SceneSettings(), RetargetingSettings()):
        with pytest.raises(TypeError, match=f"solver_params takes SolveSettings, got {type(other).__name__}"):
            solver_params(other, names)
    for other in (SolveSettings(), SceneSettings(), RetargetingSettings()):
        with pytest.raises(TypeError, match=f"prepare_clip takes PreparationSettings, got {type(other).__name__}"):
            prepare_clip(
                None, None, robot_height=1.0, neutral_joints=np.zeros(2), foot_keypoint_heights={},
                settings=other, object_grid_nodes=None,
            )  # fmt: skip


def test_a_retargeter_takes_settings_or_the_flat_block(small_profile):
    from omniretarget_jax.retargeter import from_profile

    settings = small_profile.retargeting.replace_flat({"iterations": 3, "topology_interval": 4})
    typed = from_profile(small_profile, retargeting=settings)
    flat = from_profile(small_profile, retargeting=settings.to_flat_dict())
    assert typed.settings is settings and flat.settings == settings
    assert int(typed.params.iterations) == int(flat.params.iterations) == 3
    assert typed.setup().settings.preparation.topology_interval == 4
    assert from_profile(small_profile, retargeting=None).settings == RetargetingSettings()


def test_a_profile_value_of_the_wrong_type_names_the_file_and_the_key(tmp_path):
    from omniretarget_jax.robot import default_profile_path, load_robot_config

    raw = json.loads(default_profile_path().read_text())  # its model path is a pkg:// one
    raw["retargeting"]["iterations"] = "six"
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=rf"robot profile {path}, retargeting: iterations must be an integer, got 'six'"):
        load_robot_config(path)
