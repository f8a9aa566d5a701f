"""The dataset converter's steps of one clip that run in its worker processes: ClipSource
(the clip to load, its targets checked against the batch's) and ClipWriter (its outputs, its
preparation record and its quality sidecar). Workers unpickle both, so this module imports
none of the command line's modules (tyro and the other commands)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from .data_sources.entries import target_names_for
from .robot.profile import RobotProfile


@dataclass(frozen=True)
class ClipSource:
    """One clip of a batch (a job of run_batch): loaded by its source config, its targets named
    as target_names_for names them, which must be the batch's names (those of its first clip,
    the retargeter's source_target_names, to which the source config's joint_mapping,
    height_estimation and base_orientation were fitted). joint_mapping, source_target_names:
    the batch profile's (they name the targets); entry: the profile source entry."""

    config: object  # SourceConfig
    joint_mapping: dict[str, str]
    source_target_names: tuple[str, ...] | None
    entry: str | None
    names: tuple[str, ...]

    def load(self):
        motion = self.config.load()
        names = target_names_for(self.joint_mapping, self.source_target_names, motion, self.entry)
        if names != self.names:
            raise ValueError(
                f"{motion.source}: its targets {list(names)} are not those of the batch's first clip "
                f"{list(self.names)}; convert clips of another skeleton in a batch of their own"
            )
        return dataclasses.replace(motion, target_names=names)


@dataclass
class ClipWriter:
    """The converter's finishing step, run in the batch workers: writes clip `index`'s outputs
    (clips: each clip's path below `input`, its outputs' below `output`) in every selected
    format, its preparation record (when `source`, the batch's SourceConfig without a motion,
    is given: clip i's is source.with_motion(input / clips[i]); record_settings:
    PreparationRecord.of's settings) and its quality-report sidecar, returns {"frames",
    "accepted", "report_s"}. The sidecar is made from the figures
    the device computed with the solve (result.quality_figures, turned into a report by
    quality, a metrics.labels.QualityLabels) where the clip has them and they cover it
    (metrics.labels.covers), else by the host Evaluator.

    Picklable without its retargeter and Evaluator, the clips' paths as strings (what every
    worker unpickles does not grow by an object a clip): setup(robot) takes the lead's RobotSetup
    (robot_setup.py: its model, joints, mapping, feet and terrain grid) when given, else builds
    a retargeter from the profile (a RobotProfile) and terrain path; the host
    Evaluator is built from it once per process, by the first clip that needs it (none while
    the device's figures cover every clip). The report is scored on the terrain each clip was
    solved against.
    """

    output: Path
    clips: Sequence[str | Path]
    profile: RobotProfile
    terrain: str | None = None
    formats: tuple[str, ...] = ("seed",)
    beyondmimic_fps: int = 50
    csv_fps: float = 30.0
    retargeter: object = None
    evaluator: object = None
    robot: object = None  # robot_setup.RobotSetup, given to setup()
    quality: object = None  # metrics.labels.QualityLabels: sidecars from the device's figures
    source: object = None  # data_sources.config.SourceConfig of every clip, without a motion
    input: Path | None = None
    record_settings: dict = field(default_factory=dict)

    def __getstate__(self) -> dict:
        clips = tuple(map(str, self.clips))
        return {**self.__dict__, "clips": clips, "retargeter": None, "evaluator": None, "robot": None}

    def setup(self, robot=None) -> None:
        if self.robot is not None or self.retargeter is not None:
            return
        if robot is not None:
            self.robot = robot
        else:
            from .retargeter import from_profile

            self.retargeter = from_profile(self.profile, terrain_mesh_path=self.terrain)

    def host_evaluator(self):
        """The host Evaluator of the robot set up (built on first use)."""
        if self.evaluator is None:
            from .metrics import evaluator_from_profile

            if self.robot is not None:
                self.evaluator = evaluator_from_profile(self.robot, self.profile, feet=self.robot.feet)
            else:
                self.evaluator = evaluator_from_profile(self.retargeter, self.profile)
        return self.evaluator

    def solved_terrain(self, prepared):
        """The terrain a clip was solved against (RobotSetup.solved_terrain)."""
        return (self.robot or self.retargeter.setup()).solved_terrain(prepared)

    def __call__(self, index: int, result) -> dict:
        from . import dataset
        from .export import write_atomic_text, write_outputs
        from .preparation_record import PreparationRecord, record_path

        clip = Path(self.clips[index])
        stem = dataset.output_stem(self.output, clip)
        robot = self.robot or self.retargeter
        model = robot.model if "beyondmimic" in self.formats else None  # a worker's loads on first use
        write_outputs(
            stem, self.formats, model, result.qpos, result.framerate,
            beyondmimic_fps=self.beyondmimic_fps, csv_fps=self.csv_fps, joint_names=robot.joints.names,
        )
        if self.source is not None:
            source = self.source.with_motion(Path(self.input) / clip)
            record = PreparationRecord.of(result.prepared, source, **self.record_settings)
            write_atomic_text(record_path(stem), record.to_json())
        from .metrics.labels import covers

        started = time.perf_counter()
        if self.quality is not None and result.quality_figures is not None and covers(result.prepared):
            report = self.quality.report(result.quality_figures, str(clip), result.framerate, result.scale)
        else:
            report = self.host_evaluator().evaluate(result, self.solved_terrain(result.prepared), clip=str(clip))
        report_s = time.perf_counter() - started
        write_atomic_text(dataset.sidecar_path(stem), report.to_json(per_frame=False))
        return {"frames": len(result.qpos), "accepted": report.accepted, "report_s": report_s}
