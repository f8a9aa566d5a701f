"""The OMOMO adapter on synthetic files of the dataset's layout (tests/omomo_synthetic.py)."""

from __future__ import annotations

import json
import pickle

import joblib
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from omniretarget_jax.body.names import SMPLX_BODY_JOINTS
from omniretarget_jax.cli import main
from omniretarget_jax.data_sources import create_data_source
from omniretarget_jax.data_sources.config import load_source_config
from omomo_synthetic import CARRY_GAP, OBJECT_SCALE, UPRIGHT, carry_sequence, write_omomo
from smplx_synthetic import REST_HEIGHT, REST_JOINTS


@pytest.fixture(scope="module")
def omomo(tmp_path_factory):
    folder = tmp_path_factory.mktemp("omomo")
    path, models = write_omomo(folder)
    return path, models


def load(path, models, **options):
    return create_data_source("omomo", path, {"model_directory": str(models), **options}).load()


def test_loads_body_joints_and_the_carried_box(omomo):
    path, models = omomo
    motion = load(*omomo)
    assert motion.target_names == SMPLX_BODY_JOINTS and motion.num_frames == 20
    assert motion.framerate == 30.0 and motion.source_path == str(path)
    sequence = joblib.load(path)[0]
    # known answers: the root turns about its rest joint, so pelvis = J0 + trans; the head sits
    # above it by the rest offset turned upright (body +Y up -> world +Z)
    np.testing.assert_allclose(motion.positions[:, 0], REST_JOINTS[0] + sequence["trans"], atol=1e-5)
    up = Rotation.from_rotvec(UPRIGHT).apply(REST_JOINTS[15] - REST_JOINTS[0])
    np.testing.assert_allclose(motion.positions[:, 15] - motion.positions[:, 0], np.tile(up, (20, 1)), atol=1e-5)
    assert motion.human_height == pytest.approx(REST_HEIGHT)

    track = motion.object_track
    assert track.name == "box" and motion.object_points.shape == (20, 50, 3)
    np.testing.assert_allclose(track.scales, OBJECT_SCALE)
    np.testing.assert_allclose(track.translations, sequence["obj_trans"][:, :, 0])
    wrists = motion.positions[:, list(motion.indices_of(["L_Wrist", "R_Wrist"]))]
    np.testing.assert_allclose(track.signed_distance(wrists), CARRY_GAP, atol=1e-4)  # scale applied
    np.testing.assert_allclose(track.signed_distance(motion.object_points), 0.0, atol=1e-9)
    assert motion.metadata["seq_name"] == "sub1_box_000" and motion.metadata["object_name"] == "box"
    assert motion.metadata["trans2joint"].shape == (3,) and motion.metadata["obj_com_pos"].shape == (20, 3)
    assert motion.metadata["gender"] == "neutral"  # "auto": no SMPLX_MALE in the folder
    assert load(*omomo, object_sample_points=7).object_points.shape == (20, 7, 3)


def test_reads_a_plain_pickle_list_and_picks_a_sequence(tmp_path):
    path, models = write_omomo(tmp_path, num_frames=5, sequences=3, plain_pickle=True)
    with pytest.raises(ValueError, match=r"holds 3 sequences \('sub1_box_000'.*choose one with the option sequence"):
        load(path, models)
    assert load(path, models, sequence="sub1_box_002").metadata["seq_name"] == "sub1_box_002"
    assert load(path, models, sequence=1).metadata["seq_name"] == "sub1_box_001"
    with pytest.raises(ValueError, match="no sequence named 'sub9_box_000'"):
        load(path, models, sequence="sub9_box_000")
    with pytest.raises(ValueError, match="sequence index 3 out of range"):
        load(path, models, sequence=3)


def test_yaml_config_resolves_the_folders(omomo, tmp_path):
    path, models = omomo
    config = tmp_path / "omomo.yaml"
    config.write_text(
        f"type: omomo\nmotion: {path}\nmodel_directory: {models}\nobject_directory: {path.parent / 'captured_objects'}\n"
        "sequence: sub1_box_000\nobject_sample_points: 10\n"
    )
    motion = load_source_config(config).load()
    assert motion.object_points.shape == (20, 10, 3)


def write_sequence(folder, models, change):
    sequence, _ = carry_sequence(models, 6)
    sequence = {**sequence, **change}
    for key in [k for k, v in change.items() if v is None]:
        del sequence[key]
    path = folder / "bad.p"
    with open(path, "wb") as handle:
        pickle.dump([sequence], handle)
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        ({"obj_rot": None}, r"sequence 0 lacks the keys \['obj_rot'\]"),
        ({"seq_name": 7}, "'seq_name' must be a string"),
        ({"seq_name": "sub1"}, "cannot tell the object from seq_name"),
        ({"obj_rot": np.zeros((6, 3))}, r"'obj_rot' must have shape \(6, 3, 3\), got \(6, 3\)"),
        ({"pose_body": np.zeros((6, 60))}, r"'pose_body' must have shape \(6, 63\)"),
        ({"trans": np.full((6, 3), np.nan)}, "'trans' has 18 NaN or infinite values"),
        ({"trans": np.zeros((1, 3))}, "at least 2 frames, got 1"),
        ({"obj_scale": np.zeros(6)}, "scales must be > 0"),
        ({"obj_rot": np.tile(2.0 * np.eye(3), (6, 1, 1))}, r"rotations\[0\] is not a rotation matrix"),
        ({"obj_trans": np.zeros((6, 2))}, r"'obj_trans' must have shape \(6, 3, 1\) or \(6, 3\)"),
        ({"gender": 3}, "'gender' must be a string"),
        ({"obj_trans": np.array([["a"] * 3] * 6)}, "'obj_trans' is not numeric"),
    ],
)
def test_bad_sequences_are_refused_naming_the_file_and_key(omomo, tmp_path, change, message):
    original, models = omomo
    path = write_sequence(tmp_path, models, change)
    with pytest.raises(ValueError, match=message) as info:
        load(path, models, object_directory=str(original.parent / "captured_objects"))
    assert str(path) in str(info.value)


def test_bad_files_are_refused(omomo, tmp_path):
    path, models = omomo
    with pytest.raises(FileNotFoundError, match="no such OMOMO file"):
        load(tmp_path / "none.p", models)
    garbage = tmp_path / "garbage.p"
    garbage.write_bytes(b"\x00\x01 not a pickle")
    with pytest.raises(ValueError, match="garbage.p: cannot read as a joblib/pickle file"):
        load(garbage, models)
    empty = tmp_path / "empty.p"
    joblib.dump([], empty)
    with pytest.raises(ValueError, match="expected a non-empty list"):
        load(empty, models)
    with pytest.raises(ValueError, match="pass model_directory"):
        create_data_source("omomo", path, {}).load()
    with pytest.raises(FileNotFoundError, match=r"no mesh for object 'box'.*box_cleaned_simplified.obj"):
        load(path, models, object_directory=str(tmp_path))
    with pytest.raises(ValueError, match="object_sample_points must be an integer >= 1"):
        load(path, models, object_sample_points=0)
    with pytest.raises(ValueError, match="unknown gender"):
        load(path, models, gender="other")


def test_cli_retargets_an_omomo_sequence_and_writes_the_scaled_object(tmp_path, capsys):
    path, models = write_omomo(tmp_path, num_frames=30)
    config = tmp_path / "omomo.yaml"
    config.write_text(f"type: omomo\nmotion: {path}\nmodel_directory: {models}\n")
    objects = tmp_path / "objects"
    flags = ["retarget", "--source-config", str(config), "--output", str(tmp_path / "out.npz")]
    assert main([*flags, "--scaled-objects", str(objects)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote: {objects / 'box_poses.json'}" in printed
    assert sorted(p.name for p in objects.iterdir()) == ["box.obj", "box_poses.json"]
    poses = json.loads((objects / "box_poses.json").read_text())
    scale = poses["source_to_robot_scale"]
    assert poses["frames"] == 30 and 0.5 < scale < 1.0 and poses["scale"] == [1.0] * 30
    box = trimesh.load(objects / "box.obj", force="mesh")
    # the mesh is at robot size: the source box's extents (half-size mesh times obj_scale) times s
    source_box = trimesh.load(path.parent / "captured_objects" / "box_cleaned_simplified.obj", force="mesh")
    np.testing.assert_allclose(box.extents, source_box.extents * OBJECT_SCALE * scale, rtol=1e-5)

    assert main(["retarget", "--output", str(tmp_path / "demo.npz"), "--scaled-objects", str(tmp_path / "none")]) == 1
    assert "--scaled-objects: the source motion has no object mesh" in capsys.readouterr().err
    assert not (tmp_path / "none").exists() and not list(tmp_path.glob("demo*"))
