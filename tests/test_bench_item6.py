"""scripts/bench.py figures: issue 23 item 6 (floating frames, the targets), the batch
benchmarks' profile, and the predicted host bound."""
import json

import numpy as np
from bench_script import bench


def test_floating_frames_counts_both_robot_feet_up_while_a_source_foot_is_down():
    robot = np.array([[0.05, 0.04], [0.05, 0.01], [0.05, 0.04], [0.031, 0.2]])  # (T, 2) clearance
    source = np.array([[0.2, 0.02, 0.3], [0.0, 0.0, 0.0], [0.2, 0.1, 0.04], [0.03, 0.5, 0.5]])  # (T, P)
    # frame 0: both up, a source point down; 1: a robot foot down; 2: the source in the air too; 3: both up
    assert bench.floating_frames(robot, source) == 2


def test_item6_targets_name_the_failing_figure():
    figures = {
        "penetration_max_mm": 0.0, "penetration_duration": 0.0, "self_penetration_max_mm": 10.2,
        "foot_sliding_duration": 0.0, "contact_preservation": 0.9, "tracking_error_mean_cm": 3.5,
        "tracking_error_max_cm": 15.1, "floating_frames": 0,
    }
    failed = [name for name, test in bench.ITEM6_TARGETS.items() if not test(figures)]
    assert failed == ["self_penetration_max_mm <= 10", "tracking_error_max_cm <= 15"]


def test_the_batch_benchmarks_profile_file_loads(tmp_path):
    from omniretarget_jax import load_robot_config

    path = tmp_path / "profile.json"
    path.write_text(json.dumps(bench.converter_profile({"topology_interval": 8, "ground_grid_size": None})))
    loaded = load_robot_config(path)
    assert loaded.retargeting.preparation.topology_interval == 8
    assert loaded.retargeting.preparation.ground_grid_size == load_robot_config().retargeting.preparation.ground_grid_size


def test_the_host_bound_is_the_lesser_bound_and_none_for_a_lead_figure_lost_in_noise():
    bound = bench.host_bound(0.3, 30.0, 300, 16)
    assert bound["lead_bound_frames_per_s"] == 1_000_000 and bound["workers_bound_frames_per_s"] == 500_000
    assert bound["end_to_end_bound_frames_per_s"] == 500_000
    noisy = bench.host_bound(-0.78, 30.0, 300, 16)  # two runs' difference below zero
    assert noisy["lead_bound_frames_per_s"] is None and noisy["end_to_end_bound_frames_per_s"] == 500_000
    assert bench.host_bound(0.0, None, 300, 16)["end_to_end_bound_frames_per_s"] is None


def test_the_lead_cpu_per_clip_leaves_the_programs_build_threads_out():
    """The converter's lead CPU per added clip: the difference of two runs' Python threads, the
    threads that load the programs (once per run, by a varying amount) left out."""
    from omniretarget_jax.batch import PROGRAM_THREAD

    once = {"MainThread": 0.25, f"{PROGRAM_THREAD}-solve": 0.27, "omniretarget-launch_": 0.02}
    more = {"MainThread": 0.31, f"{PROGRAM_THREAD}-solve": 0.19, "omniretarget-launch_": 0.02, "omniretarget-stack_": 0.02}
    assert abs(bench.lead_cpu_per_clip(once, more, 192) - 0.08 / 192) < 1e-12


def test_a_thread_that_ends_during_the_run_counts_to_its_end(monkeypatch):
    """The lead's threads' CPU: a thread that starts and ends during the run counts in full,
    its CPU read as it ends, whatever the 20-ms samples saw of it (here none: /proc unread)."""
    import threading
    import time

    def unread(tid, ticks):
        raise OSError("not sampled")

    def burn() -> None:
        started = time.thread_time()
        while time.thread_time() - started < 0.05:
            pass

    def run() -> None:
        thread = threading.Thread(target=burn, name="burner")
        thread.start()
        thread.join()

    monkeypatch.setattr(bench, "thread_cpu_s", unread)
    by_thread = {}
    python, _ = bench.python_threads_cpu_s(run, by_thread)
    assert by_thread["burner"] >= 0.05 and python >= 0.05, by_thread
    assert threading.Thread.run.__name__ == "run"  # put back
