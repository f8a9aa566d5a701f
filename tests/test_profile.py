"""Robot profiles: the shipped G1 profile, flat/nested loading into one RobotProfile, source
selection, settings overrides, the JSON round trip, errors."""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from humanoid_urdf import write_humanoid_urdf

from omniretarget_jax.robot import (
    RobotProfile,
    body_names,
    default_profile_path,
    load_robot_config,
    load_robot_model,
    resolve_model_path,
    with_retargeting,
)
from omniretarget_jax.settings import Resolver, RetargetingSettings

NAMES = ["Pelvis", "L_Hip", "R_Hip", "Torso", "Head", "L_Hand", "R_Hand", "L_Foot", "R_Foot"]
MAPPING = {"Pelvis": "pelvis", "L_Hip": "left_thigh", "R_Hip": "right_thigh", "Torso": "torso"}
OTHER_MAPPING = {"Pelvis": "pelvis", "L_Hand": "left_hand", "R_Hand": "right_hand"}
HEIGHT_EST = {"head": "Head", "feet": ["L_Foot", "R_Foot"], "head_top_offset": 0.12}
BASE_ORIENT = {"pelvis": "Pelvis", "left_hip": "L_Hip", "right_hip": "R_Hip", "spine": "Torso"}


def write_json(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    return path


def flat_profile(model_path: str) -> dict:
    return {
        "name": "humanoid",
        "urdf_path": model_path,
        "joint_mapping": MAPPING,
        "robot_height": 1.3,
        "smplx_joint_names": NAMES,
        "height_estimation": HEIGHT_EST,
        "base_orientation": BASE_ORIENT,
        "link_offset_config": {"torso": [0, 0, 0.2]},
        "retargeting": {"terrain_sample_points": 50, "iterations": 10, "smoothness_weight": 0.2},
    }


def nested_profile(model_path: str) -> dict:
    return {
        "robot": {
            "name": "humanoid",
            "model_path": model_path,
            "robot_height": 1.3,
            "link_offset_config": {"torso": [0.0, 0.0, 0.2]},
        },
        "retargeting": {
            "terrain_sample_points": 50,
            "solver": {"iterations": 10, "smoothness_weight": 0.2},
        },
        "active_source": "smplx",
        "source": [
            {"name": "lafan", "type": "bvh", "joint_mapping": OTHER_MAPPING},
            {
                "name": "smplx",
                "type": "smplx",
                "joint_mapping": MAPPING,
                "source_target_names": NAMES,
                "height_estimation": HEIGHT_EST,
                "base_orientation": BASE_ORIENT,
            },
        ],
    }


@pytest.fixture
def robot_dir(tmp_path) -> Path:
    write_humanoid_urdf(tmp_path / "robot")
    return tmp_path


def test_shipped_g1_profile():
    path = default_profile_path()
    assert path.name == "unitree_g1.json" and path.is_file()
    cfg = load_robot_config()
    assert cfg == load_robot_config(path)
    assert isinstance(cfg, RobotProfile)
    assert cfg.name == "unitree_g1"
    assert Path(cfg.urdf_path).is_absolute() and Path(cfg.urdf_path).is_file()
    assert cfg.robot_height is None
    assert len(cfg.source_target_names) == 22 and cfg.source_target_names[15] == "Head"
    assert set(cfg.joint_mapping) <= set(cfg.source_target_names)
    assert cfg.retargeting.solve.penetration_resolver is Resolver.HARD_CONSTRAINT
    assert all(len(offset) == 3 for offset in cfg.link_offset_config.values())
    model = load_robot_model(cfg.urdf_path)
    bodies = set(body_names(model))
    missing = [b for b in cfg.joint_mapping.values() if b not in bodies]
    assert not missing
    assert set(cfg.link_offset_config) <= bodies


def test_flat_and_nested_normalise_alike(robot_dir):
    flat_path = write_json(robot_dir / "flat.json", flat_profile("robot/humanoid.urdf"))
    flat = load_robot_config(flat_path)
    nested_path = write_json(
        robot_dir / "profiles" / "nested.json", nested_profile("../robot/humanoid.urdf")
    )
    nested = load_robot_config(nested_path)
    assert nested.profile_path == str(nested_path)
    assert dataclasses.replace(flat, profile_path=nested.profile_path) == nested
    assert nested.urdf_path == str((robot_dir / "robot" / "humanoid.urdf").resolve())
    expected = {"terrain_sample_points": 50, "iterations": 10, "smoothness_weight": 0.2}
    assert nested.retargeting == RetargetingSettings.from_flat(expected)
    assert nested.retargeting.preparation.terrain_sample_points == 50 and nested.retargeting.solve.iterations == 10
    assert nested.link_offset_config == {"torso": [0.0, 0.0, 0.2]}
    bodies = set(body_names(load_robot_model(nested.urdf_path)))
    assert set(nested.joint_mapping.values()) <= bodies


def test_minimal_flat_profile_defaults(robot_dir):
    path = write_json(
        robot_dir / "mini.json",
        {"urdf_path": str(robot_dir / "robot" / "humanoid.urdf"), "joint_mapping": MAPPING},
    )
    cfg = load_robot_config(path)
    assert cfg.name == "mini"
    assert cfg.retargeting == RetargetingSettings()
    for key in ("robot_height", "source_target_names", "height_estimation", "base_orientation",
                "link_offset_config", "target_offsets"):  # fmt: skip
        assert getattr(cfg, key) is None


def test_source_selection(robot_dir):
    data = nested_profile("robot/humanoid.urdf")
    path = write_json(robot_dir / "nested.json", data)
    assert load_robot_config(path).joint_mapping == MAPPING  # active_source
    assert load_robot_config(path, source="lafan").joint_mapping == OTHER_MAPPING  # by name
    lafan = load_robot_config(path, source="bvh")  # by type
    assert lafan.joint_mapping == OTHER_MAPPING and lafan.source_target_names is None
    del data["active_source"]
    path = write_json(robot_dir / "first.json", data)
    assert load_robot_config(path).joint_mapping == OTHER_MAPPING  # the first entry


def test_target_offsets_give_two_targets_on_one_body_their_own_points(robot_dir):
    """target_offsets (a source key) replaces a target's link_offset_config: the feet and toes
    on one body map to two points; another target on that body keeps the body's offset."""
    from omniretarget_jax.robot.mapping import build_mapping

    data = flat_profile("robot/humanoid.urdf")
    data["joint_mapping"] = {**MAPPING, "L_Foot": "torso", "R_Foot": "torso"}
    data["target_offsets"] = {"L_Foot": [0.1, 0, -0.02]}
    cfg = load_robot_config(write_json(robot_dir / "toes.json", data))
    assert cfg.target_offsets == {"L_Foot": [0.1, 0.0, -0.02]}
    model = load_robot_model(cfg.urdf_path)
    mapping = build_mapping(cfg.joint_mapping, NAMES, model, cfg.link_offset_config, cfg.target_offsets)
    offsets = dict(zip(mapping.target_names, mapping.offsets.tolist()))
    assert offsets["L_Foot"] == [0.1, 0.0, -0.02]
    assert offsets["R_Foot"] == offsets["Torso"] == [0.0, 0.0, 0.2]

    for bad, match in (({"Head": [0, 0, 0]}, "'Head', which joint_mapping does not map"), ({"L_Foot": [0, 0]}, "'L_Foot' must be")):
        data["target_offsets"] = bad
        path = write_json(robot_dir / "bad_toes.json", data)
        with pytest.raises(ValueError, match=match) as err:
            load_robot_config(path)
        assert str(path) in str(err.value) and "target_offsets" in str(err.value)


def test_g1_mocap_entry_tracks_the_toes():
    """The G1 mocap entry maps the toe targets to the ankle roll links, 12 cm ahead of and
    4 cm below the ankle points, so the robot's feet pitch as the source's do."""
    cfg = load_robot_config(source="mocap")
    assert cfg.joint_mapping["LeftToeBase"] == cfg.joint_mapping["LeftFoot"] == "left_ankle_roll_link"
    toe, ankle = np.array(cfg.target_offsets["LeftToeBase"]), np.array(cfg.link_offset_config["left_ankle_roll_link"])
    assert toe - ankle == pytest.approx([0.12, 0.0, -0.04])


def test_profile_fields_are_typed_attributes():
    """load_robot_config gives a frozen RobotProfile: attributes of the documented types, no
    dict access, changed only through dataclasses.replace; it pickles (batch workers)."""
    cfg = load_robot_config()
    assert isinstance(cfg.name, str) and isinstance(cfg.urdf_path, str) and isinstance(cfg.profile_path, str)
    assert isinstance(cfg.joint_mapping, dict) and all(isinstance(v, str) for v in cfg.joint_mapping.values())
    assert isinstance(cfg.source_target_names, tuple) and all(isinstance(n, str) for n in cfg.source_target_names)
    assert isinstance(cfg.retargeting, RetargetingSettings) and isinstance(cfg.height_estimation, dict)
    assert cfg.robot_height is None and cfg.robot_model is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.name = "other"
    with pytest.raises(TypeError):
        cfg["name"]
    assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_with_retargeting_replaces_settings_in_their_stages_and_names_the_closest_unknown_key():
    cfg = load_robot_config()
    changed = with_retargeting(cfg, penetration_resolver="none", topology_interval=8, object_grid_nodes=32)
    settings = cfg.retargeting
    assert changed.retargeting == dataclasses.replace(
        settings,
        preparation=dataclasses.replace(settings.preparation, topology_interval=8),
        solve=dataclasses.replace(settings.solve, penetration_resolver=Resolver.NONE),
        scene=dataclasses.replace(settings.scene, object_grid_nodes=32),
    )
    assert changed.retargeting.solve.penetration_resolver is Resolver.NONE
    assert cfg.retargeting.solve.penetration_resolver is Resolver.HARD_CONSTRAINT  # the input is unchanged
    assert dataclasses.replace(changed, retargeting=cfg.retargeting) == cfg
    nudged = with_retargeting(cfg, foot_stabilization={"clearance": 0.02})
    assert nudged.retargeting.foot_stabilization.clearance == 0.02
    assert dataclasses.replace(nudged.retargeting, foot_stabilization=settings.foot_stabilization) == settings
    with pytest.raises(ValueError, match=r"unknown settings \['topology_intervl'\].*'topology_intervl' -> 'topology_interval'"):
        with_retargeting(cfg, topology_intervl=8)
    with pytest.raises(ValueError, match=r"'smoothing_windw' -> 'smoothing_window'"):
        with_retargeting(cfg, foot_stabilization={"smoothing_windw": 3})


@pytest.mark.parametrize("name", ["unitree_g1", "unitree_h1"])
def test_a_written_profile_loads_back_equal(name, tmp_path):
    """RobotProfile.to_json_dict (the flat schema) read back by load_robot_config is the same
    profile, but for profile_path (the file it was read from)."""
    cfg = load_robot_config(name)
    path = write_json(tmp_path / "written.json", cfg.to_json_dict())
    assert "profile_path" not in cfg.to_json_dict() and "robot_model" not in cfg.to_json_dict()
    again = load_robot_config(path)
    assert again.profile_path == str(path)
    assert dataclasses.replace(again, profile_path=cfg.profile_path) == cfg
    nested_mocap = load_robot_config(source="mocap")  # another source entry, with target_offsets
    again = load_robot_config(write_json(tmp_path / "mocap.json", nested_mocap.to_json_dict()))
    assert dataclasses.replace(again, profile_path=nested_mocap.profile_path) == nested_mocap


def test_pkg_model_path():
    resolved = resolve_model_path("pkg://robot_models/unitree_g1/unitree_g1.json", Path("/"))
    assert resolved == default_profile_path().resolve()
    with pytest.raises(FileNotFoundError, match="no_such_package_xyz"):
        resolve_model_path("pkg://no_such_package_xyz/robot.urdf", Path("/"))


# ---- errors --------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["urdf_path", "joint_mapping"])
def test_missing_required_key(robot_dir, key):
    data = flat_profile("robot/humanoid.urdf")
    del data[key]
    path = write_json(robot_dir / "missing.json", data)
    with pytest.raises(ValueError, match=key) as err:
        load_robot_config(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    "key, value",
    [
        ("robot_height", "tall"),
        ("joint_mapping", ["Pelvis"]),
        ("source_target_names", "Pelvis"),
        ("link_offset_config", {"torso": [0, 0]}),
        ("base_orientation", "Pelvis"),
        ("retargeting", [1, 2]),
    ],
)
def test_wrong_type(robot_dir, key, value):
    data = flat_profile("robot/humanoid.urdf")
    data[key] = value
    path = write_json(robot_dir / "wrong.json", data)
    with pytest.raises(ValueError, match=key) as err:
        load_robot_config(path)
    assert str(path) in str(err.value)


def test_mapping_outside_target_names(robot_dir):
    data = flat_profile("robot/humanoid.urdf")
    data["joint_mapping"] = {**MAPPING, "Tail": "pelvis"}
    with pytest.raises(ValueError, match="Tail"):
        load_robot_config(write_json(robot_dir / "tail.json", data))


def test_unknown_source(robot_dir):
    path = write_json(robot_dir / "nested.json", nested_profile("robot/humanoid.urdf"))
    with pytest.raises(ValueError, match="mocap_xyz") as err:
        load_robot_config(path, source="mocap_xyz")
    assert str(path) in str(err.value)


def test_bad_json(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{\n  "name": "x",\n  "urdf_path": oops\n}\n')
    with pytest.raises(ValueError, match="line 3") as err:
        load_robot_config(path)
    assert str(path) in str(err.value)


def test_missing_model_file(tmp_path):
    path = write_json(tmp_path / "p.json", flat_profile("robot/absent.urdf"))
    with pytest.raises(FileNotFoundError, match="robot/absent.urdf") as err:
        load_robot_config(path)
    assert str(path) in str(err.value)


def test_missing_profile(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        load_robot_config(tmp_path / "nothing.json")


def test_quality_keys_are_read_and_checked(robot_dir):
    profile = flat_profile("robot/humanoid.urdf")
    profile["joint_velocity_limits"] = {"left_knee": 20.0}
    profile["joint_acceleration_limits"] = 500
    profile["quality_thresholds"] = {"max_penetration_duration": 0.1, "min_contact_preservation": None}
    cfg = load_robot_config(write_json(robot_dir / "quality.json", profile))
    assert cfg.joint_velocity_limits == {"left_knee": 20.0} and cfg.joint_acceleration_limits == 500
    assert cfg.quality_thresholds["max_penetration_duration"] == 0.1
    for key, value, message in [
        ("joint_velocity_limits", {"left_knee": -1}, "positive number"),
        ("joint_acceleration_limits", "fast", "positive number"),
        ("quality_thresholds", {"max_penetration": 0.1}, "unknown keys"),
        ("quality_thresholds", {"max_penetration_duration": "high"}, "must be a number"),
    ]:
        bad = {**profile, key: value}
        with pytest.raises(ValueError, match=f"{key}.*{message}"):
            load_robot_config(write_json(robot_dir / "bad.json", bad))


@pytest.mark.parametrize(
    "schema, edit, key, closest",
    [
        ("flat", lambda p: p.update(joint_maping=p.pop("joint_mapping")), "joint_maping", "joint_mapping"),
        ("flat", lambda p: p.update(urdf_pth="robot/humanoid.urdf"), "urdf_pth", "urdf_path"),
        ("flat", lambda p: p["height_estimation"].update(head_top_ofset=0.1), "head_top_ofset", "head_top_offset"),
        ("flat", lambda p: p["retargeting"].update(terrain_sample_point=10), "terrain_sample_point", "terrain_sample_points"),
        ("nested", lambda p: p["robot"].update(robot_heigth=1.2), "robot_heigth", "robot_height"),
        ("nested", lambda p: p["source"][0].update(joint_maping={}), "joint_maping", "joint_mapping"),
        ("nested", lambda p: p["source"][1]["base_orientation"].update(spin="Torso"), "spin", "spine"),
        ("nested", lambda p: p["retargeting"]["solver"].update(iteration=3), "iteration", "iterations"),
        ("nested", lambda p: p["retargeting"].update(foot_stabilization={"smoothing_windw": 3}), "smoothing_windw", "smoothing_window"),
        ("nested", lambda p: p.update(activ_source="smplx"), "activ_source", "active_source"),
    ],
)
def test_unknown_profile_keys_name_the_file_key_and_closest_key(robot_dir, schema, edit, key, closest):
    profile = flat_profile("robot/humanoid.urdf") if schema == "flat" else nested_profile("robot/humanoid.urdf")
    profile = json.loads(json.dumps(profile))
    edit(profile)
    path = write_json(robot_dir / "typo.json", profile)
    with pytest.raises(ValueError, match=rf"robot profile {path}.*unknown keys \['{key}'\].*'{key}' -> '{closest}'"):
        load_robot_config(path)


def test_notes_are_free_text(robot_dir):
    profile = {**nested_profile("robot/humanoid.urdf"), "notes": "hand-tuned", "make_profile_report": ["a"]}
    assert load_robot_config(write_json(robot_dir / "notes.json", profile)).name == "humanoid"


@pytest.mark.parametrize("name", ["unitree_h1", "booster_t1"])
def test_shipped_profile_by_name(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a name, not a file of the current folder
    shipped = Path(default_profile_path()).parent.parent / name / f"{name}.json"
    assert load_robot_config(name) == load_robot_config(shipped)
    assert load_robot_config(name).name == name


def test_missing_profile_lists_the_shipped_names(tmp_path):
    with pytest.raises(FileNotFoundError, match="unitree_h2") as err:
        load_robot_config("unitree_h2")
    for name in ("unitree_g1", "unitree_h1", "booster_t1", "robotis_op3"):
        assert name in str(err.value)


def test_a_file_wins_over_a_shipped_name(robot_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_json(tmp_path / "unitree_h1", flat_profile("robot/humanoid.urdf"))
    assert load_robot_config("unitree_h1").profile_path == str(tmp_path / "unitree_h1")


def test_a_shipped_name_reaches_the_source_entries_and_the_preparation_record(tmp_path, monkeypatch):
    from omniretarget_jax.data_sources.entries import profile_source_types
    from omniretarget_jax.data_sources.config import SourceConfig
    from omniretarget_jax.preparation_record import PreparationRecord, read_record

    monkeypatch.chdir(tmp_path)
    shipped = load_robot_config("unitree_h1").profile_path
    assert profile_source_types("unitree_h1") == profile_source_types(Path(shipped)) != {}
    record = PreparationRecord(
        SourceConfig("joint_positions", tmp_path / "clip.npy"), False, Path("unitree_h1"), None, None, False,
        1.0, 0.0, 10, 30.0,
    )
    (tmp_path / "r.json").write_text(record.to_json())
    assert read_record(tmp_path / "r.json").robot_config == Path(shipped)


def test_a_mapping_for_another_sources_targets_names_each_missing_target_once():
    """The G1's motion-capture mapping against SMPL-X's target names: one problem naming the
    missing targets, the source's names listed once (not once per missing target)."""
    from omniretarget_jax.retargeter import from_profile

    with pytest.raises(ValueError) as err:
        from_profile(load_robot_config(source="mocap"))  # no source_target_names: SMPL-X's 22
    message = str(err.value)
    assert "source targets 'Hips', 'LeftUpLeg', 'RightUpLeg'" in message and "not among the source's 22 targets" in message
    assert message.count("'Pelvis'") == 1 and len(message) < 1200, message


def test_an_unknown_resolver_names_the_value_and_the_choices():
    from omniretarget_jax.settings import SolveSettings

    with pytest.raises(ValueError, match=r"retargeting: penetration_resolver must be one of hard_constraint, xyz_nudge, none, got 'hard'"):
        RetargetingSettings.from_flat({"penetration_resolver": "hard"})
    solve = SolveSettings(penetration_resolver="xyz_nudge")
    assert solve.penetration_resolver is Resolver.XYZ_NUDGE and json.dumps(solve.penetration_resolver) == '"xyz_nudge"'
