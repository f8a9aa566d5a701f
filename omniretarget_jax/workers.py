"""Host worker processes: the preparation and finishing jobs of the dataset converter.

HostWorkers starts the processes (from cores.fork_server) before their set-up exists and
sends them jobs of several clips (run_each) down a pipe each, their outcomes coming back on
another that the lead waits on (HostWorkers.receive); a WorkerPool delivers those per clip.
A prepared clip goes back to the lead as a clip file and its ClipOnFile (write_clip: the pickled
clip, then its problem's device rows, which the lead reads straight into a batch's arrays; the
finishing worker reads the clip whole); a solved batch comes to the workers as whole arrays in
one solved file (write_solved), one clip's rows of which a SolvedRows reads; the Finisher turns
them into a result and runs the finishing step.

This module and those it imports load no JAX (nor trimesh): a worker pool starts in
the time its processes take to import numpy, scipy and MuJoCo (tests/test_workers.py).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import pickle
import queue
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from multiprocessing.connection import Connection, wait
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable

import numpy as np

from .cores import fork_server
from .files import read_arrays, write_arrays, write_atomic
from .solve.device_rows import ProblemOnFile, write_device_rows

if TYPE_CHECKING:
    from .batch import Solved
    from .prepare import PreparedClip


# This worker process's preparation step (a RobotSetup, set by host_worker_init) and Finisher
# (loaded from _worker_finisher_file at its first finishing job); None in the lead process.
_worker_preparer = None
_worker_finisher = None
_worker_finisher_file = None


def host_worker_init(set_up_file: str, finisher_file: str) -> None:
    """Worker-process initialiser: JAX work on the host (the SMPL-X skeleton, a finishing
    step; JAX is imported only by what uses it) stays on the CPU, so workers never claim
    accelerator memory; waits for set_up_file (HostWorkers.set_preparer writes it) and keeps
    the preparer it holds (run on every preparation job); the Finisher in finisher_file
    (HostWorkers.set_finisher) is loaded at the first finishing job. Runs at the niceness the
    set-up names (worker_niceness). Exits where its parent (the fork server, which ends with
    the lead) is gone before the set-up exists."""
    global _worker_preparer, _worker_finisher_file
    if "jax" in sys.modules:  # a finishing step's module imported it in the fork server
        sys.modules["jax"].config.update("jax_platforms", "cpu")
    os.environ["JAX_PLATFORMS"] = "cpu"  # read by JAX where a clip's loading imports it
    parent = os.getppid()
    while not os.path.exists(set_up_file):
        if os.getppid() != parent:
            raise SystemExit("the lead process ended before the workers' set-up was written")
        time.sleep(SET_UP_POLL_S)
    with open(set_up_file, "rb") as file:
        niceness, _worker_preparer = pickle.load(file)
    with contextlib.suppress(OSError):
        os.nice(niceness)
    _worker_finisher_file = finisher_file


class _PreparerByName(pickle.Pickler):
    """Pickles a Finisher with every reference to `preparer` (the workers' set-up, loaded
    already) as a name, which _PreparerFromName resolves to the worker's own copy."""

    def __init__(self, file, preparer):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._preparer = preparer

    def persistent_id(self, obj):
        return "preparer" if self._preparer is not None and obj is self._preparer else None


class _PreparerFromName(pickle.Unpickler):
    def persistent_load(self, name):
        if name != "preparer":
            raise pickle.UnpicklingError(f"unknown reference {name!r} in the workers' finisher")
        return _worker_preparer


def _finisher() -> Finisher:
    """This worker's Finisher, loaded from its file at the first finishing job."""
    global _worker_finisher
    if _worker_finisher is None:
        with open(_worker_finisher_file, "rb") as file:
            _worker_finisher = _PreparerFromName(file).load()
    return _worker_finisher


# /dev/shm holds the clip files when it has this much room (bytes) free: a run keeps up to
# about 1.5k clips of 0.5 MB (300 frames of G1) there. Else they go to the temporary folder.
CLIP_FILE_ROOM = 2 << 30
# Clips per worker job (preparations and finishing steps): every job costs the lead a round trip
# (the job pickled down a pipe, a wait, the outcomes unpickled). Preparation jobs of
# CLIPS_PER_JOB while the first batches fill and near the end, so that no worker holds many clips
# that the device or the run waits for, up to MAX_CLIPS_PER_JOB between (batch.job_size); a
# solved batch's finishing jobs in whole rounds over the workers, of at most MAX_CLIPS_PER_JOB
# (batch.finishing_job_size).
CLIPS_PER_JOB = 8
MAX_CLIPS_PER_JOB = 32


def clip_file_folder() -> str | None:
    """Where a run's folder of clip files goes: /dev/shm (memory) when it exists with
    CLIP_FILE_ROOM free, else None (tempfile's default folder)."""
    try:
        return "/dev/shm" if shutil.disk_usage("/dev/shm").free >= CLIP_FILE_ROOM else None
    except OSError:
        return None


def write_clip(prepared: PreparedClip, path: str) -> ProblemOnFile:
    """A clip file: the PreparedClip pickled, then its problem's device rows (solve.
    device_rows.write_device_rows), so that the lead stacks the problem without unpickling
    anything and the finishing worker reads the clip whole (read_clip). The ProblemOnFile of
    those rows."""
    with open(path, "wb") as file:
        pickle.dump(prepared, file, protocol=pickle.HIGHEST_PROTOCOL)
        return write_device_rows(prepared.problem, file)


def read_clip(path: str) -> PreparedClip:
    """The PreparedClip of a clip file (write_clip)."""
    with open(path, "rb") as file:
        return pickle.load(file)


@dataclass(frozen=True)
class ClipOnFile:
    """What the lead holds of a clip a worker prepared into a clip file while a worker will
    finish it: its problem's device rows there (a ProblemOnFile), to stack and solve, and the
    file's path, which the finishing worker reads whole."""

    problem: ProblemOnFile
    path: str


def prepare_in_worker(job, path: str | None = None) -> PreparedClip | ClipOnFile:
    """The job's PreparedClip; with a path, written there (write_clip) and its ClipOnFile
    returned instead (the clip itself where the file cannot be written)."""
    prepared = _worker_preparer(job)
    if path is None:
        return prepared
    try:
        return ClipOnFile(write_clip(prepared, path), path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(path)
        return prepared


def finish_in_worker(index: int, rows: "SolvedRows", path: str | None, prepared: PreparedClip | None = None):
    """The worker's Finisher on clip `index`: its solver rows read from its batch's solved file, its
    PreparedClip from its clip file at path (which the worker removes once the job's outcomes
    are sent: batch submits it as the job's file) or as given."""
    if path is not None:
        prepared = read_clip(path)
    qpos, diagnostics, figures = rows.read()
    return _finisher()(index, qpos, diagnostics, prepared, figures)


def run_each(function, calls: list[tuple]) -> list:
    """function(*args) for each args of calls (one worker job of several clips): what it
    returned or the exception it raised, per call. A raised exception carries its traceback's
    text as worker_traceback (a pickled exception loses its traceback on the way to the lead)."""
    outcomes = []
    for args in calls:
        try:
            outcomes.append(function(*args))
        except Exception as error:  # noqa: BLE001 - that clip fails, the others go on
            with contextlib.suppress(AttributeError):
                error.worker_traceback = traceback.format_exc()
            outcomes.append(error)
    return outcomes


# The workers' scheduling niceness beside a lead that solves on an accelerator (worker_niceness).
WORKER_NICENESS = 10


def worker_niceness() -> int:
    """How much nicer than the lead the workers run: WORKER_NICENESS where the lead computes on
    an accelerator (JAX imported, its default backend not the CPU), so that where the cores are
    all busy its threads (compiling the solver in a first run, stacking and launching batches)
    run first and the workers take what is left (at 10 a worker gets a tenth of a lead thread's
    share of a core); 0 on the CPU backend, whose solve in the lead is fed by the workers."""
    jax = sys.modules.get("jax")
    return WORKER_NICENESS if jax is not None and jax.default_backend() != "cpu" else 0


# How often (seconds) a started worker looks for its set-up file.
SET_UP_POLL_S = 0.002
# Jobs a worker holds at once: the one it runs and the next, sent ahead so that it never waits
# for the lead between two jobs.
JOBS_PER_WORKER = 2
# A worker's first message on its results pipe: its set-up is loaded, it takes jobs.
READY = "ready"


def host_worker_main(jobs: Connection, results: Connection, set_up_file: str, finisher_file: str) -> None:
    """A host worker process: host_worker_init, READY on `results`, then, in order, for each job
    (function, calls, files) from `jobs` its run_each outcomes on `results` (for a job that
    cannot be unpickled, or whose outcomes cannot be pickled, one exception instead), and then
    the job's files removed (the clip files it read: a clip whose worker ended before its
    outcome was sent runs again from its file). A thread reads `jobs` as they come, so that the
    lead's send never waits for a job to end. Once the lead closes `jobs`, the worker ends after
    the job it runs and drops those queued behind it."""
    host_worker_init(set_up_file, finisher_file)
    queued: queue.SimpleQueue = queue.SimpleQueue()
    closed = threading.Event()

    def read() -> None:
        while True:
            try:
                queued.put(jobs.recv())
            except (EOFError, OSError):
                break
            except Exception as error:  # noqa: BLE001 - a job that cannot be unpickled fails alone
                queued.put(error)
        closed.set()
        queued.put(None)

    threading.Thread(target=read, name="omniretarget-worker-jobs", daemon=True).start()
    results.send(READY)
    while (job := queued.get()) is not None and not closed.is_set():
        if isinstance(job, Exception):
            outcome, files = job, ()
        else:
            function, calls, files = job
            outcome = run_each(function, calls)
        try:
            results.send(outcome)
        except Exception as error:  # noqa: BLE001 - outcomes that cannot be pickled
            results.send(RuntimeError(f"host worker {os.getpid()}: its job's outcomes could not be pickled: {error!r}"))
        for path in files:
            with contextlib.suppress(OSError):
                os.unlink(path)


@dataclass(frozen=True)
class _Job:
    """A job as the lead holds it: function(*args) for each args of calls; files: those that
    the worker removes once it has sent the outcomes."""

    tag: object
    function: object
    calls: list
    files: tuple = ()


@dataclass(frozen=True)
class _Call:
    """Call `call` of job `tag`, sent again as a job of its own after the job's worker ended."""

    tag: object
    call: int


class _Worker:
    """One host worker process as the lead holds it: the process (host_worker_main), the lead's
    ends of its jobs and results pipes, and the jobs sent to it (_Job), oldest first (a worker
    answers its jobs in order)."""

    def __init__(self, context, number: int, set_up_file: str, finisher_file: str):
        jobs_in, self.jobs = context.Pipe(duplex=False)
        self.results, results_out = context.Pipe(duplex=False)
        self._child_ends = (jobs_in, results_out)
        self.process = context.Process(
            target=host_worker_main,
            args=(jobs_in, results_out, set_up_file, finisher_file),
            name=f"omniretarget-worker-{number}",
            daemon=True,
        )
        self.sent: deque = deque()
        self.started = False  # its process started (HostWorkers' start thread sets it)
        self.ready = False  # READY received
        self.ended = False  # its process ended, or its start failed

    def start(self) -> None:
        self.process.start()
        self.close_child_ends()
        self.started = True

    def close_child_ends(self) -> None:
        """Close the lead's copies of the child's pipe ends (so that the lead reads EOF when it ends)."""
        for end in self._child_ends:
            end.close()

    def ended_error(self) -> RuntimeError:
        """The error of a job this worker ended without returning: names its exit code, or the
        signal that ended it (SIGKILL: most often the kernel's out-of-memory killer)."""
        self.process.join(1)
        code = self.process.exitcode
        how = f"exit code {code}" if code is None or code >= 0 else f"killed by {signal.Signals(-code).name}"
        if code == -signal.SIGKILL:
            how += ", most often the out-of-memory killer"
        return RuntimeError(f"host worker process {self.process.name} (pid {self.process.pid}) ended ({how}) while it ran this job")


class HostWorkers:
    """`count` host worker processes (host_worker_main, started from fork_server(modules)),
    started on entry, before their set-up exists: each waits for the file that set_preparer()
    writes, so that their start overlaps the lead's own set-up (the batch command starts them
    before it loads the robot).

    The set-up is pickled once into files that each worker loads itself (a worker's start
    writes only their names into the new process's pipe): the preparer, which the workers
    load first and then take preparation jobs, and the Finisher (set_finisher, before any
    finishing job), loaded at a worker's first finishing job, whose references to the
    preparer are the worker's preparer (not a second copy). The processes are started from a
    thread of their own: each start waits for the fork server, which may still be importing
    the package.

    Jobs go straight from the calling thread down each worker's pipe, JOBS_PER_WORKER at a time
    to whichever ready worker holds fewest (submit), and their outcomes come back in the caller's
    wait (receive), which wake() ends from any thread: no thread of the lead relays them. A
    worker that ends (a crash, the out-of-memory killer) is replaced, up to `count` times in
    all; each call of the job it ran runs again alone and the jobs behind it go to the others:
    only a call that ends its worker again fails, with an error naming how the worker ended."""

    def __init__(self, count: int, modules: Iterable[str] = ()):
        self.count = count
        self._modules = list(modules)
        self._stack = contextlib.ExitStack()
        self._preparer = None

    def __enter__(self) -> "HostWorkers":
        folder = self._stack.enter_context(tempfile.TemporaryDirectory(prefix="omniretarget-workers-"))
        context = self._stack.enter_context(fork_server(self._modules))
        self._set_up_file = os.path.join(folder, "set_up.pkl")
        self._finisher_file = os.path.join(folder, "finisher.pkl")
        self._woken, self._waker = socket.socketpair()
        for end in (self._woken, self._waker):
            end.setblocking(False)
        self._context = context
        self._workers = [_Worker(context, i, self._set_up_file, self._finisher_file) for i in range(self.count)]
        self._replacements = self.count  # ended workers that may still be replaced
        self._queued: deque[_Job] = deque()  # not yet sent
        self._failed: list = []  # (tag, exception) of jobs that could not be sent
        self._calls: dict = {}  # tag -> [outcome per call, calls not yet back] of jobs sent again call by call
        self._closing = False
        self._woken_up = False  # wake() called since receive() last returned
        self._stack.callback(self._close)
        self._starting = threading.Thread(target=self._start_all, name="omniretarget-worker-start", daemon=True)
        self._starting.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stack.__exit__(*exc)

    def _start_all(self) -> None:
        for worker in self._workers:
            if self._closing:
                break
            try:
                worker.start()
            except Exception:  # noqa: BLE001 - its jobs go to the others; with none left, they fail
                worker.ended = True
            self._nudge()

    @property
    def processes(self) -> list:
        """The worker processes started so far."""
        return [worker.process for worker in self._workers if worker.started]

    @property
    def is_set_up(self) -> bool:
        """Whether the preparer is written (the workers take preparation jobs)."""
        return os.path.exists(self._set_up_file)

    @property
    def preparer(self):
        """The preparer set_preparer wrote (None before)."""
        return self._preparer

    @property
    def has_finisher(self) -> bool:
        return os.path.exists(self._finisher_file)

    def set_preparer(self, preparer) -> None:
        """Write the workers' preparer (once), with their niceness (worker_niceness): every
        worker then loads it and takes jobs."""
        if self.is_set_up:
            raise RuntimeError("these workers are set up already; start new HostWorkers for another set-up")
        self._preparer = preparer
        set_up = (worker_niceness(), preparer)
        write_atomic(self._set_up_file, lambda file: pickle.dump(set_up, file, protocol=pickle.HIGHEST_PROTOCOL))

    def set_finisher(self, finisher) -> None:
        """Write the workers' Finisher (once, before the first finishing job)."""
        if self.has_finisher:
            raise RuntimeError("these workers have a finisher already; start new HostWorkers for another")
        write_atomic(self._finisher_file, lambda file: _PreparerByName(file, self._preparer).dump(finisher))

    def set_up(self, preparer=None, finisher=None) -> None:
        """Write the finisher, and the preparer unless set_preparer wrote it already (whose
        preparer then serves: the caller sets up the workers it started with one set-up)."""
        if not self.is_set_up:
            self.set_preparer(preparer)
        self.set_finisher(finisher)

    def submit(self, tag, function, calls: list[tuple], files: Iterable[str | None] | None = None) -> None:
        """One job, function(*args) for each args of calls in a worker; its outcomes come back
        from receive() under `tag`. files: per call, a file the worker removes once it has sent
        the job's outcomes (or None)."""
        files = tuple(files) if files is not None else (None,) * len(calls)
        self._queued.append(_Job(tag, function, calls, files))
        self._send()

    def wake(self) -> None:
        """End a wait in receive() (from any thread): it returns what arrived, maybe nothing."""
        self._woken_up = True
        self._nudge()

    def _nudge(self) -> None:
        """End the wait in receive() for it to look again (a worker started: its end to watch)."""
        with contextlib.suppress(OSError):  # a nudge already pending, or the workers closed
            self._waker.send(b"\0")

    def receive(self, timeout: float | None) -> list[tuple[object, list | Exception]]:
        """[(tag, the job's outcome per call, or one exception for the whole job)] of the jobs
        returned since the last call, waiting up to timeout seconds (None: without limit) for
        the first, or for a wake()."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            arrived = self._receive_once(None if deadline is None else max(0.0, deadline - time.monotonic()))
            if arrived or self._woken_up or (deadline is not None and time.monotonic() >= deadline):
                self._woken_up = False
                return arrived

    def _receive_once(self, timeout: float | None) -> list[tuple[object, list | Exception]]:
        """One wait on the workers' results pipes and processes and on the wake socket: what it
        brought (READY messages and nudges bring nothing)."""
        live = [worker for worker in self._workers if not worker.ended]
        results = {worker.results: worker for worker in live}
        sentinels = {worker.process.sentinel: worker for worker in live if worker.started}
        ready = wait([*results, *sentinels, self._woken], 0 if self._failed else timeout)
        arrived, self._failed = self._failed, []
        for item in ready:
            if item is self._woken:
                with contextlib.suppress(OSError):
                    while self._woken.recv(4096):
                        pass
            elif item in results:
                self._read(results[item], arrived)
        for item in ready:
            if item in sentinels:
                self._end(sentinels[item], arrived)
        self._send()
        arrived.extend(self._failed)
        self._failed = []
        return arrived

    def _read(self, worker: _Worker, arrived: list) -> None:
        """The messages waiting on the worker's results pipe (_drain); at the pipe's end (the
        worker has ended), _end."""
        if self._drain(worker, arrived):
            self._end(worker, arrived)

    def _drain(self, worker: _Worker, arrived: list) -> bool:
        """Every message waiting on the worker's results pipe: READY, or its oldest job's
        outcome (_returned into `arrived`). Whether the pipe has reached its end."""
        while True:
            try:
                if not worker.results.poll():
                    return False
                message = worker.results.recv()
            except (EOFError, OSError):
                return True
            except Exception as error:  # noqa: BLE001 - outcomes that cannot be unpickled here
                message = error
            if isinstance(message, str):
                worker.ready = True
            else:
                self._returned(worker.sent.popleft().tag, message, arrived)

    def _returned(self, tag, outcome: list | Exception, arrived: list) -> None:
        """A job's outcome: into `arrived`, or, for a call sent again alone (a _Call), into its
        job's outcomes, which go into `arrived` with the job's last call."""
        if not isinstance(tag, _Call):
            arrived.append((tag, outcome))
            return
        entry = self._calls[tag.tag]
        entry[0][tag.call] = outcome if isinstance(outcome, Exception) else outcome[0]
        entry[1] -= 1
        if entry[1] == 0:
            arrived.append((tag.tag, self._calls.pop(tag.tag)[0]))

    def _end(self, worker: _Worker, arrived: list) -> None:
        """The worker has ended: it is replaced (while replacements are left); each call of the
        job it ran is queued again as a job of its own (a job of one call fails), the jobs
        behind it as they were."""
        if worker.ended:
            return
        self._drain(worker, arrived)  # what it sent before it ended
        worker.ended = True
        worker.jobs.close()
        worker.results.close()
        again = list(worker.sent)  # the first was running, those behind it had not started
        worker.sent.clear()
        if again:
            job = again.pop(0)
            if len(job.calls) == 1:
                self._returned(job.tag, worker.ended_error(), arrived)
            else:
                self._calls[job.tag] = [[None] * len(job.calls), len(job.calls)]
                again[:0] = [
                    _Job(_Call(job.tag, number), job.function, [call], (file,))
                    for number, (call, file) in enumerate(zip(job.calls, job.files))
                ]
        self._queued.extendleft(reversed(again))
        if self._replacements > 0 and not self._closing:
            self._replacements -= 1
            number = self._workers.index(worker)
            replacement = _Worker(self._context, number, self._set_up_file, self._finisher_file)
            try:
                replacement.start()
            except Exception:  # noqa: BLE001 - no replacement: the others take its jobs
                replacement.close_child_ends()
                return
            self._workers[number] = replacement

    def _send(self) -> None:
        """Send queued jobs to the ready workers that hold fewer than JOBS_PER_WORKER; where every
        worker has ended, the queued jobs fail."""
        while self._queued:
            free = [w for w in self._workers if w.ready and not w.ended and len(w.sent) < JOBS_PER_WORKER]
            if not free:
                if all(worker.ended for worker in self._workers):
                    error = RuntimeError(f"all {self.count} host worker processes have ended")
                    for job in self._queued:
                        self._returned(job.tag, error, self._failed)
                    self._queued.clear()
                return
            worker = min(free, key=lambda w: len(w.sent))
            job = self._queued.popleft()
            try:
                worker.jobs.send((job.function, job.calls, tuple(filter(None, job.files))))
            except OSError:  # the worker has ended: the job goes to another
                self._queued.appendleft(job)
                self._end(worker, self._failed)
                continue
            except Exception as error:  # noqa: BLE001 - a job that cannot be pickled fails alone
                self._returned(job.tag, error, self._failed)
                continue
            worker.sent.append(job)

    def _close(self) -> None:
        """Let the workers end (an empty set-up for those still waiting for one; their jobs
        pipes closed) and wait for them, reading what they still send so that none waits on a
        full pipe."""
        self._closing = True
        self._starting.join()
        if not self.is_set_up:  # the workers wait for a set-up: an empty one lets them end
            self.set_preparer(None)
        for worker in self._workers:
            worker.jobs.close()
            if not worker.started:  # never started, or its start failed
                worker.close_child_ends()
        live = [worker for worker in self._workers if worker.started and not worker.ended]
        reading = {worker.results: worker for worker in live}
        running = {worker.process.sentinel: worker for worker in live}
        while running:
            for item in wait([*reading, *running]):
                if item in running:
                    running.pop(item).process.join()
                elif self._drain(reading[item], []):  # outcomes nobody waits for
                    reading.pop(item)
        for worker in self._workers:
            worker.results.close()
        self._woken.close()
        self._waker.close()


@contextlib.contextmanager
def host_worker_pool(workers: int, preparer=None, finisher=None, modules: Iterable[str] = (), started: HostWorkers | None = None):
    """`started` HostWorkers (with no finisher yet, their preparer written or not; closed by
    their owner), or new HostWorkers of `workers` processes, set up with (preparer, finisher)
    (HostWorkers.set_up)."""
    with contextlib.nullcontext(started) if started is not None else HostWorkers(workers, modules) as host:
        host.set_up(preparer, finisher)
        yield host


# The name of a solved file's block of quality figures (not a diagnostic's name: it has a space).
FIGURES_BLOCK = "quality figures"


@dataclass(frozen=True)
class SolvedRows:
    """One clip's rows of a solved batch written as whole arrays, back to back in one file
    (write_solved): blocks holds each array's (name, byte offset, row shape, dtype), the batch's
    (B, *row shape) array starting at that offset; this clip is row `row`, its first `frames`
    frames (every array but the FIGURES_BLOCK is per frame); figures: each quality figure's
    (name, first column, shape, dtype) in the FIGURES_BLOCK's row, the batch's figures side by
    side (B, F) in float64 (None: no figures)."""

    path: str
    blocks: tuple[tuple[str, int, tuple[int, ...], str], ...]
    row: int
    frames: int
    figures: tuple[tuple[str, int, tuple[int, ...], str], ...] | None = None

    def read(self) -> tuple[np.ndarray, dict, dict | None]:
        """(qpos (frames, nq), {name: (frames, ...)}, {figure: value} or None): one read of
        this row from each array (files.read_arrays), no header parsed; OSError naming the file
        where it falls short."""
        arrays, pieces = {}, []
        for name, offset, shape, dtype in self.blocks:
            arrays[name] = np.empty(shape if name == FIGURES_BLOCK else (self.frames, *shape[1:]), dtype)
            start = offset + self.row * math.prod(shape) * arrays[name].itemsize
            pieces.append((start, [arrays[name]], f"the solved batch's {name} row {self.row}"))
        read_arrays(self.path, pieces)
        row = arrays.pop(FIGURES_BLOCK, None)
        figures = None
        if self.figures is not None:
            figures = {
                name: row[start : start + math.prod(shape)].reshape(shape).astype(dtype)
                for name, start, shape, dtype in self.figures
            }
        return arrays.pop("qpos"), arrays, figures


def write_solved(prefix: str, solved: Solved) -> tuple[str, list[SolvedRows]]:
    """Writes a solved batch's arrays once, back to back in <prefix>.solved (files.
    write_arrays): qpos, each diagnostic, then the quality figures side by side (B, F) in
    float64, so that a clip's finishing reads its rows from one file: (that file, each clip's
    SolvedRows)."""
    arrays = {"qpos": solved.qpos, **solved.diagnostics}
    layout = None
    if solved.figures is not None:
        columns, layout, start = [], [], 0
        for name, value in solved.figures.items():
            value = np.asarray(value)
            layout.append((name, start, value.shape[1:], value.dtype.str))
            columns.append(value.reshape(len(value), -1).astype(np.float64))
            start += columns[-1].shape[1]
        arrays[FIGURES_BLOCK] = np.concatenate(columns, axis=1)
        layout = tuple(layout)
    path = f"{prefix}.solved"
    arrays = {name: np.asarray(array) for name, array in arrays.items()}
    with open(path, "wb") as file:
        offsets = write_arrays(file, arrays.values())
    blocks = tuple((name, offset, a.shape[1:], a.dtype.str) for (name, a), offset in zip(arrays.items(), offsets))
    rows = [SolvedRows(path, blocks, row, p.problem.num_frames, layout) for row, (_, p) in enumerate(solved.clips)]
    return path, rows


@dataclass
class Finisher:
    """The finishing of one solved clip, in a worker process or in the lead:
    setup.result_from(qpos (T, nq), diagnostics, prepared) (with the device's quality figures,
    when given, as its quality_figures), then, with a finishing step, finish(index, result)
    (after finish.setup(setup) once per process). Returns what finish returned, else the
    RetargetResult."""

    setup: object  # robot_setup.RobotSetup
    finish: object = None
    _ready: bool = field(default=False, repr=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_ready": False}

    def __call__(self, index: int, qpos, diagnostics: dict, prepared: PreparedClip, figures: dict | None = None):
        result = self.setup.result_from(qpos, diagnostics, prepared)
        if figures is not None:
            result = dataclasses.replace(result, quality_figures=figures)
        if self.finish is None:
            return result
        if not self._ready:
            self.finish.setup(self.setup)
            self._ready = True
        return self.finish(index, result)


class WorkerPool:
    """Host worker processes (host_worker_pool: `started` ones, or `workers` new ones) running
    jobs of several calls (run_each), each job's outcomes delivered per call. pending: jobs
    submitted and not yet arrived (tag -> calls)."""

    def __init__(self, workers: int, preparer=None, finisher=None, modules: Iterable[str] = (), started: HostWorkers | None = None):
        self._context = host_worker_pool(workers, preparer, finisher, modules, started)
        self.pending: dict[object, int] = {}

    def __enter__(self) -> "WorkerPool":
        self.host = self._context.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._context.__exit__(*exc)

    def submit(self, function, calls: list[tuple], tag, files: Iterable[str | None] | None = None) -> None:
        """One job: function(*args) for each args of calls, in a worker; tag names it (unique
        among the pending jobs); files: per call, a file removed once the job is done
        (HostWorkers.submit)."""
        self.pending[tag] = len(calls)
        self.host.submit(tag, function, calls, files)

    def wake(self) -> None:
        """End a wait in arrived() (from any thread): it returns what arrived, maybe nothing."""
        self.host.wake()

    def arrived(self, timeout: float | None) -> list[tuple[object, list]]:
        """[(tag, outcome per call: a value or an exception)] of the jobs finished since the
        last call, waiting up to timeout seconds (None: without limit) for the first or for a
        wake()."""
        arrived = []
        for tag, outcome in self.host.receive(timeout):
            count = self.pending.pop(tag)
            arrived.append((tag, [outcome] * count if isinstance(outcome, Exception) else outcome))
        return arrived

    def map(self, function, calls: list[tuple], per_job: int) -> list:
        """function(*args) for each args of calls, in jobs of per_job calls: the outcomes in
        order (a value or an exception each)."""
        jobs = [calls[start : start + per_job] for start in range(0, len(calls), per_job)]
        tags = [("map", id(jobs), number) for number in range(len(jobs))]
        for tag, job in zip(tags, jobs):
            self.submit(function, job, tag)
        outcomes: dict = {}
        while any(tag not in outcomes for tag in tags):
            outcomes.update(self.arrived(None))
        return [outcome for tag in tags for outcome in outcomes[tag]]
