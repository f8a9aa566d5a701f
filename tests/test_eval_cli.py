"""The eval command line: reports, dataset summary, plots, rejected clips and bad input."""

import json
import shutil

import numpy as np
import pytest
from conftest import shared_path
from matplotlib.image import imread
from robot_tracking import DEMO_SECONDS, ROBOT_MODELS, retargeter

from omniretarget_jax import from_profile
from omniretarget_jax.cli import main
from omniretarget_jax.data_sources.config import load_source_config
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.export import read_seed_npz, write_atomic_npz, write_seed_npz
from omniretarget_jax.metrics import evaluator_from_profile
from omniretarget_jax.robot.profile import load_robot_config

G1 = ROBOT_MODELS / "unitree_g1" / "unitree_g1.json"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 3 s demo clip as a .npy with its source config, its retargeted seed npz, and a
    profile whose only threshold rejects clips that do not keep every terrain contact (only
    clips evaluated with their source have that figure)."""
    root = tmp_path_factory.mktemp("eval")
    np.save(root / "walk.npy", demo_motion(duration=DEMO_SECONDS).positions)
    (root / "walk.yaml").write_text("type: smplx\nmotion: walk.npy\n")
    result = retargeter(str(G1)).retarget(load_source_config(root / "walk.yaml").load())  # compiled by clip_errors
    npz = write_seed_npz(root / "walk.npz", result.qpos, result.joint_names, result.framerate)
    profile = json.loads(G1.read_text())
    thresholds = {key: None for key in profile["quality_thresholds"]}
    profile["quality_thresholds"] = {**thresholds, "min_contact_preservation": 1.01}
    (root / "strict.json").write_text(json.dumps(profile))
    return root, npz, result


def _valid_png(path):
    assert path.read_bytes()[:8] == PNG
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_eval_one_result_with_its_source(clip, capsys):
    root, npz, result = clip
    out = root / "one"
    code = main(["eval", str(npz), "--source-config", str(root / "walk.yaml"), "--output", str(out),
                 "--robot-config", str(root / "strict.json")])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "no preparation record" in captured.err  # written by write_seed_npz, not retarget
    report = json.loads((out / "walk_retargeted.json").read_text())
    expected = evaluator_from_profile(retargeter(str(G1)), load_robot_config(G1)).evaluate(result).figures
    for name in ("tracking_error_mean_m", "contact_preservation", "foot_sliding_duration", "penetration_max_depth_m"):
        assert report["figures"][name] == pytest.approx(expected[name], rel=1e-9, abs=1e-12)
    assert len(report["per_frame"]["penetration_depth_m"]) == len(result.qpos)
    for plot in ("penetration", "feet", "joints"):
        _valid_png(out / f"walk_retargeted_{plot}.png")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clips"] == 1 and summary["rejected"][0]["clip"] == "walk_retargeted"
    assert summary["rejected"][0]["reasons"][0].startswith("contact_preservation ")
    printed = captured.out
    assert "| tracking_error_mean_m | 1 |" in printed and "Rejected clips:" in printed
    assert (out / "summary.md").read_text().startswith("1 clips: 0 accepted, 1 rejected")


def test_eval_a_folder_of_results_and_sidecars(clip, capsys):
    root, npz, result = clip
    folder = root / "dataset"
    evaluator = evaluator_from_profile(retargeter(str(G1)), load_robot_config(G1))
    with_sidecar = write_seed_npz(folder / "a" / "walk.npz", result.qpos, result.joint_names, result.framerate)
    with_sidecar.with_suffix(".json").write_text(evaluator.evaluate(result, clip="a/walk.npy").to_json(per_frame=False))
    write_seed_npz(folder / "b" / "bare.npz", result.qpos, result.joint_names, result.framerate)
    out = root / "folder"
    assert main(["eval", str(folder), "--output", str(out), "--robot-config", str(root / "strict.json")]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clips"] == 2 and summary["accepted"] == 1
    assert summary["figures"]["penetration_max_depth_m"]["clips"] == 2
    assert summary["figures"]["tracking_error_mean_m"]["clips"] == 1  # only the sidecar had the source
    assert [r["clip"] for r in summary["rejected"]] == ["a/walk.npy"]  # thresholds applied again
    bare = json.loads((out / "b" / "bare_retargeted.json").read_text())
    assert bare["figures"]["tracking_error_mean_m"] is None and bare["settings"]["source"] is False
    _valid_png(out / "b" / "bare_retargeted_feet.png")
    assert not (out / "a").exists()  # summarised from its sidecar, nothing recomputed


def test_eval_bad_input_is_named(clip, tmp_path, capsys):
    root, npz, result = clip
    missing = tmp_path / "nowhere_retargeted.npz"
    assert main(["eval", str(missing), "--output", str(tmp_path / "o")]) == 2
    assert str(missing) in capsys.readouterr().err
    broken = write_atomic_npz(tmp_path / "broken_retargeted.npz", framerate=np.float64(30.0), joint_names=np.array(["a"]))
    assert main(["eval", str(broken), "--output", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert str(broken) in err and "'joint_pos'" in err
    wrong = write_seed_npz(tmp_path / "wrong.npz", result.qpos[:, :10], [f"j{i}" for i in range(3)], 30.0)
    assert main(["eval", str(wrong), "--output", str(tmp_path / "o")]) == 1
    assert "joint_names" in capsys.readouterr().err
    folder = tmp_path / "folder"
    write_seed_npz(folder / "x.npz", result.qpos, result.joint_names, result.framerate)
    (folder / "x_retargeted.json").write_text('{"frames": 3}')
    assert main(["eval", str(folder), "--output", str(tmp_path / "p")]) == 1
    err = capsys.readouterr().err
    assert "x_retargeted.json" in err and "not a quality report" in err
    assert not list((tmp_path / "o").glob("*.png"))  # nothing written for a bad result
    short = write_seed_npz(tmp_path / "short.npz", result.qpos[:40], result.joint_names, result.framerate)
    assert main(["eval", str(short), "--source-config", str(root / "walk.yaml"), "--output", str(tmp_path / "q")]) == 1
    assert "40 frames" in capsys.readouterr().err


# -- a climbing clip on its terrain: eval prepares the source from the preparation record -------


def climbing_clip(folder, start: float, seconds: float):
    """seconds of the shared climbing clip seq_0 from start (joints_120fps.npy with its
    meta.json) in folder; its terrain."""
    source = shared_path("mocap_climb", "seq_0")
    folder.mkdir(parents=True, exist_ok=True)
    first = int(start * 120)
    np.save(folder / "climb.npy", np.load(source / "joints_120fps.npy")[first : first + int(seconds * 120) + 1])
    shutil.copy(source / "meta.json", folder / "meta.json")
    return folder / "climb.npy", source / "terrain.obj"


@pytest.fixture(scope="module")
def climb(tmp_path_factory):
    """2 s of climbing seq_0 on the 0.5 m box (from 4.5 s; 61 frames at the solver rate),
    retargeted by the CLI on its terrain, scaled with the clip."""
    root = tmp_path_factory.mktemp("climb")
    motion, terrain = climbing_clip(root, 4.5, 2.0)
    config = root / "climb.yaml"
    config.write_text(f"type: joint_positions\nmotion: climb.npy\nsource: mocap\nterrain: {terrain}\n")
    argv = ["retarget", "--source-config", str(config), "--output", str(root / "climb"),
            "--output-scaled-terrain", str(root / "scaled.obj")]  # fmt: skip
    assert main(argv) == 0
    return root, config, terrain


def test_eval_prepares_a_climbing_clip_as_the_retargeter_did(climb, capsys):
    root, config, terrain = climb
    record = json.loads((root / "climb_retargeted_preparation.json").read_text())
    assert record["version"] == 1 and record["terrain_scaling"] is True
    assert record["source"]["terrain"] == str(terrain) and record["source"]["source"] == "mocap"
    out = root / "eval"
    assert main(["eval", str(root / "climb_retargeted.npz"), "--output", str(out), "--no-plots"]) == 0
    report = json.loads((out / "climb_retargeted.json").read_text())

    motion = load_source_config(config).load()
    profile = load_robot_config(G1, source="mocap")
    in_process = from_profile(profile, source_target_names=motion.target_names, terrain_mesh_path=str(terrain))
    result = in_process.retarget(motion, enable_terrain_scaling=True)
    np.testing.assert_array_equal(read_seed_npz(root / "climb_retargeted.npz")[0], result.qpos)
    expected = evaluator_from_profile(in_process, profile).evaluate(result, in_process.solved_terrain(result.prepared))
    assert report["settings"]["terrain"] == "mesh" and report["scale"] == pytest.approx(result.scale, abs=1e-12)
    compared = 0
    for name, value in expected.figures.items():
        if isinstance(value, float):
            assert report["figures"][name] == pytest.approx(value, abs=1e-6), name
            compared += 1
        else:
            assert report["figures"][name] == value, name
    assert compared > 10 and report["figures"]["contact_preservation"] is not None
    print(f"climb seq_0, 4.5-6.5 s: contact preservation {expected.figures['contact_preservation']:.3f}, "
          f"tracking error {expected.figures['tracking_error_mean_m'] * 100:.2f} cm")  # fmt: skip


def test_eval_checks_the_preparation_record(climb, tmp_path, capsys):
    root, config, _ = climb
    npz = shutil.copy(root / "climb_retargeted.npz", tmp_path / "climb_retargeted.npz")
    record = json.loads((root / "climb_retargeted_preparation.json").read_text())
    path = tmp_path / "climb_retargeted_preparation.json"

    def evaluate(changed: dict, *flags) -> tuple[int, str]:
        path.write_text(json.dumps({**record, **changed}))
        code = main(["eval", str(npz), "--output", str(tmp_path / "o"), "--no-plots", *flags])
        return code, capsys.readouterr().err

    code, err = evaluate({"version": 2})
    assert code == 2 and str(path) in err and "'version'" in err
    code, err = evaluate({"terrain_scaling": "yes"})
    assert code == 2 and "'terrain_scaling'" in err
    code, err = evaluate({"source": {**record["source"], "units": "parsec"}})
    assert code == 2 and "parsec" in err
    code, err = evaluate({"scale": record["scale"] * 1.01})
    assert code == 1 and str(path) in err and "'scale'" in err and "changed since" in err
    other = tmp_path / "other.yaml"
    other.write_text(f"type: joint_positions\nmotion: {root / 'climb.npy'}\nsource: smplx\n")
    code, err = evaluate({}, "--source-config", str(other))
    assert code == 2 and "'source'" in err and str(path) in err
    code, err = evaluate({}, "--terrain", str(root / "scaled.obj"))
    assert code == 2 and "--terrain" in err
