"""Many clips at once: host preparation in worker processes, device solves of padded buckets.

    jobs --(WorkerPool: RobotSetup(job), prepare.prepare_clip)--> clip files of PreparedClips
         --Bucketer: by (bucket length L, has an object), batches of up to max_batch clips
         --Launcher: stacked and transferred in one thread while the batch before solves,
           jit(scan(vmap)) on all local devices in another, split in two on out-of-memory-->
           solved batches, each written once as whole arrays (one solved file)
         --Finisher (in the workers): RobotSetup.result_from, then the finishing step--> BatchItems

The lead process prepares nothing once there are workers: it stacks the prepared clips'
problems from their clip files (one read a clip, no problem unpickled), launches the batches and
hands solved rows over as (file, row) references. Without workers
(two cores or fewer on the CPU backend) the lead prepares and finishes the clips itself while
XLA solves the launched batches (it releases the GIL).

A clip file is written by the worker that prepares the clip (in /dev/shm where it has room),
its problem's rows read by the lead, and the clip read and the file removed by the worker
that finishes it (once it has sent the finishing job's outcomes).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import os
import tempfile
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .cache import cache_folder, model_digest
from .cores import WORKER_CORES, usable_cores
from .prepare import PreparedClip
from .solve.buckets import stack_on_device
from .solve.clip import MIN_LANES, solve_clips
from .solve.device_rows import bucket_length
from .solve.programs import cached_compile, source_digest
from .workers import (
    CLIPS_PER_JOB,
    MAX_CLIPS_PER_JOB,
    ClipOnFile,
    Finisher,
    HostWorkers,
    WorkerPool,
    clip_file_folder,
    finish_in_worker,
    prepare_in_worker,
    read_clip,
    write_solved,
)


def default_max_batch() -> int:
    """Clips per device call: 32 on the CPU (where a batch of 32 solves about as fast per clip
    as one of 64, and the next batch's preparation overlaps its solve), 1,024 on accelerators:
    a dataset solves in several batches that overlap the preparation and the finishing of the
    others, the first waiting for as few prepared clips as that allows (batches of 2,048 solve
    faster per clip, 283k against 231k frames/s on an H200, and converted 4,096 clips no faster:
    docs/PERFORMANCE.md)."""
    return 32 if jax.default_backend() == "cpu" else 1024


def host_worker_count(num_jobs: int | None = None) -> int:
    """Host worker processes beside the lead: one per usable core (cores.usable_cores) but one,
    at least one, at most num_jobs."""
    count = max(usable_cores() - 1, 1)
    return count if num_jobs is None else min(count, num_jobs)


def default_workers(num_jobs: int) -> int:
    """Host worker processes for num_jobs clips: none on the CPU backend with fewer than
    WORKER_CORES usable cores, else host_worker_count(num_jobs).

    On two cores the solve runs on the same cores: the lead process prepares and finishes the
    clips while XLA solves the launched batches (it releases the GIL), which costs less than
    starting worker processes and passing every clip through them. Elsewhere the lead keeps a
    core of its own: it receives every prepared clip, stacks and launches the batches and
    hands the solved clips to the workers, and the device waits when it waits."""
    if jax.default_backend() == "cpu" and usable_cores() < WORKER_CORES:
        return 0
    return host_worker_count(num_jobs)


def job_size(clips: int, jobs: int, smallest: int = CLIPS_PER_JOB) -> int:
    """Clips in the next worker job, of `clips` left to hand out in about `jobs` jobs (one
    round of them on the workers): clips // jobs, at least `smallest` (CLIPS_PER_JOB, fewer for
    a small run), at most MAX_CLIPS_PER_JOB and `clips`."""
    return min(clips, max(smallest, min(MAX_CLIPS_PER_JOB, clips // jobs)))


def finishing_job_size(clips: int, workers: int) -> int:
    """Clips in each finishing job of a solved batch of `clips`, so that its jobs go out in whole
    rounds over the workers (the last batch's finishing is the run's tail): ceil(clips /
    (workers * rounds)), rounds = ceil(clips / (workers * MAX_CLIPS_PER_JOB)); 1,024 clips on
    15 workers: 45 jobs of 23 (the last of 12), 3 rounds."""
    rounds = -(-clips // (workers * MAX_CLIPS_PER_JOB))
    return max(1, -(-clips // (workers * rounds)))


def batch_sizes_for(count: int, max_batch: int, num_devices: int) -> int:
    """Padded batch size for count clips: num_devices * MIN_LANES times a power of two (a power of
    two on 1, 2, 4, 8 devices), at least MIN_LANES lanes on each of
    num_devices devices (so every device runs the program a one-clip solve runs, see
    solve.clip.MIN_LANES), at most max_batch (unless that is below this)."""
    size = num_devices * MIN_LANES
    while size < min(count, max_batch):
        size *= 2
    return size


# The name prefix of the threads in which BatchSolver.warm_up builds (or loads) its programs.
PROGRAM_THREAD = "omniretarget-program"


class BatchSolver:
    """Device side: solves stacked problems of one bucket on every local device.

    model_digest: cache.model_digest of the robot model (or a callable that computes
    it, called once, where it is first needed), the salt of the programs kept on disk; empty:
    the programs are jitted, not kept. quality: a metrics.device.DeviceQuality, whose figures
    of every batch without an object are computed on the device right after its solve.
    devices: the devices the clip axis is split over (all local devices when None).
    """

    def __init__(self, keypoints, params, scene, model_digest: str | Callable[[], str] = "", quality=None, devices=None):
        self.keypoints = keypoints
        self.params = params
        self.scene = scene
        self.quality = quality
        self.devices = list(devices) if devices is not None else jax.local_devices()
        self.mesh = Mesh(np.array(self.devices), ("clips",))
        if len(self.devices) > 1:  # robot, settings and scene replicated on every device
            replicated = NamedSharding(self.mesh, PartitionSpec())
            self.keypoints, self.params, self.scene = jax.device_put((keypoints, params, scene), replicated)
        self.quality = self._replicated(quality)
        # the programs' leading arguments, flattened once (see solve.programs.cached_compile)
        self._leaves = jax.tree.leaves((self.keypoints, self.params, self.scene))
        # On several devices each solves its own lanes: solve_clips mapped over the shards of
        # the clip axis, with no communication (partitioned automatically, the iteration
        # loop's stopping test and the candidates' top_k would be gathered across devices).
        clips, whole = PartitionSpec("clips"), PartitionSpec()
        self._sharded = jax.jit(
            jax.shard_map(
                solve_clips, mesh=self.mesh, in_specs=(whole, whole, whole, clips), out_specs=clips,
                check_vma=False,  # no collectives: a lane's loops mix its own and replicated values only
            )
        )
        self._digest = model_digest
        self.programs: dict[tuple, Future] = {}
        self._lock = threading.Lock()

    def _replicated(self, quality):
        """quality with its model and grid on every device (as it is on one device)."""
        if quality is None or len(self.devices) == 1:
            return quality
        model, grid = jax.device_put((quality.model, quality.grid), NamedSharding(self.mesh, PartitionSpec()))
        return dataclasses.replace(quality, model=model, grid=grid)

    def with_quality(self, quality) -> BatchSolver:
        """This solver with quality figures: its programs (built, being built or to build) are
        the new one's too."""
        solver = copy.copy(self)
        solver.quality = self._replicated(quality)
        return solver

    @property
    def model_digest(self) -> str:
        if callable(self._digest):
            self._digest = self._digest()
        return self._digest

    def _kept_on_disk(self) -> bool:
        return len(self.devices) == 1 and bool(self._digest)

    def _once(self, key: tuple, build: Callable[[], object]) -> Future:
        """The Future of programs[key]: the first caller builds it, later ones wait for it."""
        with self._lock:
            future, owner = self.programs.get(key), False
            if future is None:
                future = self.programs[key] = Future()
                owner = True
        if owner:
            try:
                future.set_result(build())
            except BaseException as error:  # noqa: BLE001 - raised where the program is used
                future.set_exception(error)
        return future

    def _program(self, stacked) -> Future:
        """The Future of the compiled solver for stacked's shape (compiled or loaded from disk),
        and, with quality, of the compiled figures program for it."""

        def solver():
            args = (self.keypoints, self.params, self.scene, stacked)
            return cached_compile(solve_clips, "solve_clips", args, cache_folder() / "programs", salt=self.model_digest)

        future = self._once(("solve", stacked.targets.shape, stacked.object is not None), solver)
        if self._has_figures(stacked):
            self._figures_program(stacked)
        return future

    def _has_figures(self, stacked) -> bool:
        """Whether batches like stacked get quality figures: with quality, and no object."""
        return self.quality is not None and stacked.object is None

    def _figures_program(self, stacked) -> Future:
        """The Future of metrics.device.batch_figures compiled for stacked's shape and qpos
        (B, L, nq) float32 (loaded from disk as the solver is), called as
        (quality model, grid, qpos, stacked)."""
        from .metrics.device import batch_figures

        def figures():
            qpos = jax.ShapeDtypeStruct((*stacked.targets.shape[:2], stacked.q_init.shape[-1]), np.float32)
            args = (self.quality.model, self.quality.grid, qpos, stacked)
            return cached_compile(batch_figures, "batch_figures", args, cache_folder() / "programs", salt=self.model_digest)

        return self._once(("figures", stacked.targets.shape), figures)

    def compiled(self, spec):
        """The solver compiled (or loaded from disk) for batches of shape `spec` (stacked
        problems or solve.buckets.problem_spec): call(keypoints, params, scene, stacked) ->
        (qpos, diagnostics), the first three also as their list of leaves (solve.programs.
        cached_compile). Needs the programs kept on disk (one device, a model digest)."""
        if not self._kept_on_disk():
            raise ValueError("BatchSolver.compiled needs one device and a model digest")
        return self._program(spec).result()

    def program(self, stacked):
        """The compiled solver for this batch shape, stacked problems -> (qpos, diagnostics)
        with the robot, settings and scene bound; on one device it is kept on disk
        (solve/programs.py), on several each device solves its share of the clip axis."""
        if not self._kept_on_disk():
            solve = self._sharded if len(self.devices) > 1 else solve_clips
            return functools.partial(solve, self.keypoints, self.params, self.scene)
        return functools.partial(self.compiled(stacked), self._leaves)

    def warm_up(self, spec, run_once: bool | None = None) -> None:
        """Compile (or load from disk) the programs for a batch of shape `spec`
        (solve.buckets.problem_spec) in background threads, the solver's and the quality
        figures' each in its own, so that the host goes on preparing clips meanwhile; with
        run_once (default: on an accelerator) then run them once (run_once). The programs'
        source digest is made first, in the caller's thread (solve.programs.source_digest: no
        ast.parse in those threads beside the caller's np.load)."""
        if not self._kept_on_disk():
            return
        source_digest()
        run_once = jax.default_backend() != "cpu" if run_once is None else run_once
        if self._has_figures(spec):
            threading.Thread(target=self._figures_program, args=(spec,), name=f"{PROGRAM_THREAD}-figures", daemon=True).start()
        if ("solve", spec.targets.shape, spec.object is not None) in self.programs:
            return  # warmed up already
        solver = self._run_quietly if run_once else self._program
        threading.Thread(target=solver, args=(spec,), name=f"{PROGRAM_THREAD}-solve", daemon=True).start()

    def _run_quietly(self, spec) -> None:
        try:
            self.run_once(spec)
        except Exception:  # noqa: BLE001 - a program that fails to build fails the batch that uses it
            pass

    def run_once(self, spec):
        """Run the programs for `spec` on zeros with no solver iterations (SolverParams
        iterations and first_frame_iterations 0) and wait for them: an executable's first call
        loads it onto the device (about half a second for the solver on an H100), which is
        then done while the first batch is prepared. (qpos, diagnostics, figures or None)."""
        program = self.compiled(spec)
        no_iterations = dataclasses.replace(
            self.params, iterations=np.zeros_like(self.params.iterations), first_frame_iterations=np.zeros_like(self.params.first_frame_iterations)
        )
        zeros = jax.tree.map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype), spec)
        qpos, diagnostics = program(self.keypoints, no_iterations, self.scene, zeros)
        return jax.block_until_ready((qpos, diagnostics, self._figures(qpos, zeros)))

    def stack(self, problems: list, length: int, batch: int):
        """Up to `batch` clips (PreparedClips, or ClipOnFiles: their problems read from their
        clip files) padded to `length` frames, stacked and put on the devices (solve.buckets.
        stack_on_device; the lanes past the clips are filler)."""
        sharding = NamedSharding(self.mesh, PartitionSpec("clips")) if len(self.devices) > 1 else None
        return stack_on_device([p.problem for p in problems], length, batch, sharding)

    def solve(self, stacked):
        """Start the solve of stacked problems (asynchronous where the backend allows): (qpos,
        diagnostics, quality figures or None)."""
        qpos, diagnostics = self.program(stacked)(stacked)
        return qpos, diagnostics, self._figures(qpos, stacked)

    def _figures(self, qpos, stacked):
        """The quality figures of solved qpos (asynchronous), None where _has_figures is not."""
        if not self._has_figures(stacked):
            return None
        if self._kept_on_disk():  # compiled beside the solver, in the warm-up thread
            return self._figures_program(stacked).result()(self.quality.model, self.quality.grid, qpos, stacked)
        return self.quality.figures(qpos, stacked)

    def launch(self, problems: list[PreparedClip], length: int, batch: int):
        """solve(stack(problems, length, batch)): (qpos, diagnostics, quality figures or None)
        of up to `batch` clips padded to `length` frames; the filler lanes' results are
        discarded by the caller."""
        return self.solve(self.stack(problems, length, batch))


class Bucketer:
    """Groups prepared clips (PreparedClips, or anything with their .problem: workers.
    ClipOnFile) by (bucket length, has an object) into batches: add() returns the batch of
    max_batch clips it fills; flush() the rest."""

    def __init__(self, max_batch: int):
        self.max_batch = max_batch
        self.pending: dict[tuple[int, bool], list[tuple[int, PreparedClip]]] = {}

    @staticmethod
    def key(prepared: PreparedClip) -> tuple[int, bool]:
        """(bucket length, has an object): clips with an object problem stack only with each
        other (another pytree, another program)."""
        return bucket_length(prepared.problem.num_frames), prepared.problem.object is not None

    def add(self, index: int, prepared: PreparedClip) -> list[tuple[list, int]]:
        """[(clips [(index, PreparedClip)], bucket length)] of the batch this clip fills (or [])."""
        key = self.key(prepared)
        group = self.pending.setdefault(key, [])
        group.append((index, prepared))
        if len(group) < self.max_batch:
            return []
        return [(self.pending.pop(key), key[0])]

    def flush(self) -> list[tuple[list, int]]:
        """Every partly filled batch, in key order; none is left."""
        batches = [(self.pending[key], key[0]) for key in sorted(self.pending)]
        self.pending.clear()
        return batches


@dataclass
class Solved:
    """A launched batch's outcome: its clips [(index, PreparedClip)] and solver output
    (qpos (B, L, nq), diagnostics {name: (B, L, ...)}, quality figures {name: (B,)} or None)
    or the error that stopped it."""

    clips: list
    qpos: np.ndarray | None = None
    diagnostics: dict | None = None
    figures: dict | None = None
    error: Exception | None = None

    def rows(self) -> Iterator[tuple[int, PreparedClip, np.ndarray, dict, dict | None]]:
        """(index, PreparedClip, qpos (T, nq), diagnostics {name: (T, ...)}, figures {name:
        value} or None) of each clip."""
        for row, (index, prepared) in enumerate(self.clips):
            frames = prepared.problem.num_frames
            figures = None if self.figures is None else {k: v[row] for k, v in self.figures.items()}
            yield index, prepared, self.qpos[row, :frames], {k: v[row, :frames] for k, v in self.diagnostics.items()}, figures


# Batches stacked on the device and not yet solved, the one solving included (Launcher).
STACKED_AHEAD = 2

# Full batches of prepared clips not yet solved below which the workers prepare before they
# finish (run_batch with workers).
PREPARED_AHEAD = 2


def _is_out_of_memory(error: Exception) -> bool:
    return "RESOURCE_EXHAUSTED" in str(error) or "Out of memory" in str(error)


class Launcher:
    """Solves batches asynchronously: launch() hands a batch to the stacking thread, which runs
    stack(problems, length, batch) (PreparedClips -> stacked problems on the device), and then
    to the launch thread, which runs solve(stacked) (-> device arrays (qpos, diagnostics,
    figures or None)) and waits for them, and returns at once, so that the caller goes on
    receiving and handing over clips; collect() gives the Solved batches in launch order. The
    next batch is stacked and transferred while the launch thread waits on the one before (a
    GPU's while loops keep that thread until the solve ends): at most STACKED_AHEAD batches are
    stacked and not yet solved. A batch of several clips that runs out of device memory is
    split in two and both halves relaunched. batch_size: clips -> padded lanes. on_solved
    (None, or set by the caller): called (in the launch thread) as each batch's solve ends,
    solved or failed, so that the caller can wait for that and other events at once. close()
    stops both threads."""

    def __init__(self, stack: Callable, solve: Callable, batch_size: Callable[[int], int]):
        self.stack = stack
        self.solve = solve
        self.batch_size = batch_size
        self.on_solved: Callable[[], None] | None = None
        self.in_flight: deque[tuple[list, int, Future]] = deque()
        self._stacking = ThreadPoolExecutor(1, thread_name_prefix="omniretarget-stack")
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="omniretarget-launch")
        self._slots = threading.Semaphore(STACKED_AHEAD)

    @property
    def busy(self) -> bool:
        return bool(self.in_flight)

    def launch(self, clips: list, length: int) -> None:
        stacked = self._stacking.submit(self._stack, [p for _, p in clips], length, self.batch_size(len(clips)))
        launched = self._thread.submit(self._solve, stacked)
        if self.on_solved is not None:
            launched.add_done_callback(lambda _: self.on_solved())
        self.in_flight.append((clips, length, launched))

    def _stack(self, problems: list, length: int, batch: int):
        self._slots.acquire()
        try:
            return self.stack(problems, length, batch)
        except BaseException:
            self._slots.release()
            raise

    def _solve(self, stacked: Future):
        try:
            return jax.block_until_ready(self.solve(stacked.result()))
        finally:
            if stacked.exception() is None:
                self._slots.release()

    def close(self) -> None:
        self._stacking.shutdown(wait=True)
        self._thread.shutdown(wait=True)

    @staticmethod
    def _done(launched: Future) -> bool:
        """Whether a launched batch is solved (or failed), without waiting for it."""
        if not launched.done():
            return False
        if launched.exception() is not None:
            return True
        try:
            return all(leaf.is_ready() for leaf in jax.tree.leaves(launched.result()))
        except Exception:  # noqa: BLE001 - a failed computation: device_get raises it
            return True

    def collect(self, ready_only: bool = False, first_only: bool = False) -> Iterator[Solved]:
        """The launched batches' outcomes, in launch order (only those already solved when
        ready_only; else waiting for each; only the first when first_only)."""
        while self.in_flight and (not ready_only or self._done(self.in_flight[0][2])):
            clips, length, launched = self.in_flight.popleft()
            try:
                qpos, diagnostics, figures = jax.device_get(launched.result())
            except Exception as error:  # noqa: BLE001 - split on out-of-memory, report others
                if _is_out_of_memory(error) and len(clips) > 1:
                    half = len(clips) // 2
                    self.launch(clips[:half], length)
                    self.launch(clips[half:], length)
                else:
                    yield Solved(clips, error=error)
                continue
            yield Solved(clips, qpos, diagnostics, figures)
            if first_only:
                return


@dataclass
class BatchItem:
    """One clip's outcome: index into the jobs, and a result (or, with a finishing step, what
    that step returned) or the error that stopped it."""

    index: int
    result: object | None = None
    error: Exception | None = None
    finished: object | None = None


def run_batch(
    retargeter,
    jobs: Iterable,
    *,
    workers: int | None = None,
    max_batch: int | None = None,
    on_result: Callable[[BatchItem], None] | None = None,
    enable_terrain_scaling: bool = False,
    finish=None,
    quality=None,
    host_workers: HostWorkers | None = None,
) -> Iterator[BatchItem]:
    """Retarget every job (a MotionData, DataSource, array or .npy path); yield BatchItems as
    clips finish, in no particular order. Failures are yielded, not raised.

    enable_terrain_scaling: scale the retargeter's terrain by each clip's source-to-robot scale.
    finish: an optional picklable step run on each result in the worker processes (so that
    writing outputs and quality reports does not hold up the device): finish.setup(robot) once
    per process (robot: the retargeter's RobotSetup), then finish(index, result) ->
    BatchItem.finished (BatchItem.result is then None).
    quality: a metrics.device.DeviceQuality: each result of a batch without an object carries
    its quality figures (RetargetResult.quality_figures), computed on the device.
    host_workers: worker processes started already (HostWorkers without a finisher, their
    preparer written already, worker_preparer(retargeter, enable_terrain_scaling), or not;
    their owner closes them), used instead of `workers` new ones.
    """
    jobs = list(jobs)
    if host_workers is not None and host_workers.preparer is not None:
        setup = host_workers.preparer  # the workers' own: the finisher refers to it, not to a copy
    else:
        setup = worker_preparer(retargeter, enable_terrain_scaling)
    solver = _batch_solver(retargeter).with_quality(quality)
    max_batch = max_batch or default_max_batch()
    num_devices = len(solver.devices)
    if host_workers is not None:
        workers = host_workers.count
    elif workers is None:
        workers = default_workers(len(jobs))
    sizes = functools.partial(batch_sizes_for, max_batch=max_batch, num_devices=num_devices)
    bucketer = Bucketer(max_batch)
    launcher = Launcher(solver.stack, solver.solve, sizes)

    def add(index: int, prepared: PreparedClip) -> None:
        for clips, length in bucketer.add(index, prepared):
            launcher.launch(clips, length)

    def flush() -> None:
        for clips, length in bucketer.flush():
            launcher.launch(clips, length)

    def report(item: BatchItem) -> BatchItem:
        if on_result:
            on_result(item)
        return item

    if jobs:
        _warm_up(solver, retargeter, jobs[0], len(jobs), max_batch)
    if workers <= 1 or len(jobs) <= 1:
        schedule = _in_process(jobs, retargeter.setup(enable_terrain_scaling), Finisher(setup, finish), add, flush, launcher)
    else:
        ahead = PREPARED_AHEAD * max_batch
        schedule = _with_workers(jobs, setup, finish, workers, add, flush, launcher, ahead, host_workers)
    try:
        for item in schedule:
            yield report(item)
    finally:
        launcher.close()


def worker_preparer(retargeter, enable_terrain_scaling: bool = False):
    """The RobotSetup that worker processes prepare clips with: the retargeter's, with one
    Delaunay thread each (the workers fill the cores)."""
    return dataclasses.replace(retargeter.setup(enable_terrain_scaling), mesh_threads=1)


def _batch_solver(retargeter) -> BatchSolver:
    """The BatchSolver of run_batch (without quality): on one device the retargeter's own
    (OmniRetargeter.solver), whose programs then serve both; on several, one over all."""
    if len(jax.local_devices()) == 1:
        return retargeter.solver
    return BatchSolver(retargeter.keypoints, retargeter.params, retargeter.scene, lambda: model_digest(retargeter.model))


def warm_up_batch(retargeter, job, count: int, max_batch: int | None = None) -> None:
    """Start building (or loading) the solver program of run_batch's first full batch for
    `count` jobs, job the first of them (its MotionData, or anything retarget takes), before
    run_batch is called: the program is the solver's (retargeter.solver on one device), which
    run_batch then uses. The quality figures' program is run_batch's to start."""
    _warm_up(_batch_solver(retargeter), retargeter, job, count, max_batch or default_max_batch())


def _warm_up(solver: BatchSolver, retargeter, job, count: int, max_batch: int) -> None:
    """solver.warm_up for the first full batch of `count` jobs (max_batch clips of job's bucket,
    the job loaded in this thread but not prepared), while the workers start and the clips are
    prepared; with fewer than max_batch jobs the batch sizes depend on how the clips fall into
    buckets, and a guess would often build a program that no batch uses. A job that fails to
    load is skipped here (its preparation reports it)."""
    if count < max_batch:
        return
    try:
        spec = retargeter.problem_spec_of(job, batch_sizes_for(max_batch, max_batch, len(solver.devices)))
    except Exception:  # noqa: BLE001 - reported where the clip is prepared
        return
    solver.warm_up(spec)


def _finished_in_process(finisher: Finisher, solved: Iterable[Solved], with_step: bool) -> Iterator[BatchItem]:
    """Each solved clip through the Finisher in this process."""
    for batch in solved:
        if batch.error is not None:
            yield from (BatchItem(index, error=batch.error) for index, _ in batch.clips)
            continue
        for index, prepared, qpos, diagnostics, figures in batch.rows():
            try:
                outcome = finisher(index, qpos, diagnostics, prepared, figures)
            except Exception as error:  # noqa: BLE001 - that clip fails, the others go on
                yield BatchItem(index, error=error)
                continue
            yield BatchItem(index, finished=outcome) if with_step else BatchItem(index, result=outcome)


def _in_process(jobs: list, setup, finisher: Finisher, add, flush, launcher: Launcher) -> Iterator[BatchItem]:
    """The lead prepares every clip; launched batches solve asynchronously (XLA
    releases the GIL), and each is finished as soon as it is solved, between two preparations.
    While a batch solves, the Delaunay calls run in the lead's thread alone (finisher.setup: one
    mesh thread)."""
    with_step = finisher.finish is not None
    if with_step:
        finisher.finish.setup(finisher.setup)
        finisher._ready = True
    for index, job in enumerate(jobs):
        try:
            add(index, (finisher.setup if launcher.busy else setup)(job))
        except Exception as error:  # noqa: BLE001 - a bad clip is reported, the batch goes on
            yield BatchItem(index, error=error)
        yield from _finished_in_process(finisher, launcher.collect(ready_only=True), with_step)
    flush()
    yield from _finished_in_process(finisher, launcher.collect(), with_step)


def _with_workers(
    jobs: list, setup, finish, workers: int, add, flush, launcher: Launcher, ahead: int, started=None
) -> Iterator[BatchItem]:
    """Worker processes (`started` HostWorkers, or `workers` new ones) prepare (and, with a
    finishing step, finish) the clips; the lead only reads the prepared clips, launches the
    batches and hands the solved ones over. It keeps two jobs per worker queued: preparation
    jobs of CLIPS_PER_JOB clips for the first `ahead` clips (the first batches wait for them),
    then of job_size (up to MAX_CLIPS_PER_JOB, smaller again near the end); a solved batch's
    finishing jobs of finishing_job_size over the workers. Preparation goes first: the
    finishing jobs of solved clips wait in the lead while fewer than `ahead` prepared clips are
    not yet solved (the device would wait for them) and clips are left to prepare. The lead
    waits for a worker job or a solved batch at once (the launcher wakes the pool's wait),
    without polling."""
    finisher = Finisher(setup, finish) if finish is not None else None
    in_lead = Finisher(setup)  # without a finishing step: the results come back to the caller
    modules = [type(finish).__module__] if finish is not None else []
    depth = 2 * workers
    per_job = max(1, min(CLIPS_PER_JOB, len(jobs) // depth))
    todo = deque(enumerate(jobs))
    solved_files: dict[int, list] = {}  # solved batch -> [its file, clips not yet finished]
    batch_of: dict[int, int] = {}  # clip index -> its solved batch
    preparing = 0  # preparation jobs pending
    unsolved = 0  # clips prepared and not yet solved
    finishing: deque[list] = deque()  # finishing jobs not yet submitted
    with (
        tempfile.TemporaryDirectory(prefix="omniretarget-clips-", dir=clip_file_folder()) as folder,
        WorkerPool(workers, setup, finisher, modules, started) as pool,
    ):
        launcher.on_solved = pool.wake

        def feed() -> None:
            """Submit preparation jobs up to `depth` pending, then the finishing jobs that may go."""
            nonlocal preparing
            while todo and preparing < depth:
                size = min(per_job, len(todo)) if len(jobs) - len(todo) < ahead else job_size(len(todo), depth, per_job)
                job = [todo.popleft() for _ in range(size)]
                calls = [(clip, os.path.join(folder, f"{index}.pkl")) for index, clip in job]
                pool.submit(prepare_in_worker, calls, ("prepare", tuple(i for i, _ in job)))
                preparing += 1
            while finishing and (not todo or unsolved >= ahead):
                part = finishing.popleft()
                pool.submit(finish_in_worker, part, ("finish", tuple(call[0] for call in part)), [call[2] for call in part])

        def received(index: int, delivered) -> PreparedClip | ClipOnFile:
            """A worker's clip: with a finishing step its ClipOnFile (its problem stacked from
            the clip file, which is kept for that step); without, the PreparedClip read and the
            file removed; or the clip as it came. Raises its preparation's error."""
            if isinstance(delivered, Exception):
                raise delivered
            if finish is None and isinstance(delivered, ClipOnFile):
                prepared = read_clip(delivered.path)
                os.unlink(delivered.path)
                return prepared
            return delivered

        def hand_over(solved: Iterable[Solved]) -> Iterator[BatchItem]:
            """Solved batches: written once as whole arrays, their clips queued for the workers'
            Finisher as (index, SolvedRows, clip file) in jobs of finishing_job_size clips (feed
            submits them); without a finishing step, results made here. Failures are reported
            now."""
            nonlocal unsolved
            for batch in solved:
                unsolved -= len(batch.clips)
                if batch.error is not None:
                    for index, prepared in batch.clips:
                        if isinstance(prepared, ClipOnFile):
                            with contextlib.suppress(OSError):
                                os.unlink(prepared.path)
                        yield BatchItem(index, error=batch.error)
                    continue
                if finisher is None:
                    for index, prepared, qpos, diagnostics, figures in batch.rows():
                        yield BatchItem(index, result=in_lead(index, qpos, diagnostics, prepared, figures))
                    continue
                number = len(solved_files)
                path, rows = write_solved(os.path.join(folder, f"solved{number}"), batch)
                solved_files[number] = [path, len(rows)]
                calls = []
                for (index, prepared), clip_rows in zip(batch.clips, rows):
                    batch_of[index] = number
                    on_file = isinstance(prepared, ClipOnFile)
                    calls.append((index, clip_rows, prepared.path if on_file else None, None if on_file else prepared))
                size = finishing_job_size(len(calls), workers)
                finishing.extend(calls[start : start + size] for start in range(0, len(calls), size))
            feed()

        def finished(index: int) -> None:
            """Clip `index` is finished: its solved batch's file goes with its last clip."""
            entry = solved_files[batch_of.pop(index)]
            entry[1] -= 1
            if entry[1] == 0:
                with contextlib.suppress(OSError):
                    os.unlink(entry[0])

        feed()
        while True:
            all_prepared = not todo and not preparing
            if all_prepared:
                flush()
            yield from hand_over(launcher.collect(ready_only=True))
            if not pool.pending:
                if not launcher.busy:
                    break
                yield from hand_over(launcher.collect(first_only=True))  # nothing else to wait for, until it is handed over
                continue
            for (kind, indices), outcomes in pool.arrived(None):
                if kind == "prepare":
                    preparing -= 1
                    for index, delivered in zip(indices, outcomes):
                        try:
                            add(index, received(index, delivered))
                            unsolved += 1
                        except Exception as error:  # noqa: BLE001 - a bad clip is reported, the batch goes on
                            yield BatchItem(index, error=error)
                    continue
                for index, outcome in zip(indices, outcomes):
                    finished(index)
                    yield BatchItem(index, error=outcome) if isinstance(outcome, Exception) else BatchItem(index, finished=outcome)
            feed()


def retarget_batch(retargeter, motions: Iterable, **options) -> list:
    """Retarget many clips; a list of RetargetResult in input order (raises the first error).

    Clips of different lengths are grouped in padded length buckets and solved by one
    jit(scan(vmap)) per bucket and batch size; each result equals retargeter.retarget(clip).
    """
    items = sorted(run_batch(retargeter, motions, **options), key=lambda item: item.index)
    for item in items:
        if item.error is not None:
            raise item.error
    return [item.result for item in items]
