"""The batch engine and the dataset converter."""

import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import shared_path
from quality_tolerances import TERRAIN_MESH_DEPTH, compare

from omniretarget_jax import batch as engine, dataset, demo_motion, workers
from omniretarget_jax.batch import batch_sizes_for, run_batch
from omniretarget_jax.cli import main
from omniretarget_jax.cli.batch import Progress
from omniretarget_jax.conversion import ClipWriter
from omniretarget_jax.demo import carry_box
from omniretarget_jax.files import remove_stale_temporaries
from omniretarget_jax.metrics import QualityReport
from omniretarget_jax.preparation_record import read_record, record_path
from omniretarget_jax.prepare import PreparedClip
from omniretarget_jax.solve.buckets import (
    pad_problem,
    problem_spec,
    problem_spec_like,
    stack_on_device,
    stack_problems,
    to_device,
)


@pytest.fixture(scope="module")
def retargeter(small_retargeter):
    """The engine's tests run on the small test humanoid (conftest.py): the engine does not
    depend on the robot, and its programs compile in half the G1's time. The converter's tests
    below run the shipped G1 profile through the command line."""
    return small_retargeter


@pytest.fixture(scope="module")
def clips():
    """Four short clips in two length buckets (64 and 80 frames at 30 frames/s)."""
    return [demo_motion(duration=d) for d in (2.0, 2.5, 1.9, 2.4)]


def test_batch_equals_one_clip_results(retargeter, clips):
    batch = retargeter.retarget_batch(clips, workers=0)
    assert [len(r.qpos) for r in batch] == [60, 75, 57, 72]
    for clip, result in zip(clips, batch):
        single = retargeter.retarget(clip)
        np.testing.assert_allclose(result.qpos[:, 7:], single.qpos[:, 7:], rtol=0, atol=1e-4)
        np.testing.assert_allclose(result.qpos, single.qpos, rtol=0, atol=1e-6)
        assert result.scale == single.scale


def test_worker_processes_give_the_same_results(retargeter, clips, tmp_path, monkeypatch):
    """Clips prepared in worker processes come back through clip files, removed after the run."""
    monkeypatch.setattr(engine, "clip_file_folder", lambda: str(tmp_path))
    serial = retargeter.retarget_batch(clips[:2], workers=0)
    pooled = retargeter.retarget_batch(clips[:2], workers=2)
    for a, b in zip(serial, pooled):
        np.testing.assert_array_equal(a.qpos, b.qpos)
        np.testing.assert_array_equal(a.prepared.problem.laplacian_sqrt, b.prepared.problem.laplacian_sqrt)
        np.testing.assert_array_equal(a.prepared.motion.positions, b.prepared.motion.positions)
    assert list(tmp_path.iterdir()) == []


def test_clip_that_cannot_go_in_a_clip_file_comes_back_itself(retargeter, clips, tmp_path, monkeypatch):
    monkeypatch.setattr(workers, "_worker_preparer", retargeter.setup())
    path = str(tmp_path / "0.pkl")
    on_file = workers.prepare_in_worker(clips[0], path)
    assert isinstance(on_file, workers.ClipOnFile) and on_file.path == on_file.problem.path == path
    written = workers.read_clip(path)
    itself = workers.prepare_in_worker(clips[0], str(tmp_path / "missing" / "0.pkl"))
    assert isinstance(itself, PreparedClip)
    np.testing.assert_array_equal(itself.problem.targets, written.problem.targets)


def test_the_lead_stacks_a_clip_files_problem_rows(retargeter, clips, tmp_path, monkeypatch):
    """A clip file holds the pickled clip (read_clip: the PreparedClip whole) and then its
    problem's device rows, padded to its bucket and cast, which stack_on_device reads into the
    arrays the problem itself stacks to (a clip with an object too). With a finishing step in
    the workers the lead unpickles no clip file."""
    for number, motion in enumerate((clips[1], carry_box(duration=0.5))):
        prepared = retargeter.setup()(motion)
        path = str(tmp_path / f"{number}.pkl")
        on_file = workers.write_clip(prepared, path)
        whole = workers.read_clip(path)
        np.testing.assert_array_equal(whole.motion.positions, prepared.motion.positions)
        np.testing.assert_array_equal(whole.problem.targets, prepared.problem.targets)
        assert whole.scale == prepared.scale and whole.terrain.scale == prepared.terrain.scale
        assert os.path.getsize(path) == on_file.offset + sum(row.nbytes for row in on_file.rows)
        assert on_file.num_frames == prepared.problem.num_frames
        assert (on_file.object is None) == (prepared.problem.object is None)
        length = engine.bucket_length(prepared.problem.num_frames)
        from_file = jax.device_get(stack_on_device([on_file, on_file], length, 3))
        in_memory = jax.device_get(stack_on_device([prepared.problem, prepared.problem], length, 3))
        assert jax.tree.structure(from_file) == jax.tree.structure(in_memory)
        for a, b in zip(jax.tree.leaves(from_file), jax.tree.leaves(in_memory), strict=True):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)

    def no_whole_clip(path):
        raise AssertionError(f"the lead read all of {path}")

    monkeypatch.setattr(engine, "read_clip", no_whole_clip)
    from worker_probe import Frames

    items = list(run_batch(retargeter, clips, workers=2, max_batch=2, finish=Frames()))
    assert [item.error for item in items] == [None] * len(clips)
    assert sorted(item.finished for item in items) == sorted(len(r.qpos) for r in retargeter.retarget_batch(clips, workers=0))


def test_batch_size_does_not_change_results(retargeter, clips):
    """The same clips solved two at a time and four at a time (with filler lanes)."""
    small = retargeter.retarget_batch(clips, workers=0, max_batch=2)
    large = retargeter.retarget_batch(clips, workers=0, max_batch=64)
    for a, b in zip(small, large):
        np.testing.assert_array_equal(a.qpos, b.qpos)


def test_programs_are_built_before_any_clip_is_prepared(retargeter, clips, monkeypatch):
    """With at least max_batch jobs, the first full batch's programs start building (loading,
    on a second run) from the first job's frame count, while its clips are still prepared; the
    shapes are those its prepared clips then stack to."""
    from omniretarget_jax.batch import BatchSolver
    from omniretarget_jax.robot_setup import RobotSetup

    warm_up, prepare, started, prepared_first = BatchSolver.warm_up, RobotSetup.__call__, threading.Event(), []
    specs = []

    def recorded_warm_up(self, spec):
        specs.append(spec)
        started.set()
        warm_up(self, spec)

    def waiting_prepare(self, motion):
        prepared_first.append(started.wait(timeout=20))  # the programs' build began first
        return prepare(self, motion)

    monkeypatch.setattr(BatchSolver, "warm_up", recorded_warm_up)
    monkeypatch.setattr(RobotSetup, "__call__", waiting_prepare)
    results = retargeter.retarget_batch([clips[0], clips[2]], workers=0, max_batch=2)
    assert prepared_first and all(prepared_first) and len(specs) == 1
    shapes = lambda tree: jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), tree)  # noqa: E731
    problem = results[0].prepared.problem
    assert shapes(specs[0]) == shapes(problem_spec_like(problem, 2, engine.bucket_length(problem.num_frames)))


def test_only_the_calling_thread_parses_python_while_the_programs_warm_up(retargeter, clips, monkeypatch, tmp_path):
    """The programs' source digest parses the package's files (ast.parse) and np.load parses each
    clip file's header: on CPython 3.11 two threads in ast.parse at once can break every later
    parse of the process (SystemError: AST constructor recursion depth mismatch; seen on this
    machine, every clip of a converter run failing). So the warm-up threads parse nothing:
    every parse of a batch of clip files is made in the thread that runs it."""
    import ast

    from omniretarget_jax.solve import programs

    paths = []
    for i in (0, 2):
        paths.append(tmp_path / f"clip{i}.npy")
        np.save(paths[-1], clips[i].positions)
    parse, threads = ast.parse, set()

    def recorded_parse(*args, **kwargs):
        threads.add(threading.current_thread().name)
        return parse(*args, **kwargs)

    monkeypatch.setattr(ast, "parse", recorded_parse)
    programs.source_digest.cache_clear()
    try:
        items = list(run_batch(retargeter, paths, workers=0, max_batch=2))
    finally:
        programs.source_digest.cache_clear()
    assert all(item.error is None for item in items) and len(items) == 2
    assert threads == {threading.current_thread().name}


def test_batch_that_exhausts_device_memory_is_split(retargeter, clips, monkeypatch):
    """Stacking more than one clip on the device fails as XLA does when out of memory; the
    batch is split until it fits and every clip still gets the one-clip result."""
    from omniretarget_jax.batch import BatchSolver

    stack, sizes = BatchSolver.stack, []

    def small_device(self, problems, length, batch):
        sizes.append(len(problems))
        if len(problems) > 1:
            raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate")
        return stack(self, problems, length, batch)

    monkeypatch.setattr(BatchSolver, "stack", small_device)
    split = retargeter.retarget_batch(clips[:2] + clips[3:], workers=0, max_batch=4)
    monkeypatch.undo()
    whole = retargeter.retarget_batch(clips[:2] + clips[3:], workers=0, max_batch=4)
    assert max(sizes) > 1 and 1 in sizes
    for a, b in zip(split, whole):
        np.testing.assert_allclose(a.qpos, b.qpos, rtol=0, atol=1e-6)


def test_bad_clip_is_reported_and_the_rest_converted(retargeter, clips):
    bad = clips[0].positions.copy()
    bad[3, 2] = np.nan
    items = {item.index: item for item in run_batch(retargeter, [clips[0].positions, bad, clips[1]], workers=0)}
    assert items[1].error is not None and "non-finite" in str(items[1].error)
    assert items[0].result is not None and items[2].result is not None


@pytest.mark.parametrize("bad", ["non-finite", "exit code 9"])
def test_worker_jobs_of_several_clips_report_a_bad_clip_alone(retargeter, clips, bad):
    """Eight clips on two workers go in jobs of two (batch.CLIPS_PER_JOB at most); the bad
    clip fails alone, with its error, and the others, of its job too, equal the serial solve:
    a clip with a NaN, or one whose preparation ends its worker process (a crash, the
    out-of-memory killer: the worker is replaced and the job's other clip runs again)."""
    from worker_probe import WorkerEndingClip

    if bad == "non-finite":
        bad_clip = clips[0].positions.copy()
        bad_clip[3, 2] = np.nan
    else:
        bad_clip = WorkerEndingClip()
    jobs = [clips[0], clips[1], bad_clip, clips[2], clips[3], clips[0], clips[1], clips[2]]
    items = {item.index: item for item in run_batch(retargeter, jobs, workers=2, max_batch=2)}
    assert bad in str(items[2].error), items[2].error
    assert all(items[i].error is None for i in items if i != 2), [repr(items[i].error) for i in items if i != 2]
    serial = retargeter.retarget_batch(clips, workers=0, max_batch=2)
    for index, clip in enumerate([0, 1, None, 2, 3, 0, 1, 2]):
        if clip is not None:
            np.testing.assert_array_equal(items[index].result.qpos, serial[clip].qpos)


def test_a_clip_whose_finishing_ends_its_worker_fails_alone(retargeter, clips):
    """The same where the finishing step ends the worker: the clips of its job, finished before
    it or not, are finished again by the replacement (a worker removes a job's clip files once
    it has sent the job's outcomes)."""
    from worker_probe import EndingFrames

    items = {item.index: item for item in run_batch(retargeter, clips * 2, workers=2, max_batch=4, finish=EndingFrames(5))}
    assert "exit code 9" in str(items[5].error), items[5].error
    assert {i: items[i].finished for i in items if i != 5} == {i: len(clips[i % 4].positions) for i in range(8) if i != 5}


def test_workers_prepare_before_they_finish_while_the_device_needs_clips(retargeter, monkeypatch):
    """Finishing jobs wait in the lead while clips are left to prepare and fewer than
    PREPARED_AHEAD full batches of prepared clips are unsolved: the device is fed first. Each
    finishing job's submission records (clips not yet sent to prepare, prepared and unsolved).
    The clips load slowly and the program is built first, so that the solves keep up with the
    preparation."""
    from worker_probe import Frames, SlowClip

    motion = demo_motion(duration=1.0)
    jobs = [SlowClip(motion, 0.03)] * 80
    max_batch = 8
    retargeter.retarget_batch([motion] * max_batch, max_batch=max_batch, workers=0)  # the program
    ahead = engine.PREPARED_AHEAD * max_batch
    counts = {"sent": 0, "prepared": 0, "solved": 0}
    finishing, preparation_jobs = [], []
    submit, arrived, collect = engine.WorkerPool.submit, engine.WorkerPool.arrived, engine.Launcher.collect

    def counted_submit(self, function, calls, tag, files=None):
        if tag[0] == "prepare":
            counts["sent"] += len(calls)
            preparation_jobs.append(len(calls))
        else:
            finishing.append((len(jobs) - counts["sent"], counts["prepared"] - counts["solved"]))
        return submit(self, function, calls, tag, files)

    def counted_arrived(self, timeout):
        came = arrived(self, timeout)
        counts["prepared"] += sum(len(outcomes) for (kind, _), outcomes in came if kind == "prepare")
        return came

    def counted_collect(self, *args, **kwargs):
        for solved in collect(self, *args, **kwargs):
            counts["solved"] += len(solved.clips)
            yield solved

    monkeypatch.setattr(engine.WorkerPool, "submit", counted_submit)
    monkeypatch.setattr(engine.WorkerPool, "arrived", counted_arrived)
    monkeypatch.setattr(engine.Launcher, "collect", counted_collect)
    items = list(run_batch(retargeter, jobs, workers=2, max_batch=max_batch, finish=Frames()))
    assert [item.error for item in items] == [None] * len(jobs)
    assert {item.finished for item in items} == {30}
    assert finishing and all(left == 0 or unsolved >= ahead for left, unsolved in finishing), finishing
    # jobs of CLIPS_PER_JOB for the first batches, larger between, small again at the end
    first = preparation_jobs[: ahead // workers.CLIPS_PER_JOB]
    assert sum(preparation_jobs) == len(jobs) and first == [workers.CLIPS_PER_JOB] * len(first), preparation_jobs
    assert max(preparation_jobs) > workers.CLIPS_PER_JOB >= preparation_jobs[-1], preparation_jobs


def test_the_lead_waits_for_workers_and_solves_without_polling(retargeter, clips, monkeypatch):
    """The lead's loop waits on the pool's queue with no timeout (a solved batch wakes it,
    Launcher.on_solved = WorkerPool.wake): no 5-ms polls while a batch solves, which on two cores
    cost it more CPU per clip than any of its work."""
    timeouts, arrived = [], engine.WorkerPool.arrived

    def recorded(self, timeout):
        timeouts.append(timeout)
        return arrived(self, timeout)

    monkeypatch.setattr(engine.WorkerPool, "arrived", recorded)
    items = list(run_batch(retargeter, clips * 3, workers=2, max_batch=2))
    assert [item.error for item in items] == [None] * 12
    assert timeouts and set(timeouts) == {None}, timeouts


def test_a_worker_job_gives_each_calls_outcome():
    outcomes = workers.run_each(divmod, [(7, 2), (1, 0), (9, 3)])
    assert outcomes[0] == (3, 1) and isinstance(outcomes[1], ZeroDivisionError) and outcomes[2] == (3, 0)
    delivered = pickle.loads(pickle.dumps(outcomes[1]))  # as the lead receives it from a worker
    assert delivered.__traceback__ is None and "ZeroDivisionError" in dataset.error_traceback(delivered)
    assert "run_each" in dataset.error_traceback(delivered)


def test_problem_spec_is_what_stack_on_device_puts_on_the_device(retargeter, clips):
    """The shapes a program is compiled for before its clips are prepared (problem_spec) are those
    of the stacked clips it then solves, with and without a moving object."""
    for motion in (clips[0], carry_box(duration=0.5)):
        problem = retargeter.prepare(motion, None, False).problem
        stacked = stack_on_device([problem], 64, 2)
        shapes = lambda tree: jax.tree.map(lambda a: (a.shape, np.dtype(a.dtype)), tree)  # noqa: E731
        assert shapes(problem_spec_like(problem, 2, 64)) == shapes(stacked)
        nodes = None if problem.object is None else retargeter.settings.scene.object_grid_nodes
        interval = retargeter.settings.preparation.topology_interval
        spec = problem_spec(2, 64, len(retargeter.mapping.body_names), retargeter.model.nq, nodes, interval)
        assert shapes(spec) == shapes(stacked)
        assert jax.tree.structure(spec) == jax.tree.structure(stacked)  # the interval too (static)
        assert stacked.laplacian_sqrt.shape[1] == -(-64 // interval) and interval > 1  # one C per block


def test_stack_on_device_equals_pad_stack_and_convert(retargeter, clips):
    """The one-copy stacking of a launch equals padding, stacking and converting each clip, filler
    lanes (repeats of the first clip) included."""
    carried = retargeter.prepare(carry_box(duration=0.5), None, False).problem
    for problems in ([retargeter.prepare(clip, None, False).problem for clip in clips[:3]], [carried] * 2):
        fused = stack_on_device(problems, 80, 4)
        reference = to_device(stack_problems([pad_problem(p, 80) for p in [*problems, *[problems[0]] * (4 - len(problems))]]))
        assert jax.tree.structure(fused) == jax.tree.structure(reference)
        for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(fused), jax.tree.leaves(reference)):
            a, b = np.asarray(a), np.asarray(b)
            assert a.dtype == b.dtype, path
            np.testing.assert_array_equal(a, b, err_msg=str(path))


def test_batch_sizes_are_powers_of_two():
    assert batch_sizes_for(1, 64, 1) == 2  # never one lane (solve.clip.MIN_LANES)
    assert batch_sizes_for(3, 64, 1) == 4
    assert batch_sizes_for(64, 64, 1) == 64
    assert batch_sizes_for(5, 64, 4) == 8  # at least two lanes per device
    assert batch_sizes_for(1, 64, 4) == 8
    assert batch_sizes_for(1, 64, 8) == 16


def test_shards_cover_every_clip_exactly_once(tmp_path):
    names = [f"d{i % 3}/clip{i:02d}.npy" for i in range(23)]
    for name in names:
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    clips = dataset.find_clips(tmp_path, "**/*.npy")
    assert len(clips) == 23
    for num_shards in (1, 2, 5, 23, 30):
        shards = [dataset.shard(clips, num_shards, i) for i in range(num_shards)]
        flat = [c for s in shards for c in s]
        assert sorted(flat) == clips and len(flat) == len(set(flat))
    with pytest.raises(ValueError, match="shard-index"):
        dataset.shard(clips, 4, 4)


def test_job_list(tmp_path):
    (tmp_path / "in").mkdir()
    jobs = tmp_path / "jobs.txt"
    jobs.write_text(f"# a comment\na.npy\n\n{tmp_path / 'in' / 'b' / 'c.npy'}\n")
    assert [str(p) for p in dataset.read_job_list(jobs, tmp_path / "in")] == ["a.npy", "b/c.npy"]
    jobs.write_text("/elsewhere/x.npy\n")
    with pytest.raises(ValueError, match="jobs.txt:1"):
        dataset.read_job_list(jobs, tmp_path / "in")


def write_folder(root, clips, corrupt=True):
    for i, clip in enumerate(clips):
        path = root / ("walks" if i % 2 else "misc") / f"clip{i}.npy"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, clip.positions)
    if corrupt:
        (root / "misc" / "corrupt.npy").write_bytes(b"not a numpy file")


@pytest.fixture
def small_robot(small_profile) -> list[str]:
    """--robot-config of the small test humanoid's profile file: the converter's mechanics
    (files, failures, resuming, workers) do not depend on the robot."""
    return ["--robot-config", small_profile.profile_path]


def test_converter_converts_a_folder_and_reports_the_corrupt_clip(tmp_path, clips, capsys, small_robot):
    write_folder(tmp_path / "in", clips)
    out = tmp_path / "out"
    code = main(["batch", "--input", str(tmp_path / "in"), "--output", str(out), "--workers", "0", *small_robot])
    assert code == 1  # one clip failed
    for i in range(len(clips)):
        stem = out / ("walks" if i % 2 else "misc") / f"clip{i}_retargeted"
        assert dataset.is_complete(stem)
        report = QualityReport.from_dict(json.loads(dataset.sidecar_path(stem).read_text()))
        assert report.frames == len(np.load(f"{stem}.npz")["joint_pos"]) and report.clip.endswith(f"clip{i}.npy")
        assert report.figures["joint_limit_margin_min_rad"] >= 0.0
        assert report.figures["tracking_error_mean_m"] < 0.05 and not report.per_frame
    failures = [json.loads(line) for line in (out / "failures.jsonl").read_text().splitlines()]
    assert [f["path"] for f in failures] == ["misc/corrupt.npy"]
    assert "corrupt.npy" in failures[0]["error"]
    assert failures[0]["traceback"].startswith("Traceback") and "corrupt.npy" in failures[0]["traceback"]
    captured = capsys.readouterr()
    assert "failed: misc/corrupt.npy: ValueError: " in captured.err and "corrupt.npy" in captured.err
    assert not re.search(r"(?<![\d.])0 frames/s", captured.err), captured.err  # a rate of zero, not "230 frames/s"
    printed = captured.out
    assert "4 clips converted" in printed and "1 failed" in printed
    assert "clips fail the profile's quality thresholds" in printed
    # A second run skips the finished clips and retries only the bad one.
    assert main(["batch", "--input", str(tmp_path / "in"), "--output", str(out), "--workers", "0", *small_robot]) == 1
    assert "4 already done, 1 to convert" in capsys.readouterr().out


def test_the_converter_starts_the_solver_program_before_its_evaluator(tmp_path, clips, monkeypatch, small_robot):
    """The batch command starts the first full batch's solver program (batch.warm_up_batch,
    on the retargeter's solver) as soon as the retargeter exists, before it builds the
    Evaluator and the device figures' model; run_batch then starts only the figures program,
    on the same solver's programs."""
    from omniretarget_jax import metrics
    from omniretarget_jax.batch import BatchSolver

    events = []
    warm_up, evaluator = BatchSolver.warm_up, metrics.evaluator_from_profile

    def recorded_warm_up(self, spec):
        events.append(("warm_up", self.quality is not None, ("solve", spec.targets.shape, False) in self.programs))
        warm_up(self, spec)

    def recorded_evaluator(*args, **kwargs):
        events.append(("evaluator",))
        return evaluator(*args, **kwargs)

    monkeypatch.setattr(BatchSolver, "warm_up", recorded_warm_up)
    monkeypatch.setattr(metrics, "evaluator_from_profile", recorded_evaluator)
    write_folder(tmp_path / "in", clips[:2], corrupt=False)
    args = ["batch", "--input", str(tmp_path / "in"), "--output", str(tmp_path / "out"), "--workers", "0", "--max-batch", "2"]
    assert main([*args, *small_robot]) == 0
    assert events == [("warm_up", False, False), ("evaluator",), ("warm_up", True, True)], events


def test_converter_in_worker_processes_writes_the_same_files(tmp_path, clips, monkeypatch, small_robot):
    """Worker processes (forked from a fork server, the lead's model loaded from its binary
    file, the reports scored there from the clip files) write what the lead process alone
    writes; the fork server runs (importing for the workers) and the workers are started,
    waiting for their set-up, while the lead builds its retargeter; the clip files are gone
    afterwards, and the server once its stop (in the background) ends."""
    from multiprocessing import forkserver

    import omniretarget_jax.retargeter as retargeter_module

    (tmp_path / "clip_files").mkdir()
    monkeypatch.setattr(engine, "clip_file_folder", lambda: str(tmp_path / "clip_files"))
    write_folder(tmp_path / "in", clips[:3], corrupt=False)
    flags = ["batch", "--input", str(tmp_path / "in"), "--format", "seed", "beyondmimic", *small_robot]
    assert main([*flags, "--output", str(tmp_path / "lead"), "--workers", "0"]) == 0
    server_up, from_profile, host_workers = [], retargeter_module.from_profile, []
    enter_workers = workers.HostWorkers.__enter__

    def started_workers(self):
        host_workers.append(self)
        return enter_workers(self)

    def lead_set_up(*args, **kwargs):
        server_up.append(getattr(forkserver._forkserver, "_forkserver_pid", None) is not None)
        server_up.append([(w.count, w.is_set_up) for w in host_workers])
        return from_profile(*args, **kwargs)

    warm_up = engine.warm_up_batch

    def warm_up_after_the_preparer(*args, **kwargs):
        server_up.append([w.is_set_up for w in host_workers])
        return warm_up(*args, **kwargs)

    monkeypatch.setattr(retargeter_module, "from_profile", lead_set_up)
    monkeypatch.setattr(workers.HostWorkers, "__enter__", started_workers)
    monkeypatch.setattr(engine, "warm_up_batch", warm_up_after_the_preparer)
    assert main([*flags, "--output", str(tmp_path / "pool"), "--workers", "2", "--max-batch", "2"]) == 0
    assert server_up == [True, [(2, False)], [True]]  # the preparer written before the program loads
    with forkserver._forkserver._lock:  # held until the stopping server has ended
        assert getattr(forkserver._forkserver, "_forkserver_pid", None) is None
    assert list((tmp_path / "clip_files").iterdir()) == []
    for lead in sorted((tmp_path / "lead").rglob("*_retargeted*")):
        pool = tmp_path / "pool" / lead.relative_to(tmp_path / "lead")
        if lead.suffix == ".npz":
            a, b = np.load(lead), np.load(pool)
            assert sorted(a.files) == sorted(b.files)
            for name in a.files:
                np.testing.assert_array_equal(a[name], b[name])
        else:
            assert json.loads(lead.read_text()) == json.loads(pool.read_text())


def test_killed_run_restarts_without_redoing_clips_or_partial_files(tmp_path, clips, small_robot):
    write_folder(tmp_path / "in", clips * 2, corrupt=False)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "omniretarget_jax", "batch", "--input", str(tmp_path / "in"),
               "--output", str(out), "--workers", "0", "--max-batch", "2", *small_robot]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.time() + 120
    while time.time() < deadline and not list(out.rglob("*_retargeted.json")):
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    stems = lambda: [p.with_suffix("") for p in out.rglob("*_retargeted.npz")]  # noqa: E731
    done_before = {p for p in stems() if dataset.is_complete(p)}
    assert 0 < len(done_before) < 8, "the run should have been killed part way"
    for stem in stems():  # every visible output is complete
        assert dataset.is_complete(stem) or not dataset.sidecar_path(stem).exists()
    (out / "misc" / f".clip0_retargeted.npz.{2**22 + 12345}.abc.tmp").write_bytes(b"partial")
    finished = subprocess.run(command, capture_output=True, text=True, check=True)
    assert f"{len(done_before)} already done" in finished.stdout
    assert all(dataset.is_complete(p) for p in stems())
    assert len(list(out.rglob("*_retargeted.npz"))) == 8
    assert not list(out.rglob("*.tmp"))


def test_resuming_checks_every_selected_format(tmp_path, clips, small_robot):
    write_folder(tmp_path / "in", clips[:2], corrupt=False)
    out = tmp_path / "out"
    flags = ["batch", "--input", str(tmp_path / "in"), "--output", str(out), "--workers", "0", *small_robot]
    assert main(flags) == 0
    stem = out / "misc" / "clip0_retargeted"
    assert not dataset.is_complete(stem, ("seed", "csv"))
    both = [*flags, "--format", "seed", "csv"]
    assert main(both) == 0
    assert dataset.is_complete(stem, ("seed", "csv")) and dataset.is_complete(stem)
    assert dataset.sidecar_path(out / "misc" / "clip0_retargeted.csv") == dataset.sidecar_path(stem)
    assert sorted(p.name for p in stem.parent.iterdir()) == [
        "clip0_retargeted.csv", "clip0_retargeted.json", "clip0_retargeted.npz", "clip0_retargeted_preparation.json"
    ]
    (out / "walks" / "clip1_retargeted.csv").write_text("0.1,0.2\n")  # a damaged output
    assert not dataset.is_complete(out / "walks" / "clip1_retargeted", ("csv",))
    assert main([*flags, "--format", "csv", "beyondmimic"]) == 0
    assert dataset.is_complete(out / "walks" / "clip1_retargeted", ("seed", "csv", "beyondmimic"))


def test_the_fork_server_preloads_every_module_of_the_workers_set_up(retargeter):
    """The workers unpickle their set-up (a RobotSetup in a Finisher) after the fork: every
    module of the package it names is among what the fork server imported (cores.WORKER_MODULES,
    in a fresh interpreter), so that no worker imports it again on its own."""
    import io

    from omniretarget_jax.workers import Finisher
    from omniretarget_jax.cores import WORKER_MODULES

    named = set()

    class Recorder(pickle.Unpickler):
        def find_class(self, module, name):
            named.add(module)
            return super().find_class(module, name)

    setup = retargeter.setup()
    Recorder(io.BytesIO(pickle.dumps((Finisher(setup), setup)))).load()
    script = f"import json, sys\nfor m in {WORKER_MODULES!r}: __import__(m)\nprint(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    preloaded = set(json.loads(done.stdout))
    package = {m for m in named if m.startswith("omniretarget_jax")}
    assert package and package <= preloaded, sorted(package - preloaded)


def test_the_batch_command_starts_its_fork_server_before_it_imports_jax(tmp_path):
    """`omniretarget-jax batch` with worker processes starts their fork server before the lead
    imports JAX (the package and its command line import it only where a module needs it), so
    that the server's imports of the package and JAX overlap the lead's own; the lead then
    imports what the run needs and starts the workers (workers.HostWorkers, which enter the
    running server again). Run in a fresh interpreter, the server recorded, not started."""
    script = f"""
import contextlib, multiprocessing, sys
from omniretarget_jax import cores
entered = []
spawn = multiprocessing.get_context("spawn")
cores.fork_server = lambda modules=(): entered.append("jax" in sys.modules) or contextlib.nullcontext(spawn)
from omniretarget_jax.cli import main
assert "jax" not in sys.modules, "the command line imported JAX"
code = main(["batch", "--input", {str(tmp_path / "absent")!r}, "--output", {str(tmp_path / "out")!r}, "--workers", "2"])
print("entered", entered, "code", code, "jax", "jax" in sys.modules)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "entered [False, True] code 2 jax True" in done.stdout, done.stdout + done.stderr[-2000:]


def test_bad_output_flags_are_refused(tmp_path, capsys):
    (tmp_path / "in").mkdir()
    flags = ["batch", "--input", str(tmp_path / "in"), "--output", str(tmp_path / "out")]
    assert main([*flags, "--beyondmimic-fps", "0"]) == 2
    assert "--beyondmimic-fps" in capsys.readouterr().err


def test_bad_source_flags_are_refused_before_any_clip(tmp_path, capsys):
    """Flag errors exit 2 and convert nothing: an unknown source type, a glob that matches no
    clip, adapter options the adapter lacks, a bad frame rate, clashing source flags, a batch
    source config that names one motion or maps a target the clips lack."""
    (tmp_path / "in").mkdir()
    np.save(tmp_path / "in" / "clip.npy", demo_motion(duration=1.0).positions)
    flags = ["batch", "--input", str(tmp_path / "in"), "--output", str(tmp_path / "out"), "--workers", "0"]

    def refused(*more: str) -> str:
        assert main([*flags, *more]) == 2
        assert not (tmp_path / "out").exists()
        return capsys.readouterr().err

    err = refused("--source-type", "fbx")
    assert "'fbx'" in err and "joint_positions" in err
    err = refused("--glob", "**/*.bvh")
    assert "'**/*.bvh' matches no clip" in err and str(tmp_path / "in") in err
    with pytest.deprecated_call():
        err = refused("--source-options", '{"nonsense": 1}')
    assert "--source-options is deprecated" in err and "nonsense" in err and "clip.npy" in err
    assert "--framerate must be > 0" in refused("--framerate", "0")
    assert "--source 'walking'" in refused("--source", "walking")
    config = tmp_path / "batch.yaml"
    config.write_text("type: smplx\n")
    assert "--source-type" in refused("--source-config", str(config), "--source-type", "bvh")
    config.write_text("type: smplx\nmotion: clip.npy\n")
    err = refused("--source-config", str(config))
    assert str(config) in err and "'motion'" in err
    config.write_text("type: smplx\njoint_mapping: {Nose: pelvis}\n")  # applied to the profile's entry
    err = refused("--source-config", str(config))
    assert str(config) in err and "'joint_mapping'" in err and "['Nose']" in err


def test_a_workers_clip_writer_builds_the_host_evaluator_only_when_a_clip_needs_it(retargeter, small_profile, tmp_path):
    """A worker's ClipWriter (pickled without its Evaluator) set up with the lead's RobotSetup
    holds no Evaluator (0.3 s to build for the G1) until a clip without the device's figures
    needs one, and then one Evaluator of that robot for every such clip."""
    writer = pickle.loads(pickle.dumps(ClipWriter(tmp_path, [], small_profile)))
    robot = retargeter.setup()
    writer.setup(robot)
    assert writer.robot is robot and writer.evaluator is None and writer.retargeter is None
    evaluator = writer.host_evaluator()
    assert evaluator.model is robot.model and writer.host_evaluator() is evaluator


def test_a_workers_clip_writer_holds_its_clips_as_strings(small_profile, tmp_path):
    """Every worker unpickles the converter's ClipWriter at its first finishing: the clips' paths
    go as strings and their source as one config without a motion (4,096 Paths and per-clip
    source configs took 67 ms to unpickle in each worker), and clip i's preparation record still
    names its own motion file."""
    from omniretarget_jax.data_sources.config import SourceConfig

    clips = [Path(f"set/clip_{i}.npy") for i in range(1000)]
    writer = ClipWriter(tmp_path, clips, small_profile, source=SourceConfig(type="smplx", motion=None), input=tmp_path / "in")
    copy = pickle.loads(pickle.dumps(writer))
    assert copy.clips == tuple(str(clip) for clip in clips) and copy.source.motion is None
    assert writer.clips is clips  # the lead's own is as it was given
    assert copy.source.with_motion(copy.input / copy.clips[7]).motion == tmp_path / "in" / "set" / "clip_7.npy"


def test_progress_after_a_failure_reports_no_rate(capsys):
    """Frames/s and the time left come from the converted clips only: none after a failure alone."""
    progress = Progress(3)
    progress.update(0, failed=True)
    first = capsys.readouterr().err
    assert first.startswith("[1/3 clips, 1 failed]") and "frames/s" not in first and "ETA" not in first
    progress.last_print = float("-inf")
    progress.update(61)
    second = capsys.readouterr().err
    assert second.startswith("[2/3 clips, 1 failed] ") and " frames/s, ETA " in second and " 0 frames/s" not in second


# -- other sources than SMPL-X, with the shipped G1 profile ---------------------------------------


def cut_climbing_clips(root, seconds: float = 2.0) -> list:
    """The first seconds of both shared climbing clips, each with its meta.json, under root/seq_k."""
    paths = []
    for name in ("seq_0", "seq_1"):
        source = shared_path("mocap_climb", name)
        (root / name).mkdir(parents=True)
        np.save(root / name / "climb.npy", np.load(source / "joints_120fps.npy")[: int(seconds * 120) + 1])
        shutil.copy(source / "meta.json", root / name / "meta.json")
        paths.append(root / name / "climb.npy")
    return paths


def test_converter_converts_the_climbing_clips_with_the_profiles_mocap_entry(tmp_path, capsys):
    """--source-type joint_positions picks the G1 profile's entry of that type (mocap, the
    53-name convention); each clip gets its preparation record, from which eval scores it
    as the converter did."""
    paths = cut_climbing_clips(tmp_path / "in")
    out = tmp_path / "out"
    code = main(["batch", "--input", str(tmp_path / "in"), "--output", str(out), "--workers", "0",
                 "--source-type", "joint_positions"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    for path in paths:
        stem = out / path.parent.name / "climb_retargeted"
        assert dataset.is_complete(stem)
        report = QualityReport.from_dict(json.loads(dataset.sidecar_path(stem).read_text()))
        assert report.frames == 61 and report.figures["tracking_error_mean_m"] < 0.08
        record = read_record(record_path(stem))
        assert record.source.type == "joint_positions" and record.source.source == "mocap"
        assert record.source.motion == path and record.terrain_scaling is False
    capsys.readouterr()
    stem = out / "seq_1" / "climb_retargeted"
    assert main(["eval", f"{stem}.npz", "--output", str(tmp_path / "eval"), "--no-plots"]) == 0
    evaluated = QualityReport.from_dict(json.loads((tmp_path / "eval" / "climb_retargeted.json").read_text()))
    converted = QualityReport.from_dict(json.loads(dataset.sidecar_path(stem).read_text()))
    # the converter's sidecar holds the device figures (metrics/device.py), eval the host's
    assert converted.settings["evaluated_on"].startswith("device") and "evaluated_on" not in evaluated.settings
    compare(evaluated, converted, TERRAIN_MESH_DEPTH)


def test_converter_converts_a_bvh_clip_with_a_source_config(tmp_path, capsys):
    """A batch source config (type bvh, the profile's bvh entry) and --framerate, on the first
    60 frames of the Mixamo sample; without --glob the batch takes the type's files (*.bvh)."""
    lines = shared_path("bvh", "mixamo_sample.bvh").read_text().splitlines()
    start = lines.index("MOTION") + 3
    assert lines[start - 2] == "Frames: 69"
    (tmp_path / "in").mkdir()
    cut = [*lines[: start - 2], "Frames: 60", *lines[start - 1 : start + 60]]
    (tmp_path / "in" / "mixamo.bvh").write_text("\n".join(cut) + "\n")
    config = tmp_path / "bvh.yaml"
    config.write_text("type: bvh\nsource: bvh\n")
    out = tmp_path / "out"
    code = main(["batch", "--input", str(tmp_path / "in"), "--output", str(out), "--workers", "0",
                 "--source-config", str(config), "--framerate", "30"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    stem = out / "mixamo_retargeted"
    report = QualityReport.from_dict(json.loads(dataset.sidecar_path(stem).read_text()))
    assert report.frames == 60 and report.figures["tracking_error_mean_m"] < 0.08
    record = read_record(record_path(stem))
    assert record.source.type == "bvh" and record.source.source == "bvh" and record.source.framerate == 30.0


def test_remove_stale_temporaries_keeps_live_writers(tmp_path):
    live = tmp_path / f".a.npz.{os.getpid()}.x1.tmp"
    dead = tmp_path / f".b.npz.{2**22 + 7}.x2.tmp"
    live.write_bytes(b"")
    dead.write_bytes(b"")
    assert remove_stale_temporaries(tmp_path) == 1
    assert live.exists() and not dead.exists()


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity masks on this platform")
def test_usable_cores_follow_the_affinity_mask():
    """A Slurm task or taskset confines the process to some cores: workers and Delaunay
    threads are counted from those, not from every core of the node."""
    from omniretarget_jax.cores import usable_cores

    mask = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {min(mask)})
        assert usable_cores() == 1
    finally:
        os.sched_setaffinity(0, mask)
    assert usable_cores() == len(mask)
