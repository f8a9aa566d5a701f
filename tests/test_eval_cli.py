"""The eval command line: reports, dataset summary, plots, rejected clips and bad input."""

import json

import numpy as np
import pytest
from matplotlib.image import imread
from robot_tracking import DEMO_SECONDS, ROBOT_MODELS, retargeter

from omniretarget_jax.cli import main
from omniretarget_jax.data_sources.config import load_source_config
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.export import write_atomic_npz, write_seed_npz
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
    printed = capsys.readouterr().out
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
