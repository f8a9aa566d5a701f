"""YAML source configs (loading, paths, errors, the templates) and the CLI's --source-config and
deprecated legacy flags."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import tyro

from omniretarget_jax.cli import main
from omniretarget_jax.cli.retarget import LEGACY_FLAGS, RetargetArgs, resolve_source
from omniretarget_jax.data_sources import registered_sources
from omniretarget_jax.data_sources.config import SourceConfig, load_source_config
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.robot import load_robot_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def write_yaml(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def short_clip(tmp_path_factory) -> Path:
    """One second of the demo clip (30 frames) as a named joint-position .npz (SMPL-X names)."""
    motion = demo_motion(duration=1.0)
    path = tmp_path_factory.mktemp("clip") / "short.npz"
    np.savez(path, positions=motion.positions, joint_names=np.array(motion.target_names), fps=30.0)
    return path


# -- load_source_config ------------------------------------------------------------------------


def test_load_resolves_relative_paths_and_splits_options(tmp_path):
    path = write_yaml(
        tmp_path / "cfg" / "climb.yaml",
        "type: joint_positions\nmotion: data/joints.npy\nnames_file: data/meta.json\nunits: cm\n"
        "up_axis: y\njoint_names: null\nsource: mocap\nframerate: 60\nterrain: ../boxes.obj\n",
    )
    config = load_source_config(path)
    assert config.type == "joint_positions"
    assert config.motion == tmp_path / "cfg" / "data" / "joints.npy"
    assert config.options == {"names_file": str(tmp_path / "cfg" / "data" / "meta.json"), "units": "cm", "up_axis": "y"}
    assert config.source == "mocap" and config.framerate == 60.0
    assert config.terrain == tmp_path / "cfg" / ".." / "boxes.obj"
    assert config.path == path


def test_data_source_and_load_apply_the_options(tmp_path, short_clip):
    path = write_yaml(tmp_path / "c.yaml", f"type: joint_positions\nmotion: {short_clip}\nunits: cm\nframerate: 15\n")
    config = load_source_config(path)
    motion = config.load()
    assert motion.framerate == 15.0  # the config's framerate replaces the file's
    assert config.data_source().load().framerate == 30.0
    np.testing.assert_allclose(motion.positions, demo_motion(duration=1.0).positions * 0.01)


def test_missing_type_or_motion(tmp_path):
    path = write_yaml(tmp_path / "a.yaml", "motion: clip.npy\n")
    with pytest.raises(ValueError, match=rf"{path}: key 'type' is required"):
        load_source_config(path)
    path = write_yaml(tmp_path / "b.yaml", "type: smplx\n")
    with pytest.raises(ValueError, match=rf"{path}: key 'motion' is required"):
        load_source_config(path)


def test_unknown_type_lists_the_registered_ones(tmp_path):
    path = write_yaml(tmp_path / "a.yaml", "type: fbx\nmotion: clip.fbx\n")
    with pytest.raises(ValueError) as info:
        load_source_config(path)
    message = str(info.value)
    assert str(path) in message and "'type'" in message and "'fbx'" in message
    assert all(name in message for name in registered_sources())


def test_bad_yaml_names_the_line(tmp_path):
    path = write_yaml(tmp_path / "a.yaml", "type: bvh\nmotion: clip.bvh\nunits: [cm\nup_axis: y\n")
    with pytest.raises(ValueError, match=rf"{path}: invalid YAML at line \d+"):
        load_source_config(path)
    path = write_yaml(tmp_path / "b.yaml", "type: bvh\n  motion: clip.bvh\n")
    with pytest.raises(ValueError, match="invalid YAML at line 2"):
        load_source_config(path)


def test_other_bad_content(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.yaml"):
        load_source_config(tmp_path / "nowhere.yaml")
    path = write_yaml(tmp_path / "list.yaml", "- type: bvh\n")
    with pytest.raises(ValueError, match="top level must be a mapping"):
        load_source_config(path)
    path = write_yaml(tmp_path / "rate.yaml", "type: bvh\nmotion: a.bvh\nframerate: fast\n")
    with pytest.raises(ValueError, match="key 'framerate' must be a number"):
        load_source_config(path)
    path = write_yaml(tmp_path / "opt.yaml", "type: bvh\nmotion: a.bvh\nunit: cm\n")
    with pytest.raises(ValueError, match=rf"source config {path}: .*unknown options \['unit'\]"):
        load_source_config(path).data_source()
    path = write_yaml(tmp_path / "typo.yaml", "type: joint_positions\nmotion: a.npy\nup_axs: y\n")
    with pytest.raises(ValueError, match=rf"source config {path}: .*unknown options \['up_axs'\] \(closest known: 'up_axs' -> 'up_axis'\)"):
        load_source_config(path).data_source()


def test_templates_parse_and_name_real_options():
    templates = sorted(CONFIGS.glob("*_template.yaml"))
    assert {t.name for t in templates} >= {"smplx_template.yaml", "joint_positions_template.yaml", "bvh_template.yaml", "omomo_template.yaml", "asf_template.yaml"}
    for template in templates:
        config = load_source_config(template)
        assert config.type in registered_sources()
        config.data_source()  # the adapter accepts every option the template names
    smplx = load_source_config(CONFIGS / "smplx_template.yaml")
    assert set(smplx.options) == {"model_directory", "gender"}  # betas: null is left out
    assert Path(smplx.options["model_directory"]).is_absolute()
    bvh = load_source_config(CONFIGS / "bvh_template.yaml")
    assert bvh.options == {"units": "cm", "up_axis": "y", "strip_prefix": True}
    asf = load_source_config(CONFIGS / "asf_template.yaml")
    assert asf.options == {"units": "in", "up_axis": "y"} and asf.framerate == 120.0
    for config in (smplx, bvh, asf, load_source_config(CONFIGS / "joint_positions_template.yaml")):
        assert load_robot_config(source=config.source).joint_mapping


# -- the CLI -----------------------------------------------------------------------------------


def test_cli_with_a_source_config(tmp_path, short_clip, capsys):
    config = write_yaml(tmp_path / "short.yaml", f"type: joint_positions\nmotion: {short_clip}\nsource: smplx\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        assert main(["retarget", "--source-config", str(config), "--output", str(tmp_path / "out.npz")]) == 0
    captured = capsys.readouterr()
    assert "frames: 30 at 30 frames/s" in captured.out and "deprecated" not in captured.err
    data = np.load(tmp_path / "out_retargeted.npz")
    assert data["joint_pos"].shape == (30, 29) and np.isfinite(data["joint_pos"]).all()


def test_cli_smplx_motion_is_accepted_literally(tmp_path, short_clip, capsys):
    npy = tmp_path / "clip.npy"
    np.save(npy, demo_motion(duration=1.0).positions)
    with pytest.warns(DeprecationWarning, match="--smplx_motion is deprecated; use --source-config"):
        assert main(["retarget", "--smplx_motion", str(npy), "--output", str(tmp_path / "o.npz")]) == 0
    assert "warning: --smplx_motion is deprecated; use --source-config" in capsys.readouterr().err
    assert np.load(tmp_path / "o_retargeted.npz")["joint_pos"].shape == (30, 29)


def test_both_spellings_of_the_smplx_aliases_parse():
    for motion_flag, model_flag in (("--smplx_motion", "--smplx_model_dir"), ("--smplx-motion", "--smplx-model-dir")):
        args = tyro.cli(RetargetArgs, args=[motion_flag, "m.npz", model_flag, "models"])
        assert args.smplx_motion == Path("m.npz") and args.smplx_model_dir == Path("models")


def test_cli_reports_a_missing_terrain_of_the_source_config(tmp_path, short_clip, capsys):
    config = write_yaml(tmp_path / "t.yaml", f"type: joint_positions\nmotion: {short_clip}\nsource: smplx\nterrain: boxes.obj\n")
    assert main(["retarget", "--source-config", str(config), "--output", str(tmp_path / "o.npz")]) == 1
    err = capsys.readouterr().err
    assert "boxes.obj" in err and "not found" in err
    assert not (tmp_path / "o_retargeted.npz").exists()


def test_cli_reports_a_mapping_that_does_not_fit(tmp_path, short_clip, capsys):
    config = write_yaml(tmp_path / "m.yaml", f"type: joint_positions\nmotion: {short_clip}\nsource: mocap\n")
    assert main(["retarget", "--source-config", str(config), "--output", str(tmp_path / "o.npz")]) == 1
    err = capsys.readouterr().err
    assert str(short_clip) in err and "'mocap'" in err and "Hips" in err


def test_cli_rejects_a_source_config_with_legacy_flags(tmp_path, short_clip, capsys):
    config = write_yaml(tmp_path / "c.yaml", f"type: joint_positions\nmotion: {short_clip}\n")
    argv = ["retarget", "--source-config", str(config), "--motion", str(short_clip)]
    assert main(argv) == 1
    assert "cannot be combined" in capsys.readouterr().err


# -- the legacy flags, resolved without retargeting --------------------------------------------


def resolve_with_warning(capsys, flag: str, **fields):
    with pytest.warns(DeprecationWarning) as record:
        config, profile_source = resolve_source(RetargetArgs(**fields))
    messages = [str(w.message) for w in record if issubclass(w.category, DeprecationWarning)]
    assert any(m.startswith(f"{flag} is deprecated; use --source-config") for m in messages), messages
    assert f"warning: {flag} is deprecated; use --source-config" in capsys.readouterr().err
    return config, profile_source


def test_legacy_motion(capsys, tmp_path):
    config, entry = resolve_with_warning(capsys, "--motion", motion=tmp_path / "a.npy")
    assert isinstance(config, SourceConfig) and config.type == "smplx" and entry == "smplx"
    assert config.motion == tmp_path / "a.npy" and config.options == {}
    config, entry = resolve_with_warning(capsys, "--motion", motion=tmp_path / "a.bvh")
    assert config.type == "bvh" and entry == "bvh"


def test_legacy_smplx_motion_and_model_dirs(capsys, tmp_path):
    config, _ = resolve_with_warning(capsys, "--smplx_motion", smplx_motion=tmp_path / "a.npz")
    assert config.type == "smplx" and config.motion == tmp_path / "a.npz"
    config, _ = resolve_with_warning(capsys, "--model-dir", motion=tmp_path / "a.npz", model_dir=tmp_path / "models")
    assert config.options == {"model_directory": str(tmp_path / "models")}
    config, _ = resolve_with_warning(capsys, "--smplx_model_dir", motion=tmp_path / "a.npz", smplx_model_dir=tmp_path / "m")
    assert config.options == {"model_directory": str(tmp_path / "m")}


def test_legacy_source_and_source_options(capsys, tmp_path):
    config, entry = resolve_with_warning(capsys, "--source", motion=tmp_path / "a.npy", source="mocap")
    assert config.type == "joint_positions" and entry == "mocap"  # a profile entry: its type
    config, entry = resolve_with_warning(capsys, "--source", motion=tmp_path / "a.bvh", source="bvh")
    assert config.type == "bvh" and entry == "bvh"
    options = json.dumps({"joint_names": ["A", "B"], "units": "cm"})
    config, entry = resolve_with_warning(
        capsys, "--source-options", motion=tmp_path / "a.npy", source="joint_positions", source_options=options
    )
    assert config.type == "joint_positions" and entry == "mocap"  # the profile entry of that type
    assert config.options == {"joint_names": ["A", "B"], "units": "cm"}


def test_every_legacy_flag_names_its_replacement():
    for field, (flag, replacement) in LEGACY_FLAGS.items():
        assert field in RetargetArgs.__dataclass_fields__
        assert replacement.startswith("--source-config")


def test_legacy_flag_errors(tmp_path):
    with pytest.warns(DeprecationWarning):
        with pytest.raises(ValueError, match="neither a source entry"):
            resolve_source(RetargetArgs(motion=tmp_path / "a.npy", source="kinect"))
    with pytest.warns(DeprecationWarning):
        with pytest.raises(ValueError, match="--source-options must be a JSON object"):
            resolve_source(RetargetArgs(motion=tmp_path / "a.npy", source_options="[1, 2]"))
    with pytest.warns(DeprecationWarning):
        with pytest.raises(ValueError, match="--source-options: invalid JSON"):
            resolve_source(RetargetArgs(motion=tmp_path / "a.npy", source_options="{nope"))
    with pytest.warns(DeprecationWarning):
        with pytest.raises(ValueError, match="need a motion file"):
            resolve_source(RetargetArgs(model_dir=tmp_path))
    with pytest.warns(DeprecationWarning):
        with pytest.raises(ValueError, match="name different values"):
            resolve_source(RetargetArgs(motion=tmp_path / "a.npy", smplx_motion=tmp_path / "b.npy"))


def test_no_flags_means_the_demo_clip_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_source(RetargetArgs()) == (None, None)


# -- joint_mapping, height_estimation, base_orientation in the source config -----------------

G1_BODIES = ("pelvis", "left_wrist_yaw_link", "torso_link", "left_knee_link")


def test_joint_mapping_replaces_entries_by_target_and_by_body(tmp_path):
    path = write_yaml(tmp_path / "j.yaml", "type: bvh\nmotion: a.bvh\njoint_mapping:\n  hip_centre: pelvis\n"
                      "  L_Wrist: null\n  Spine1: left_knee_link\nheight_estimation: {head: top}\n")  # fmt: skip
    config = load_source_config(path)
    assert config.joint_mapping == {"hip_centre": "pelvis", "L_Wrist": None, "Spine1": "left_knee_link"}
    assert config.options == {}  # the source-entry keys are not adapter options
    profile = load_robot_config()
    names = [*profile.source_target_names, "hip_centre", "top"]
    changed = config.apply_to_profile(profile, names, G1_BODIES)
    mapping = changed.joint_mapping
    assert mapping["hip_centre"] == "pelvis" and "Pelvis" not in mapping  # same body: replaced
    assert "L_Wrist" not in mapping and mapping["Spine1"] == "left_knee_link"
    assert "L_Knee" not in mapping  # its body left_knee_link is now Spine1's
    assert len(mapping) == len(profile.joint_mapping) - 2
    assert changed.height_estimation == {**profile.height_estimation, "head": "top"}
    assert profile.joint_mapping["Pelvis"] == "pelvis"  # the input profile is unchanged


def test_joint_mapping_errors_name_the_file_key_and_names(tmp_path):
    profile = load_robot_config()
    names = profile.source_target_names

    def error(body: str) -> str:
        path = write_yaml(tmp_path / "e.yaml", f"type: bvh\nmotion: a.bvh\n{body}\n")
        with pytest.raises(ValueError) as info:
            load_source_config(path).apply_to_profile(profile, names, G1_BODIES)
        assert f"source config {path}" in str(info.value)
        return str(info.value)

    assert "source targets the clip lacks: ['Hipz']" in error("joint_mapping: {Hipz: pelvis}")
    assert "robot bodies the robot model lacks: ['pelvic']" in error("joint_mapping: {L_Hip: pelvic}")
    assert "removes ['Neck']" in error("joint_mapping: {Neck: null}")  # G1 maps no Neck
    assert "'base_orientation' names source targets the clip lacks: ['hips']" in error("base_orientation: {pelvis: hips}")
    assert "'height_estimation' names source targets the clip lacks: ['toe']" in error("height_estimation: {feet: [toe, R_Foot]}")
    assert "key 'joint_mapping' must be a non-empty mapping" in error("joint_mapping: [Pelvis, pelvis]")
    assert "unknown keys ['heed']" in error("height_estimation: {heed: Head}")
    assert "head_top_offset must be a number" in error("height_estimation: {head_top_offset: high}")
    assert "values must be source target names" in error("base_orientation: {spine: 3}")


def test_cli_retargets_a_renamed_skeleton_with_the_source_config_mapping(tmp_path, short_clip, capsys):
    """The demo clip with every joint renamed ("j_" + name) retargets through the profile's smplx
    entry once the YAML maps the new names: the same motion as under the original names."""
    with np.load(short_clip) as data:
        positions, names = data["positions"], [str(n) for n in data["joint_names"]]
    renamed = tmp_path / "renamed.npz"
    np.savez(renamed, positions=positions, joint_names=np.array(["j_" + n for n in names]), fps=30.0)
    profile = load_robot_config(source="smplx")
    mapping = "".join(f"  j_{t}: {b}\n" for t, b in profile.joint_mapping.items())
    height, base = profile.height_estimation, profile.base_orientation
    text = (
        f"type: joint_positions\nmotion: {renamed}\nsource: smplx\njoint_mapping:\n{mapping}"
        f"height_estimation: {{head: j_{height['head']}, feet: [j_{height['feet'][0]}, j_{height['feet'][1]}]}}\n"
        "base_orientation: {" + ", ".join(f"{k}: j_{v}" for k, v in base.items()) + "}\n"
    )
    renamed_config = write_yaml(tmp_path / "renamed.yaml", text)
    original_config = write_yaml(tmp_path / "original.yaml", f"type: joint_positions\nmotion: {short_clip}\nsource: smplx\n")
    for config, output in ((renamed_config, "renamed.npz"), (original_config, "original.npz")):
        assert main(["retarget", "--source-config", str(config), "--output", str(tmp_path / output)]) == 0, capsys.readouterr().err
    renamed_qpos = np.load(tmp_path / "renamed_retargeted.npz")["joint_pos"]
    original_qpos = np.load(tmp_path / "original_retargeted.npz")["joint_pos"]
    np.testing.assert_allclose(renamed_qpos, original_qpos, atol=1e-6)
