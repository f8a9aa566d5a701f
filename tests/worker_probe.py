"""A finishing step that also reports which heavy packages its worker process has imported
(tests/test_workers.py). This module imports none of them: the workers' fork server imports it."""

import os
import sys
import time

HEAVY = ("jax", "jaxlib", "trimesh")
# what the converter's worker processes do not import either: MuJoCo's OpenGL back end
# (cores.WORKER_ENVIRONMENT) and the command line's modules (tyro)
NOT_IN_WORKERS = (*HEAVY, "glfw", "tyro")


class HeavyModules:
    """finish(index, result) of the wrapped step, the NOT_IN_WORKERS modules imported by then, and
    whether the worker's robot set-up has loaded its model (robot_setup.RobotSetup loads it
    from its file where it is first used)."""

    def __init__(self, finish):
        self.finish = finish
        self.robot = None

    def setup(self, robot) -> None:
        self.robot = robot
        self.finish.setup(robot)

    def __call__(self, index: int, result):
        written = self.finish(index, result)
        return written, sorted(name for name in NOT_IN_WORKERS if name in sys.modules), "model" in vars(self.robot)


class Frames:
    """A finishing step that returns the result's frame count."""

    def setup(self, robot) -> None:
        pass

    def __call__(self, index: int, result) -> int:
        return len(result.qpos)


class WorkerEndingClip:
    """A clip whose load ends the process that loads it (exit code 9), as a crash would: load it
    only in a worker process."""

    def load(self):
        os._exit(9)


class EndingFrames(Frames):
    """Frames, except that finishing clip `index` ends the worker process (exit code 9)."""

    def __init__(self, index: int):
        self.index = index

    def __call__(self, index: int, result) -> int:
        if index == self.index:
            os._exit(9)
        return super().__call__(index, result)


class SlowClip:
    """A clip (MotionData) whose load takes `seconds` longer: preparation slower than the solve."""

    def __init__(self, motion, seconds: float):
        self.motion, self.seconds = motion, seconds

    def load(self):
        time.sleep(self.seconds)
        return self.motion
