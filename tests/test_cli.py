"""The retarget command line and the seed-schema npz writer."""

import subprocess
import sys

import numpy as np
import pytest

from omniretarget_jax.cli import main
from omniretarget_jax.demo import demo_motion
from omniretarget_jax.export import read_csv, retargeted_path, write_seed_npz


@pytest.fixture(scope="module")
def clip_npy(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "walk.npy"
    np.save(path, demo_motion(duration=2.0).positions)
    return path


def test_retargeted_path_normalises_the_name(tmp_path):
    assert retargeted_path(tmp_path / "a.npz").name == "a_retargeted.npz"
    assert retargeted_path(tmp_path / "a").name == "a_retargeted.npz"
    assert retargeted_path(tmp_path / "a_retargeted.npz").name == "a_retargeted.npz"


def test_write_seed_npz_round_trip(tmp_path):
    qpos = np.random.default_rng(0).normal(size=(5, 10))
    path = write_seed_npz(tmp_path / "x.npz", qpos, [f"j{i}" for i in range(3)], 30.0)
    data = np.load(path)
    np.testing.assert_array_equal(data["joint_pos"], qpos[:, 7:])
    np.testing.assert_array_equal(data["base_pos_w"], qpos[:, :3])
    np.testing.assert_array_equal(data["base_quat_w"], qpos[:, 3:7])
    assert list(data["joint_names"]) == ["j0", "j1", "j2"]
    assert float(data["framerate"]) == 30.0
    assert [p.name for p in tmp_path.iterdir()] == ["x_retargeted.npz"]  # no temporary left


def test_cli_writes_the_seed_schema(clip_npy, tmp_path, capsys):
    assert main(["retarget", "--motion", str(clip_npy), "--output", str(tmp_path / "out.npz")]) == 0
    printed = capsys.readouterr().out
    assert "source-to-robot scale" in printed and "frames: 60" in printed
    assert "wrote:" in printed and "frames/s" in printed
    data = np.load(tmp_path / "out_retargeted.npz")
    assert data["joint_pos"].shape == (60, 29)
    assert data["base_pos_w"].shape == (60, 3)
    assert data["base_quat_w"].shape == (60, 4)
    assert data["joint_names"].shape == (29,)
    np.testing.assert_allclose(np.linalg.norm(data["base_quat_w"], axis=1), 1.0, atol=1e-9)


def test_cli_writes_every_selected_format(clip_npy, tmp_path, capsys):
    flags = ["retarget", "--motion", str(clip_npy), "--output", str(tmp_path / "walk.npz")]
    assert main([*flags, "--format", "beyondmimic", "csv", "--beyondmimic-fps", "60"]) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "walk_retargeted.csv", "walk_retargeted_beyondmimic.npz", "walk_retargeted_preparation.json"
    ]
    assert f"wrote: {tmp_path / 'walk_retargeted.csv'}" in printed
    data = np.load(tmp_path / "walk_retargeted_beyondmimic.npz")
    assert data["fps"].tolist() == [60] and data["joint_pos"].shape == (119, 29)  # 59 / 30 s at 60 frames/s
    rows = read_csv(tmp_path / "walk_retargeted.csv")
    np.testing.assert_allclose(data["body_pos_w"][::2, 0], rows[:, :3], atol=1e-12)  # root body = base
    assert rows.shape == (60, 36)
    np.testing.assert_allclose(data["joint_pos"][::2], rows[:, 7:], atol=1e-12)  # both from the 30 frames/s solve


def test_cli_refuses_a_bad_output_rate(clip_npy, tmp_path, capsys):
    flags = ["retarget", "--motion", str(clip_npy), "--output", str(tmp_path / "o.npz"), "--csv-fps", "-1"]
    assert main(flags) == 1
    assert "--csv-fps" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_module_entry_point_equals_the_subcommand(clip_npy, tmp_path):
    assert main(["--motion", str(clip_npy), "--output", str(tmp_path / "a.npz")]) == 0
    subprocess.run(
        [sys.executable, "-m", "omniretarget_jax.main", "--motion", str(clip_npy), "--output", str(tmp_path / "b.npz")],
        check=True, capture_output=True,
    )
    a, b = np.load(tmp_path / "a_retargeted.npz"), np.load(tmp_path / "b_retargeted.npz")
    for key in ("joint_pos", "base_pos_w", "base_quat_w"):
        np.testing.assert_allclose(a[key], b[key], atol=1e-6)


def test_cli_reports_a_missing_motion_file_and_writes_nothing(tmp_path, capsys):
    missing = tmp_path / "nowhere.npy"
    assert main(["retarget", "--motion", str(missing), "--output", str(tmp_path / "o.npz")]) == 1
    assert str(missing) in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_cli_rejects_an_unknown_subcommand(capsys):
    assert main(["convert-everything"]) == 2
    assert "convert-everything" in capsys.readouterr().err


def test_top_level_help_lists_every_subcommand(capsys):
    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name in ("retarget", "batch", "eval", "make-profile"):
        assert sum(line.split()[:1] == [name] and len(line.split()) > 1 for line in lines) == 1, name


def test_version_is_the_installed_package_version(capsys):
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out == f"omniretarget-jax {version('omniretarget-jax')}\n"


@pytest.mark.parametrize("command", [[], ["retarget"], ["batch"], ["eval"], ["make-profile"]])
def test_help_prints_only_the_help(command):
    """stdout of `omniretarget-jax [SUBCOMMAND] --help` is the help alone (no import-time notice)."""
    code = "import sys; from omniretarget_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    done = subprocess.run([sys.executable, "-c", code, *command, "--help"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: omniretarget-jax {command[0] if command else '['}"), done.stdout[:200]
    assert "Failed to import" not in done.stdout + done.stderr


@pytest.mark.parametrize("command", ["retarget", "batch", "eval"])
def test_help_names_the_shipped_profiles(command, capsys):
    from omniretarget_jax.robot import default_profile_path

    names = [path.stem for path in default_profile_path().parent.parent.glob("*/*.json")]
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.replace("│", " ").split())
    assert len(names) == 6
    for name in names:
        assert name in text, name
