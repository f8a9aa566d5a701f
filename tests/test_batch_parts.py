"""The converter's scheduling parts, each alone: Bucketer, Launcher, WorkerPool, Finisher."""

import operator
import os
import pickle
import signal
import time
from dataclasses import dataclass

import numpy as np
import pytest

from omniretarget_jax import batch as engine
from omniretarget_jax import workers


@dataclass
class FakeProblem:
    num_frames: int
    object: object = None


@dataclass
class FakeClip:
    problem: FakeProblem


def clip(frames: int, with_object: bool = False) -> FakeClip:
    return FakeClip(FakeProblem(frames, object() if with_object else None))


def test_bucketer_groups_by_length_and_object_and_flushes_the_rest():
    bucketer = engine.Bucketer(max_batch=2)
    assert bucketer.add(0, clip(60)) == []
    assert bucketer.add(1, clip(60, with_object=True)) == []  # another bucket: with an object
    full = bucketer.add(2, clip(62))  # same length bucket as clip 0: a batch of 2
    assert [[i for i, _ in clips] for clips, _ in full] == [[0, 2]]
    assert full[0][1] == engine.Bucketer.key(clip(60))[0]
    assert bucketer.add(3, clip(60)) == []
    assert [[i for i, _ in c] for c, _ in bucketer.add(4, clip(61))] == [[3, 4]]
    bucketer.add(5, clip(200))
    rest = bucketer.flush()
    assert sorted(i for clips, _ in rest for i, _ in clips) == [1, 5]
    assert bucketer.flush() == []


class FakeSolve:
    """solve(clips, length, batch): fails as XLA does when out of memory above `fits` clips,
    else returns (qpos (batch, length, 1) holding each clip's frames, {"energy": ...})."""

    def __init__(self, fits: int):
        self.fits, self.sizes = fits, []

    def __call__(self, clips, length, batch):
        self.sizes.append(len(clips))
        if len(clips) > self.fits:
            raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate")
        qpos = np.zeros((batch, length, 1), np.float32)
        for row, prepared in enumerate(clips):
            qpos[row] = prepared.problem.num_frames
        return qpos, {"energy": qpos[..., 0] * 2}, {"frames": qpos[:, 0, 0]}


def launcher_of(solve, batch_size) -> engine.Launcher:
    """A Launcher whose stacking step hands (clips, length, batch) to solve(clips, length, batch)."""
    return engine.Launcher(lambda *batch: batch, lambda batch: solve(*batch), batch_size)


def test_launcher_splits_a_batch_that_runs_out_of_memory():
    solve = FakeSolve(fits=1)
    launcher = launcher_of(solve, batch_size=lambda n: max(2, n))
    clips = [(i, clip(60 + i)) for i in range(4)]
    launcher.launch(clips, 64)
    solved = list(launcher.collect())
    assert not launcher.busy and solve.sizes == [4, 2, 2, 1, 1, 1, 1]
    rows = {index: (qpos, diagnostics, figures) for batch in solved for index, _, qpos, diagnostics, figures in batch.rows()}
    assert sorted(rows) == [0, 1, 2, 3]
    for index, (qpos, diagnostics, figures) in rows.items():
        assert qpos.shape == (60 + index, 1) and np.all(qpos == 60 + index)
        np.testing.assert_array_equal(diagnostics["energy"], 2 * qpos[:, 0])
        assert figures == {"frames": 60 + index}  # each clip's own row of the per-clip figures


def test_launcher_calls_on_solved_as_each_batch_ends_solved_or_not():
    """on_solved runs once per launched batch as its solve ends (each solve has returned or
    raised by then), for a failed batch too; with a WorkerPool's wake() it ends the lead's wait."""
    ended, seen = [], []

    def broken(clips, length, batch):
        try:
            if len(clips) == 1:
                raise ValueError("bad batch")
            return FakeSolve(fits=8)(clips, length, batch)
        finally:
            ended.append(len(clips))

    launcher = engine.Launcher(lambda *batch: batch, lambda batch: broken(*batch), lambda n: n)
    launcher.on_solved = lambda: seen.append(len(ended))
    launcher.launch([(0, clip(60)), (1, clip(60))], 64)
    launcher.launch([(2, clip(60))], 64)
    solved = list(launcher.collect())
    assert [s.error is None for s in solved] == [True, False]
    assert seen == [1, 2] and ended == [2, 1]
    with workers.WorkerPool(1, operator.neg) as pool:
        pool.wake()
        assert pool.arrived(None) == []  # a wake alone: back at once, with nothing


def test_launcher_reports_other_errors_and_a_single_clip_out_of_memory():
    def broken(clips, length, batch):
        raise ValueError("bad batch")

    launcher = launcher_of(broken, batch_size=lambda n: n)
    launcher.launch([(0, clip(60)), (1, clip(60))], 64)
    (solved,) = launcher.collect()
    assert isinstance(solved.error, ValueError) and [i for i, _ in solved.clips] == [0, 1]
    launcher = launcher_of(FakeSolve(fits=0), batch_size=lambda n: n)
    launcher.launch([(0, clip(60))], 64)
    (solved,) = launcher.collect()
    assert "RESOURCE_EXHAUSTED" in str(solved.error)


def test_solved_rows_read_back_each_clips_rows(tmp_path):
    qpos = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)
    figures = {"tracking_error_max_m": np.array([0.1, 0.2], np.float32)}
    solved = engine.Solved([(7, clip(4)), (9, clip(5))], qpos, {"energy": qpos[..., 0]}, figures)
    path, rows = workers.write_solved(str(tmp_path / "solved0"), solved)
    assert path == str(tmp_path / "solved0.solved")  # one file a batch
    back, diagnostics, clip_figures = pickle.loads(pickle.dumps(rows[0])).read()
    np.testing.assert_array_equal(back, qpos[0, :4])
    np.testing.assert_array_equal(diagnostics["energy"], qpos[0, :4, 0])
    assert clip_figures == {"tracking_error_max_m": np.float32(0.1)}
    np.testing.assert_array_equal(rows[1].read()[0], qpos[1])
    _, rows = workers.write_solved(str(tmp_path / "solved1"), engine.Solved([(0, clip(4))], qpos[:1], {}))
    assert rows[0].read()[2] is None  # a batch without device figures


def test_solved_figures_are_one_file_read_back_exactly(tmp_path):
    """Figures of several dtypes and shapes, written side by side in one file per batch: each
    clip reads its own values back with their dtype and shape."""
    qpos = np.zeros((3, 4, 2), np.float32)
    figures = {
        "tracking_error_max_m": np.array([0.1, 0.2, 0.3], np.float32),
        "joint_limit_violations": np.array([0, 5, 2**31 - 1], np.int32),
        "per_point": np.arange(3 * 2 * 2, dtype=np.float32).reshape(3, 2, 2) / 7,
        "frames": np.array([4, 3, 2], np.int64),
        "flag": np.array([True, False, True]),
    }
    solved = engine.Solved([(0, clip(4)), (1, clip(3)), (2, clip(2))], qpos, {"energy": qpos[..., 0]}, figures)
    path, rows = workers.write_solved(str(tmp_path / "solved"), solved)
    assert path == str(tmp_path / "solved.solved")  # qpos, energy and all the figures
    for row in rows:
        _, _, back = pickle.loads(pickle.dumps(row)).read()
        assert back.keys() == figures.keys()
        for name, value in figures.items():
            assert back[name].dtype == value.dtype and back[name].shape == value.shape[1:], name
            np.testing.assert_array_equal(back[name], value[row.row], err_msg=name)


def test_a_short_solved_file_is_an_error_naming_it(tmp_path):
    qpos = np.ones((2, 5, 3), np.float32)
    path, rows = workers.write_solved(str(tmp_path / "solved"), engine.Solved([(0, clip(5)), (1, clip(5))], qpos, {"energy": qpos[..., 0]}))
    with open(path, "r+b") as file:
        file.truncate(qpos.nbytes + 30)  # the second clip's energies (bytes 140-160) cut off
    assert rows[0].read()[1]["energy"].tolist() == [1.0] * 5
    with pytest.raises(OSError, match=r"solved\.solved.*energy row 1"):
        rows[1].read()


@dataclass
class Halve:
    """A trivial picklable robot set-up: result_from(qpos, diagnostics, prepared) -> qpos / 2."""

    def result_from(self, qpos, diagnostics, prepared):
        return qpos / 2


@dataclass
class Record:
    """A trivial finishing step: setup(robot) keeps the robot, call -> (index, result sum)."""

    robot: object = None

    def setup(self, robot):
        self.robot = robot

    def __call__(self, index, result):
        assert isinstance(self.robot, Halve)
        return index, float(result.sum())


def test_finisher_sets_the_step_up_once_with_the_robot_and_finishes():
    finisher = workers.Finisher(Halve(), Record())
    assert finisher(3, np.full(4, 2.0), {}, None) == (3, 4.0)
    assert workers.Finisher(Halve())(0, np.full(2, 4.0), {}, None).tolist() == [2.0, 2.0]
    assert pickle.loads(pickle.dumps(finisher))._ready is False  # set up again in each worker


def outcomes_of(pool: "workers.WorkerPool") -> dict:
    """{tag: outcome per call} of every job pending in the pool, waiting for them all."""
    arrived = {}
    while pool.pending:
        arrived.update(pool.arrived(None))
    return arrived


def test_worker_pool_runs_preparation_and_finishing_jobs(tmp_path):
    qpos = np.full((2, 3, 1), 8.0, np.float32)
    _, rows = workers.write_solved(str(tmp_path / "solved"), engine.Solved([(0, clip(3)), (1, clip(2))], qpos, {}))
    with workers.WorkerPool(2, operator.neg, workers.Finisher(Halve(), Record()), [__name__]) as pool:
        pool.submit(workers.prepare_in_worker, [(5, None), ("x", None)], ("prepare", (0, 1)))
        pool.submit(workers.finish_in_worker, [(0, rows[0], None, "clip"), (1, rows[1], None, "clip")], ("finish", (0, 1)))
        arrived = outcomes_of(pool)
    assert arrived[("finish", (0, 1))] == [(0, 12.0), (1, 8.0)]
    prepared = arrived[("prepare", (0, 1))]
    assert prepared[0] == -5 and isinstance(prepared[1], TypeError)
    assert "run_each" in prepared[1].worker_traceback


def started_processes(host: "workers.HostWorkers", count: int) -> int:
    deadline = time.monotonic() + 60
    while len(host.processes) < count and time.monotonic() < deadline:
        time.sleep(0.01)
    return len(host.processes)


def test_host_workers_start_before_their_set_up_and_then_take_jobs():
    with workers.HostWorkers(2, [__name__]) as host:
        started = started_processes(host, 2)
        set_up_before = host.is_set_up
        with workers.WorkerPool(2, operator.neg, started=host) as pool:
            pool.submit(workers.prepare_in_worker, [(3, None), (4, None)], "job")
            ((tag, outcomes),) = pool.arrived(None)
        assert host.is_set_up
    assert (started, set_up_before, outcomes) == (2, False, [-3, -4])


class Preparer:
    """A preparer standing for a RobotSetup: the finisher refers to it."""

    def __call__(self, job):
        return job + 1


def finisher_shares_the_preparer(job) -> bool:
    """In a worker: whether its Finisher's set-up is the worker's preparer itself."""
    return workers._finisher().setup is workers._worker_preparer


def test_workers_take_preparation_jobs_before_their_finisher_exists_and_share_the_preparer():
    """set_preparer alone lets the workers prepare (the batch command writes it before the
    solver program loads); the Finisher, written later, refers to the worker's preparer, not
    to a second copy of it (a RobotSetup holds the terrain's grid)."""
    preparer = Preparer()
    with workers.HostWorkers(1, [__name__]) as host:
        host.set_preparer(preparer)
        assert host.preparer is preparer and not host.has_finisher
        host.submit("first", workers.prepare_in_worker, [(1, None)])
        arrived = []
        while not arrived:
            arrived = host.receive(60)
        assert arrived == [("first", [2])]
        with workers.WorkerPool(1, None, workers.Finisher(preparer, Record()), started=host) as pool:
            assert host.has_finisher
            pool.submit(finisher_shares_the_preparer, [(0,)], "shared")
            ((tag, outcomes),) = pool.arrived(None)
    assert outcomes == [True]


def niceness(_job) -> int:
    return os.nice(0)


def test_workers_run_below_the_leads_priority_beside_an_accelerator(monkeypatch):
    """Where the cores are all busy (a first run's compilation beside the preparation), the
    lead's threads run first: beside a lead on an accelerator the workers' niceness is
    WORKER_NICENESS above the lead's; on the CPU backend, whose solve the workers feed, the
    lead's own."""
    import jax

    outcomes = {}
    for backend in ("gpu", "cpu"):
        monkeypatch.setattr(jax, "default_backend", lambda backend=backend: backend)
        with workers.WorkerPool(1, niceness) as pool:
            pool.submit(workers.prepare_in_worker, [(0, None)], backend)
            ((tag, outcomes[backend]),) = pool.arrived(None)
    assert outcomes == {"gpu": [min(os.nice(0) + workers.WORKER_NICENESS, 19)], "cpu": [os.nice(0)]}


def test_host_workers_closed_without_a_set_up_end():
    import threading

    counts = []

    def run() -> None:
        with workers.HostWorkers(2) as host:
            counts.append(started_processes(host, 2))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(90)
    assert not thread.is_alive(), "HostWorkers waited on exit for workers that had no set-up"
    assert counts == [2]


def exit_at(job: int) -> int:
    """A preparation that ends its worker process at job 0 (exit code 3) and kills it at job -1
    (SIGKILL, as the out-of-memory killer does)."""
    if job == 0:
        os._exit(3)
    if job == -1:
        os.kill(os.getpid(), signal.SIGKILL)
    return job


def test_a_worker_that_ends_fails_only_the_call_that_ended_it():
    """A worker that ends mid-job (a crash, the out-of-memory killer) is replaced and each call
    of its jobs runs again alone: only the call that ends its worker again fails, with an error
    naming the exit code; the other clips of its job and the jobs after it come back. After
    `count` replacements an ended worker is not replaced, and once every worker has ended, jobs
    fail at once instead of waiting."""
    with workers.WorkerPool(2, exit_at) as pool:
        pool.submit(workers.prepare_in_worker, [(1, None), (0, None), (2, None)], "mixed")
        for job in range(3, 7):
            pool.submit(workers.prepare_in_worker, [(job, None)], job)
        arrived = outcomes_of(pool)
        first, error, last = arrived.pop("mixed")
        assert (first, last) == (1, 2) and isinstance(error, RuntimeError) and "exit code 3" in str(error), error
        assert arrived == {job: [job] for job in range(3, 7)}
        assert len(pool.host.processes) == 2  # both replaced
        for attempt in range(2):  # no replacement left: the pool shrinks
            pool.submit(workers.prepare_in_worker, [(0, None)], attempt)
            pool.submit(workers.prepare_in_worker, [(7, None)], "after")
            arrived = outcomes_of(pool)
            assert isinstance(arrived[attempt][0], RuntimeError)
        assert "all 2 host worker processes have ended" in str(arrived["after"][0])


def test_a_jobs_files_are_removed_once_its_outcomes_are_sent(tmp_path):
    """The files submitted with a job (a finishing job's clip files) outlive the job's calls:
    its worker removes them after sending the outcomes."""
    kept, removed = tmp_path / "kept", tmp_path / "removed"
    for path in (kept, removed):
        path.write_bytes(b"clip")
    with workers.WorkerPool(1, operator.neg) as pool:
        pool.submit(workers.run_each, [(os.path.exists, [(str(removed),)])], "job", [str(removed)])
        ((tag, outcomes),) = pool.arrived(None)
        deadline = time.monotonic() + 30
        while removed.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
    assert outcomes == [[True]] and kept.exists() and not removed.exists()


def test_a_worker_that_cannot_start_leaves_its_jobs_to_the_others(monkeypatch):
    start = workers._Worker.start

    def first_fails(self) -> None:
        if self.process.name.endswith("-0"):
            raise OSError("no process")
        start(self)

    monkeypatch.setattr(workers._Worker, "start", first_fails)
    with workers.WorkerPool(2, operator.neg) as pool:
        for job in range(4):
            pool.submit(workers.prepare_in_worker, [(job, None)], job)
        arrived = outcomes_of(pool)
        assert len(pool.host.processes) == 1
    assert arrived == {job: [-job] for job in range(4)}


def test_a_killed_worker_is_named_with_its_signal():
    with workers.WorkerPool(1, exit_at) as pool:
        pool.submit(workers.prepare_in_worker, [(-1, None)], "killed")
        ((tag, (error,)),) = pool.arrived(None)
    assert "killed by SIGKILL, most often the out-of-memory killer" in str(error), error


def test_a_job_that_cannot_be_pickled_fails_alone():
    with workers.WorkerPool(1, operator.neg) as pool:
        pool.submit(workers.prepare_in_worker, [(lambda: 1, None)], "unpicklable")
        pool.submit(workers.prepare_in_worker, [(2, None)], "fine")
        arrived = outcomes_of(pool)
    assert arrived["fine"] == [-2]
    assert isinstance(arrived["unpicklable"][0], Exception) and "lambda" in str(arrived["unpicklable"][0])


class Gate:
    """Unpickled only once the file `path` exists (waiting up to 6 s)."""

    def __init__(self, path: str):
        self.path = path

    def __setstate__(self, state: dict) -> None:
        deadline = time.monotonic() + 6
        while not os.path.exists(state["path"]) and time.monotonic() < deadline:
            time.sleep(0.01)
        self.path = state["path"]


class SlowToLoad:
    """A preparer whose pickle holds a Gate and then 1 MB of data: a worker start that writes
    the set-up into the new process's pipe (it holds 64 kB) waits for the gate to open."""

    def __init__(self, gate: str):
        self.gate, self.ballast = Gate(gate), b"x" * (1 << 20)

    def __call__(self, job):
        return job * 2


def test_starting_workers_does_not_wait_for_them_to_load_their_set_up(tmp_path):
    gate = tmp_path / "gate"
    with workers.WorkerPool(2, SlowToLoad(str(gate))) as pool:
        started = time.monotonic()
        for job in range(2):
            pool.submit(workers.prepare_in_worker, [(job, None)], job)
        submitted = time.monotonic() - started
        gate.touch()
        arrived = outcomes_of(pool)
    assert submitted < 5, f"the lead waited {submitted:.1f} s for its workers to load their set-up"
    assert arrived == {0: [0], 1: [2]}


def test_launch_returns_before_the_batch_is_stacked_and_dispatched():
    import threading

    release = threading.Event()

    def slow(clips, length, batch):
        release.wait(10)
        return FakeSolve(fits=4)(clips, length, batch)

    launcher = launcher_of(slow, batch_size=lambda n: n)
    started = time.monotonic()
    launcher.launch([(0, clip(60)), (1, clip(61))], 64)
    returned = time.monotonic() - started
    assert launcher.busy and list(launcher.collect(ready_only=True)) == []  # not yet launched
    release.set()
    (solved,) = launcher.collect()
    launcher.close()
    assert returned < 5, f"launch waited {returned:.1f} s for the solve to be dispatched"
    assert solved.error is None and [i for i, _ in solved.clips] == [0, 1]


def test_launcher_stacks_the_next_batch_while_one_solves_and_no_more():
    """While batch 0 solves (its solve holds the launch thread), batch 1 is stacked; batch 2
    waits for a slot (STACKED_AHEAD = 2: one solving, one stacked ahead), then all solve."""
    import threading

    release, stacked = threading.Event(), []

    def stack(clips, length, batch):
        stacked.append(clips[0].problem.num_frames)
        return clips, length, batch

    def solve(batch):
        release.wait(10)
        return FakeSolve(fits=4)(*batch)

    launcher = engine.Launcher(stack, solve, batch_size=lambda n: n)
    for frames in (60, 61, 62):
        launcher.launch([(frames, clip(frames))], 64)
    deadline = time.monotonic() + 5
    while len(stacked) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.1)  # time enough for a third stacking, were it allowed
    assert engine.STACKED_AHEAD == 2 and stacked == [60, 61], stacked
    release.set()
    solved = list(launcher.collect())
    launcher.close()
    assert stacked == [60, 61, 62] and [[i for i, _ in s.clips] for s in solved] == [[60], [61], [62]]



def test_collect_first_only_waits_for_the_first_batch_alone():
    """The converter's lead, with no worker job pending, waits for the next solved batch alone
    and then hands it over (its clips' finishing jobs come back while the others solve)."""
    import threading

    release = threading.Event()

    def solve(clips, length, batch):
        if clips[0].problem.num_frames == 61:
            release.wait(10)
        return FakeSolve(fits=4)(clips, length, batch)

    launcher = launcher_of(solve, batch_size=lambda n: n)
    launcher.launch([(0, clip(60))], 64)
    launcher.launch([(1, clip(61))], 64)
    first = [[i for i, _ in s.clips] for s in launcher.collect(first_only=True)]
    assert first == [[0]] and launcher.busy  # the second still solving
    release.set()
    assert [[i for i, _ in s.clips] for s in launcher.collect()] == [[1]]
    launcher.close()


@pytest.mark.parametrize("clips, workers", [(1024, 15), (1024, 16), (4096, 15), (1000, 7), (64, 15), (3, 15), (480, 15)])
def test_a_solved_batchs_finishing_jobs_go_out_in_whole_rounds(clips, workers):
    """No worker finishes more than its share of a batch (the run's tail, after the last
    solve) by more than a round's worth of one clip each: in jobs of 32, 1,024 clips on 15
    workers took 3 rounds of 32 clips (96 a worker) for a share of 69."""
    from omniretarget_jax.batch import finishing_job_size
    from omniretarget_jax.workers import MAX_CLIPS_PER_JOB

    size = finishing_job_size(clips, workers)
    jobs = -(-clips // size)
    rounds = -(-jobs // workers)
    assert 1 <= size <= MAX_CLIPS_PER_JOB
    assert rounds * size <= -(-clips // workers) + rounds  # the busiest worker's clips


def test_job_sizes_grow_with_the_clips_left_and_stay_within_bounds():
    from omniretarget_jax.batch import job_size
    from omniretarget_jax.workers import CLIPS_PER_JOB, MAX_CLIPS_PER_JOB

    assert job_size(4096, 30) == MAX_CLIPS_PER_JOB  # many clips left: the largest jobs
    assert job_size(1024, 15) == MAX_CLIPS_PER_JOB  # a solved batch of 1,024 over 15 workers
    assert job_size(300, 30) == 10
    assert job_size(100, 30) == CLIPS_PER_JOB  # near the end: small jobs
    assert job_size(5, 30) == 5  # never more than are left
    assert job_size(40, 30, smallest=1) == 1  # a small run's smaller jobs
