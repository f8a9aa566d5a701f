"""Many clips at once: host preparation in worker processes, device solves of padded buckets.

    jobs --(worker processes: load + prepare_clip)--> PreparedClip per clip
         --group by bucket length L--> batches of B clips (B a power of two)
         --jit(vmap(scan)) on all local devices (each its share of the batch)--> results per clip

The device works asynchronously: while one batch solves, the host keeps preparing and
grouping the next ones. A batch that exhausts device memory is split in two and retried.

With worker processes, a prepared clip travels as a file (clip files): the worker that prepares
it pickles it into a folder of the run (in /dev/shm where it has room), the lead reads it there,
and the worker that finishes the solved clip reads it there again and removes it, so the lead
sends that worker the solved rows alone. A file read costs the lead a fraction of what the
executor's pipes cost per byte, and the clip crosses no pipe.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import multiprocessing
import os
import pickle
import queue
import shutil
import tempfile
import threading
import traceback
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .cores import usable_cores
from .motion import as_motion_data
from .prepare import PreparedClip, prepare_clip
from .robot.mapping import KeypointMapping
from .solve.buckets import bucket_length, problem_spec_like, stack_on_device
from .solve.clip import MIN_LANES, solve_clips
from .solve.programs import cached_compile, model_digest
from .solve.problem import SolverConfig


@dataclass(frozen=True)
class Preparer:
    """What host preparation needs of a retargeter; picklable, so it travels to workers."""

    mapping: KeypointMapping
    robot_height: float
    neutral_joints: np.ndarray
    foot_keypoint_heights: dict  # foot target name -> height (m) above the sole, see prepare_clip
    config: SolverConfig
    source_target_names: tuple[str, ...]
    height_estimation: dict | None
    base_orientation: dict | None
    mesh_threads: int | None = None
    terrain: object = None  # trimesh.Trimesh of the terrain, None for flat ground
    ground_plane: bool = True
    terrain_scaling: bool = False

    def __call__(self, motion) -> PreparedClip:
        """Load (if it is a file or a DataSource) and prepare one clip."""
        motion = as_motion_data(motion, target_names=self.source_target_names)
        return prepare_clip(
            motion,
            self.mapping,
            robot_height=self.robot_height,
            neutral_joints=self.neutral_joints,
            foot_keypoint_heights=self.foot_keypoint_heights,
            config=self.config,
            height_estimation=self.height_estimation,
            base_orientation=self.base_orientation,
            mesh_threads=self.mesh_threads,
            terrain=self.terrain,
            ground_plane=self.ground_plane,
            terrain_scaling=self.terrain_scaling,
        )


# This worker process's preparation and finishing steps (set once by host_worker_init; None
# in the lead process).
_worker_preparer = None
_worker_finish = None
_worker_finish_ready = False

# Host workers run numpy single-threaded: they are one process per core already, and BLAS
# thread pools of several processes on the same cores slow the preparation down by half.
SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# Imported once by the fork server, before it forks the workers.
WORKER_MODULES = ["omniretarget_jax.batch", "omniretarget_jax.metrics", "omniretarget_jax.export"]


def host_worker_init(finish=None, preparer=None) -> None:
    """Worker-process initialiser: JAX work on the host (the SMPL-X skeleton, a finishing
    step) stays on the CPU, so workers never claim accelerator memory; keeps `preparer` (run on
    every job) and `finish` (set up on its first clip, so that preparation starts at once)."""
    global _worker_preparer, _worker_finish, _worker_finish_ready
    jax.config.update("jax_platforms", "cpu")
    _worker_preparer, _worker_finish, _worker_finish_ready = preparer, finish, False


# /dev/shm holds the clip files when it has this much room (bytes) free: a run keeps up to
# about 1.5k clips of 0.5 MB (300 frames of G1) there. Else they go to the temporary folder.
CLIP_FILE_ROOM = 2 << 30
# Clips per worker job (preparations and finishing steps): every job costs the lead the
# executor's round trip (thread wake-ups, pipes), about as much as the clip's other lead work.
CLIPS_PER_JOB = 8


def clip_file_folder() -> str | None:
    """Where a run's folder of clip files goes: /dev/shm (memory) when it exists with
    CLIP_FILE_ROOM free, else None (tempfile's default folder)."""
    try:
        return "/dev/shm" if shutil.disk_usage("/dev/shm").free >= CLIP_FILE_ROOM else None
    except OSError:
        return None


def write_clip(prepared: PreparedClip, path: str) -> None:
    with open(path, "wb") as file:
        pickle.dump(prepared, file, protocol=pickle.HIGHEST_PROTOCOL)


def read_clip(path: str) -> PreparedClip:
    with open(path, "rb") as file:
        return pickle.load(file)


def _prepare_in_worker(job, path: str | None = None) -> PreparedClip | str:
    """The job's PreparedClip; with a path, written there (write_clip) and the path returned
    instead (the clip itself where the file cannot be written)."""
    prepared = _worker_preparer(job)
    if path is None:
        return prepared
    try:
        write_clip(prepared, path)
    except OSError:
        with contextlib.suppress(OSError):
            os.unlink(path)
        return prepared
    return path


def _finish_in_worker(index: int, result, path: str | None = None):
    """The finishing step of a result; with a path, the result's PreparedClip is read from that
    clip file (which is then removed) into result.prepared."""
    global _worker_finish_ready
    if not _worker_finish_ready:
        _worker_finish.setup()
        _worker_finish_ready = True
    if path is not None:
        result = dataclasses.replace(result, prepared=read_clip(path))
        os.unlink(path)
    return _worker_finish(index, result)


def _run_each(function, calls: list[tuple]) -> list:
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


@contextlib.contextmanager
def host_worker_pool(workers: int, preparer=None, finish=None, modules: Iterable[str] = ()):
    """A ProcessPoolExecutor of `workers` host processes (initialised by host_worker_init).

    Where the platform has it, the workers are forked from a fork server that has imported
    this package (and `modules`, e.g. the module of `finish`) once, instead of each importing
    it (seconds of CPU per worker); else they are spawned. Their numpy runs single-threaded
    (SINGLE_THREADED, unless the environment sets those variables). A fork server started
    here is stopped on exit, so that every run pays for its own workers.

    Starting a worker blocks until the fork server has imported the modules: submit the first
    jobs from a thread to overlap that with other work.
    """
    from multiprocessing import forkserver

    environment = {k: v for k, v in SINGLE_THREADED.items() if k not in os.environ}
    server = getattr(forkserver, "_forkserver", None)
    use_server = "forkserver" in multiprocessing.get_all_start_methods() and server is not None
    started_server = False
    os.environ.update(environment)  # inherited by the fork server or the spawned workers
    try:
        if use_server:
            context = multiprocessing.get_context("forkserver")
            started_server = getattr(server, "_forkserver_pid", 0) is None
            if started_server:
                context.set_forkserver_preload(list(dict.fromkeys([*WORKER_MODULES, *modules])))
                forkserver.ensure_running()
        else:
            context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context, initializer=host_worker_init, initargs=(finish, preparer)) as pool:
            yield pool
    finally:
        for key in environment:
            os.environ.pop(key, None)
        if started_server and hasattr(server, "_stop"):
            server._stop()


def default_max_batch() -> int:
    """Clips per device call: 32 on the CPU (where a batch of 32 solves about as fast per clip
    as one of 64, and the next batch's preparation overlaps its solve), 512 on accelerators (on
    an H100 a batch of 512 solves 199k frames/s, 2,048 335k: 512 already outruns the host's
    preparation, and a dataset then solves in several batches that overlap the preparation and
    the finishing of the others instead of one batch after all the preparation)."""
    return 32 if jax.default_backend() == "cpu" else 512


def default_workers(num_jobs: int) -> int:
    """Host worker processes for num_jobs clips (at most one per clip): none on the CPU backend
    with two cores or fewer, one per core on a larger CPU backend, one per core but one beside
    an accelerator (the cores this process may use: cores.usable_cores).

    On two cores the solve runs on the same cores: the lead process prepares and finishes the
    clips while XLA solves the launched batches (it releases the GIL), which costs less than
    starting worker processes and passing every clip through them. Beside an accelerator the
    lead keeps a core of its own: it receives every prepared clip, stacks and launches the
    batches and hands the solved clips to the workers, and the device waits when it waits."""
    cores = usable_cores()
    if jax.default_backend() == "cpu":
        return 0 if cores <= 2 else min(cores, num_jobs)
    return min(max(cores - 1, 1), num_jobs)


def batch_sizes_for(count: int, max_batch: int, num_devices: int) -> int:
    """Padded batch size for count clips: num_devices * MIN_LANES times a power of two (a power of
    two on 1, 2, 4, 8 devices), at least MIN_LANES lanes on each of
    num_devices devices (so every device runs the program a one-clip solve runs, see
    solve.clip.MIN_LANES), at most max_batch (unless that is below this)."""
    size = num_devices * MIN_LANES
    while size < min(count, max_batch):
        size *= 2
    return size


class BatchSolver:
    """Device side: solves stacked problems of one bucket on every local device.

    model_digest: solve.programs.model_digest of the robot model (or a callable that computes
    it, called once, where it is first needed), the salt of the programs kept on disk; empty:
    the programs are jitted, not kept. quality: a metrics.device.DeviceQuality, whose figures
    of every batch without an object are computed on the device right after its solve.
    """

    def __init__(self, keypoints, params, scene, model_digest: str | Callable[[], str] = "", quality=None):
        self.keypoints = keypoints
        self.params = params
        self.scene = scene
        self.quality = quality
        self.devices = jax.local_devices()
        self.mesh = Mesh(np.array(self.devices), ("clips",))
        if len(self.devices) > 1:  # robot, settings and scene replicated on every device
            replicated = NamedSharding(self.mesh, PartitionSpec())
            self.keypoints, self.params, self.scene = jax.device_put((keypoints, params, scene), replicated)
            if quality is not None:
                model, grid = jax.device_put((quality.model, quality.grid), replicated)
                self.quality = dataclasses.replace(quality, model=model, grid=grid)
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

    @property
    def model_digest(self) -> str:
        if callable(self._digest):
            self._digest = self._digest()
        return self._digest

    def _kept_on_disk(self) -> bool:
        return len(self.devices) == 1 and bool(self._digest)

    def _program(self, stacked) -> Future:
        """The Future of the compiled program for stacked's shape: the first caller compiles
        it (or loads it from disk), later ones wait for it."""
        shape = (stacked.targets.shape, stacked.object is not None)
        with self._lock:
            future, owner = self.programs.get(shape), False
            if future is None:
                future = self.programs[shape] = Future()
                owner = True
        if owner:
            try:
                args = (self.keypoints, self.params, self.scene, stacked)
                cache = jax.config.jax_compilation_cache_dir
                directory = Path(cache) / "programs" if cache else None
                future.set_result(cached_compile(solve_clips, "solve_clips", args, directory, salt=self.model_digest))
            except BaseException as error:  # noqa: BLE001 - raised where the program is used
                future.set_exception(error)
        return future

    def program(self, stacked):
        """The compiled solver for this batch shape, stacked problems -> (qpos, diagnostics)
        with the robot, settings and scene bound; on one device it is kept on disk
        (solve/programs.py), on several each device solves its share of the clip axis."""
        if not self._kept_on_disk():
            solve = self._sharded if len(self.devices) > 1 else solve_clips
            return functools.partial(solve, self.keypoints, self.params, self.scene)
        return functools.partial(self._program(stacked).result(), self._leaves)

    def warm_up(self, spec) -> None:
        """Compile (or load from disk) the program for a batch of shape `spec` (solve.buckets.problem_spec)
        in a background thread, so that the host goes on preparing clips meanwhile."""
        if self._kept_on_disk():
            threading.Thread(target=self._program, args=(spec,), daemon=True).start()

    def launch(self, problems: list[PreparedClip], length: int, batch: int):
        """Start the solve of up to `batch` clips padded to `length` frames (asynchronous):
        (qpos, diagnostics, quality figures or None); the lanes past the clips are filler,
        their results discarded."""
        sharding = NamedSharding(self.mesh, PartitionSpec("clips")) if len(self.devices) > 1 else None
        stacked = stack_on_device([p.problem for p in problems], length, batch, sharding)
        qpos, diagnostics = self.program(stacked)(stacked)
        with_figures = self.quality is not None and stacked.object is None
        return qpos, diagnostics, self.quality.figures(qpos, stacked) if with_figures else None


def _is_out_of_memory(error: Exception) -> bool:
    return "RESOURCE_EXHAUSTED" in str(error) or "Out of memory" in str(error)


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
) -> Iterator[BatchItem]:
    """Retarget every job (a MotionData, DataSource, array or .npy path); yield BatchItems as
    clips finish, in no particular order. Failures are yielded, not raised.

    enable_terrain_scaling: scale the retargeter's terrain by each clip's source-to-robot scale.
    finish: an optional picklable step run on each result in the worker processes (so that
    writing outputs and quality reports does not hold up the device): finish.setup() once per
    process, then finish(index, result) -> BatchItem.finished (BatchItem.result is then None).
    quality: a metrics.device.DeviceQuality: each result of a batch without an object carries
    its quality figures (RetargetResult.quality_figures), computed on the device.
    """
    jobs = list(jobs)
    preparer = retargeter.preparer(enable_terrain_scaling)
    solver = BatchSolver(
        retargeter.keypoints, retargeter.params, retargeter.scene, lambda: model_digest(retargeter.model), quality
    )
    max_batch = max_batch or default_max_batch()
    num_devices = len(solver.devices)
    workers = workers if workers is not None else default_workers(len(jobs))

    pending: dict[int, list[tuple[int, PreparedClip]]] = {}
    in_flight: list[tuple[list[tuple[int, PreparedClip]], int, int, object]] = []

    def launch(group, length):
        batch = batch_sizes_for(len(group), max_batch, num_devices)
        try:
            outputs = solver.launch([p for _, p in group], length, batch)
        except Exception as error:  # noqa: BLE001 - failures are handled when collected
            outputs = error
        in_flight.append((group, length, batch, outputs))

    def solved(outputs) -> bool:
        """Whether a launched batch is done (or failed), without waiting for it."""
        if isinstance(outputs, Exception):
            return True
        try:
            return all(leaf.is_ready() for leaf in jax.tree.leaves(outputs))
        except Exception:  # noqa: BLE001 - a failed computation: device_get raises it
            return True

    def collect(ready_only: bool = False) -> Iterator[BatchItem]:
        """Results of the launched batches, in launch order (only those already solved when
        ready_only)."""
        while in_flight and (not ready_only or solved(in_flight[0][3])):
            group, length, batch, outputs = in_flight.pop(0)
            try:
                if isinstance(outputs, Exception):
                    raise outputs
                qpos, diagnostics, figures = jax.device_get(outputs)
            except Exception as error:  # noqa: BLE001 - split on out-of-memory, report others
                if _is_out_of_memory(error) and len(group) > 1:
                    half = len(group) // 2
                    launch(group[:half], length)
                    launch(group[half:], length)
                else:
                    yield from (BatchItem(index, error=error) for index, _ in group)
                continue
            for row, (index, prepared) in enumerate(group):
                frames = prepared.problem.num_frames
                result = retargeter.result_from(
                    qpos[row, :frames], {k: v[row, :frames] for k, v in diagnostics.items()}, prepared
                )
                if figures is not None:
                    result = dataclasses.replace(result, quality_figures={k: v[row] for k, v in figures.items()})
                yield BatchItem(index, result=result)

    warmed = []

    def add(index: int, prepared: PreparedClip):
        # clips with an object problem stack only with each other (another pytree, program)
        key = (bucket_length(prepared.problem.num_frames), prepared.problem.object is not None)
        # With at least max_batch jobs, the first full batch's program, most likely, is compiled
        # while clips are prepared; with fewer, the batch sizes depend on how the clips fall into
        # buckets, and a guess would often compile a program that no batch uses.
        if not warmed and len(jobs) >= max_batch:
            warmed.append(key)
            solver.warm_up(problem_spec_like(prepared.problem, batch_sizes_for(max_batch, max_batch, num_devices), key[0]))
        group = pending.setdefault(key, [])
        group.append((index, prepared))
        if len(group) >= max_batch:
            launch(pending.pop(key), key[0])

    def report(item: BatchItem) -> BatchItem:
        if on_result:
            on_result(item)
        return item

    def flush() -> None:
        for key in sorted(pending):
            launch(pending[key], key[0])
        pending.clear()

    if workers <= 1 or len(jobs) <= 1:
        if finish is not None:
            finish.setup()

        def finished(items: Iterable[BatchItem]) -> Iterator[BatchItem]:
            for item in items:
                if finish is not None and item.error is None:
                    try:
                        item = BatchItem(item.index, finished=finish(item.index, item.result))
                    except Exception as error:  # noqa: BLE001
                        item = BatchItem(item.index, error=error)
                yield report(item)

        # The lead prepares every clip; launched batches solve asynchronously (XLA releases
        # the GIL), and each is finished as soon as it is solved, between two preparations.
        # While a batch solves, the Delaunay calls run in the lead's thread alone.
        single = dataclasses.replace(preparer, mesh_threads=1)
        for index, job in enumerate(jobs):
            try:
                add(index, (single if in_flight else preparer)(job))
            except Exception as error:  # noqa: BLE001 - a bad clip is reported, the batch goes on
                yield report(BatchItem(index, error=error))
            yield from finished(collect(ready_only=True))
        flush()
        yield from finished(collect())
        return

    # Worker processes, one mesh thread each: the processes already use every core. While they
    # start (the first submit blocks until the fork server has imported the package, so the
    # first jobs are submitted from a thread), the lead prepares clips itself; once a worker has
    # delivered, the lead only feeds the device and routes clips, keeping two jobs (of up to
    # CLIPS_PER_JOB clips) per worker queued so that finishing steps do not wait behind all the
    # preparations. Futures report their completion on a queue (cheaper to poll than waiting
    # on every pending future).
    single = dataclasses.replace(preparer, mesh_threads=1)
    modules = [type(finish).__module__] if finish is not None else []
    with (
        tempfile.TemporaryDirectory(prefix="omniretarget-clips-", dir=clip_file_folder()) as folder,
        host_worker_pool(workers, single, finish, modules) as pool,
    ):
        todo = deque(enumerate(jobs))
        preparing: dict[Future, list[int]] = {}  # a worker job -> its clips' indices
        finishing: dict[Future, list[int]] = {}
        clip_files: dict[int, str] = {}  # clip index -> its clip file, until it is finished
        completed: queue.SimpleQueue[Future] = queue.SimpleQueue()
        queue_depth = 2 * workers
        clips_per_job = max(1, min(CLIPS_PER_JOB, len(jobs) // queue_depth))

        def submit(function, *args) -> Future:
            try:
                return pool.submit(function, *args)
            except Exception as error:  # noqa: BLE001 - a broken pool: the clips fail
                future = Future()
                future.set_exception(error)
                return future

        def track(futures: dict[Future, list[int]], future: Future, indices: list[int]) -> None:
            futures[future] = indices
            future.add_done_callback(completed.put)

        def next_job() -> list[tuple[int, object]]:
            return [todo.popleft() for _ in range(min(clips_per_job, len(todo)))]

        def prepare_in_worker(job: list[tuple[int, object]]) -> Future:
            calls = [(clip, os.path.join(folder, f"{index}.pkl")) for index, clip in job]
            return submit(_run_each, _prepare_in_worker, calls)

        def arrived(timeout: float | None) -> list[Future]:
            """The futures completed since the last call, waiting up to timeout seconds (None:
            without limit) for the first."""
            try:
                done = [completed.get(timeout=timeout)]
            except queue.Empty:
                return []
            while not completed.empty():
                done.append(completed.get())
            return done

        def outcomes(future: Future, count: int) -> list:
            """A worker job's outcome per clip (_run_each), its error for each if it failed."""
            try:
                return future.result()
            except Exception as error:  # noqa: BLE001 - e.g. a broken pool
                return [error] * count

        def received(index: int, delivered: PreparedClip | str | Exception) -> PreparedClip:
            """A worker's clip: read from its clip file (kept for the finishing step, else
            removed) or as it came; raises its preparation's error."""
            if isinstance(delivered, Exception):
                raise delivered
            if not isinstance(delivered, str):
                return delivered
            prepared = read_clip(delivered)
            if finish is None:
                os.unlink(delivered)
            else:
                clip_files[index] = delivered
            return prepared

        first = []
        while todo and len(first) < queue_depth:
            first.append(next_job())
        starting: list[Future] = []
        starter = threading.Thread(target=lambda: starting.extend(map(prepare_in_worker, first)))
        starter.start()
        workers_up = False

        def finish_in_worker(calls: list[tuple]) -> None:
            track(finishing, submit(_run_each, _finish_in_worker, calls), [index for index, _, _ in calls])

        def hand_over(items: Iterable[BatchItem]) -> Iterator[BatchItem]:
            """Solved clips go to the workers' finishing step, up to clips_per_job a job
            (without their PreparedClip where it waits in a clip file); failures are
            reported now."""
            calls = []
            for item in items:
                if finish is None or item.error is not None:
                    yield report(item)
                    continue
                path = clip_files.pop(item.index, None)
                result = item.result if path is None else dataclasses.replace(item.result, prepared=None)
                calls.append((item.index, result, path))
                if len(calls) == clips_per_job:
                    finish_in_worker(calls)
                    calls = []
            if calls:
                finish_in_worker(calls)

        while True:
            started = not starter.is_alive()
            if started and first:  # the first submissions are in
                for future, job in zip(starting, first):
                    track(preparing, future, [index for index, _ in job])
                first = []
            lead_prepares = bool(todo) and not (started and workers_up)
            if lead_prepares:
                index, job = todo.popleft()
                try:
                    add(index, single(job))
                except Exception as error:  # noqa: BLE001 - a bad clip is reported, the batch goes on
                    yield report(BatchItem(index, error=error))
            elif started:
                while todo and len(preparing) < queue_depth:
                    job = next_job()
                    track(preparing, prepare_in_worker(job), [index for index, _ in job])
            all_prepared = started and not todo and not preparing
            if all_prepared:
                flush()
            yield from hand_over(collect(ready_only=True))
            if all_prepared and not finishing and not in_flight:
                break
            if not preparing and not finishing:
                if not started:
                    if not lead_prepares:
                        starter.join(0.01)
                elif in_flight:  # nothing else to wait for: wait for the device
                    yield from hand_over(collect())
                continue
            if lead_prepares:
                timeout = 0.0
            elif not started or in_flight:
                timeout = 0.005  # keep polling the device and the starter
            else:
                timeout = None
            for future in arrived(timeout):
                if future in preparing:
                    indices = preparing.pop(future)
                    workers_up = True
                    for index, delivered in zip(indices, outcomes(future, len(indices))):
                        try:
                            add(index, received(index, delivered))
                        except Exception as error:  # noqa: BLE001
                            yield report(BatchItem(index, error=error))
                else:
                    indices = finishing.pop(future)
                    for index, outcome in zip(indices, outcomes(future, len(indices))):
                        if isinstance(outcome, Exception):
                            yield report(BatchItem(index, error=outcome))
                        else:
                            yield report(BatchItem(index, finished=outcome))


def retarget_batch(retargeter, motions: Iterable, **options) -> list:
    """Retarget many clips; a list of RetargetResult in input order (raises the first error).

    Clips of different lengths are grouped in padded length buckets and solved by one
    jit(vmap(scan)) per bucket and batch size; each result equals retargeter.retarget(clip).
    """
    items = sorted(run_batch(retargeter, motions, **options), key=lambda item: item.index)
    for item in items:
        if item.error is not None:
            raise item.error
    return [item.result for item in items]
