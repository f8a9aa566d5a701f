"""Many clips at once: host preparation in worker processes, device solves of padded buckets.

    jobs --(worker processes: load + prepare_clip)--> PreparedClip per clip
         --group by bucket length L--> batches of B clips (B a power of two)
         --jit(vmap(scan)) on all local devices (batch axis sharded)--> results per clip

The device works asynchronously: while one batch solves, the host keeps preparing and
grouping the next ones. A batch that exhausts device memory is split in two and retried.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .motion import as_motion_data
from .prepare import PreparedClip, prepare_clip
from .robot.mapping import KeypointMapping
from .solve.buckets import bucket_length, pad_problem, stack_problems, to_device
from .solve.clip import MIN_LANES, solve_clips
from .solve.programs import cached_compile, model_digest
from .solve.problem import SolverConfig


@dataclass(frozen=True)
class Preparer:
    """What host preparation needs of a retargeter; picklable, so it travels to workers."""

    mapping: KeypointMapping
    robot_height: float
    neutral_joints: np.ndarray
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
            config=self.config,
            height_estimation=self.height_estimation,
            base_orientation=self.base_orientation,
            mesh_threads=self.mesh_threads,
            terrain=self.terrain,
            ground_plane=self.ground_plane,
            terrain_scaling=self.terrain_scaling,
        )


# The finishing step of this worker process (set once by host_worker_init; None in the lead).
_worker_finish = None


def host_worker_init(finish=None) -> None:
    """Worker-process initialiser: JAX work on the host (the SMPL-X skeleton, a finishing
    step) stays on the CPU, so workers never claim accelerator memory; sets up `finish` once."""
    global _worker_finish
    jax.config.update("jax_platforms", "cpu")
    if finish is not None:
        finish.setup()
    _worker_finish = finish


def _finish_in_worker(index: int, result):
    return _worker_finish(index, result)


def default_max_batch() -> int:
    """Clips per device call: 4096 on accelerators, 64 on the CPU."""
    return 64 if jax.default_backend() == "cpu" else 4096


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
    """Device side: solves stacked problems of one bucket on every local device."""

    def __init__(self, keypoints, params, scene, model_digest: str = ""):
        self.keypoints = keypoints
        self.params = params
        self.scene = scene
        self.devices = jax.local_devices()
        self.mesh = Mesh(np.array(self.devices), ("clips",))
        if len(self.devices) > 1:  # robot, settings and scene replicated on every device
            replicated = NamedSharding(self.mesh, PartitionSpec())
            self.keypoints, self.params, self.scene = jax.device_put((keypoints, params, scene), replicated)
        self.model_digest = model_digest
        self.programs: dict = {}

    def program(self, stacked):
        """The compiled solver for this batch shape; on one device it is kept on disk
        (solve/programs.py), on several the jitted solver shards the clip axis."""
        if len(self.devices) > 1 or not self.model_digest:
            return solve_clips
        shape = (stacked.targets.shape, stacked.object is not None)
        if shape not in self.programs:
            args = (self.keypoints, self.params, self.scene, stacked)
            directory = Path(jax.config.jax_compilation_cache_dir) / "programs" if jax.config.jax_compilation_cache_dir else None
            self.programs[shape] = cached_compile(solve_clips, "solve_clips", args, directory, salt=self.model_digest)
        return self.programs[shape]

    def launch(self, problems: list[PreparedClip], length: int, batch: int):
        """Start the solve of up to `batch` clips padded to `length` frames (asynchronous)."""
        padded = [pad_problem(p.problem, length) for p in problems]
        padded += [padded[0]] * (batch - len(padded))  # filler clips, results discarded
        stacked = to_device(stack_problems(padded))
        if len(self.devices) > 1:
            stacked = jax.device_put(stacked, NamedSharding(self.mesh, PartitionSpec("clips")))
        return self.program(stacked)(self.keypoints, self.params, self.scene, stacked)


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
) -> Iterator[BatchItem]:
    """Retarget every job (a MotionData, DataSource, array or .npy path); yield BatchItems as
    clips finish, in no particular order. Failures are yielded, not raised.

    enable_terrain_scaling: scale the retargeter's terrain by each clip's source-to-robot scale.
    finish: an optional picklable step run on each result in the worker processes (so that
    writing outputs and quality reports does not hold up the device): finish.setup() once per
    process, then finish(index, result) -> BatchItem.finished (BatchItem.result is then None).
    """
    jobs = list(jobs)
    preparer = retargeter.preparer(enable_terrain_scaling)
    solver = BatchSolver(retargeter.keypoints, retargeter.params, retargeter.scene, model_digest(retargeter.model))
    max_batch = max_batch or default_max_batch()
    num_devices = len(solver.devices)
    workers = workers if workers is not None else min(os.cpu_count() or 1, len(jobs))

    pending: dict[int, list[tuple[int, PreparedClip]]] = {}
    in_flight: list[tuple[list[tuple[int, PreparedClip]], int, int, object]] = []

    def launch(group, length):
        batch = batch_sizes_for(len(group), max_batch, num_devices)
        try:
            outputs = solver.launch([p for _, p in group], length, batch)
        except Exception as error:  # noqa: BLE001 - failures are handled when collected
            outputs = error
        in_flight.append((group, length, batch, outputs))

    def collect(keep_last: bool = False) -> Iterator[BatchItem]:
        """Results of the launched batches (all but the newest one when keep_last)."""
        while len(in_flight) > int(keep_last):
            group, length, batch, outputs = in_flight.pop(0)
            try:
                if isinstance(outputs, Exception):
                    raise outputs
                qpos, diagnostics = jax.device_get(outputs)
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
                yield BatchItem(index, result=result)

    def add(index: int, prepared: PreparedClip):
        # clips with an object problem stack only with each other (another pytree, program)
        key = (bucket_length(prepared.problem.num_frames), prepared.problem.object is not None)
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

        for index, job in enumerate(jobs):
            try:
                add(index, preparer(job))
            except Exception as error:  # noqa: BLE001 - a bad clip is reported, the batch goes on
                yield report(BatchItem(index, error=error))
            yield from finished(collect(keep_last=True))
        flush()
        yield from finished(collect())
        return

    # Spawned workers, one mesh thread each: the processes already use every core.
    single = dataclasses.replace(preparer, mesh_threads=1)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context, initializer=host_worker_init, initargs=(finish,)) as pool:
        preparing: dict[Future, int] = {pool.submit(single, job): index for index, job in enumerate(jobs)}
        finishing: dict[Future, int] = {}

        def hand_over(items: Iterable[BatchItem]) -> Iterator[BatchItem]:
            """Solved clips go to a worker's finishing step; failures are reported now."""
            for item in items:
                if finish is None or item.error is not None:
                    yield report(item)
                else:
                    finishing[pool.submit(_finish_in_worker, item.index, item.result)] = item.index

        while preparing or finishing:
            done, _ = wait([*preparing, *finishing], return_when=FIRST_COMPLETED)
            for future in done:
                if future in preparing:
                    index = preparing.pop(future)
                    try:
                        add(index, future.result())
                    except Exception as error:  # noqa: BLE001
                        yield report(BatchItem(index, error=error))
                    if not preparing:
                        flush()
                else:
                    index = finishing.pop(future)
                    try:
                        yield report(BatchItem(index, finished=future.result()))
                    except Exception as error:  # noqa: BLE001
                        yield report(BatchItem(index, error=error))
            # Keep the newest batch solving on the device while the host prepares more.
            yield from hand_over(collect(keep_last=bool(preparing)))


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
