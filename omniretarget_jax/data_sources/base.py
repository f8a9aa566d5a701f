"""The source-adapter interface: a DataSource turns one motion file into MotionData."""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from pathlib import Path

from ..keys import check_known_keys
from ..motion import MotionData


class DataSource(ABC):
    """One motion file of one source format. Subclasses take (motion_file, **options) in their
    constructor and implement load().
    """

    motion_file: Path

    @classmethod
    def from_config(cls, motion_file: str | Path, source_config: dict) -> "DataSource":
        """The adapter for motion_file with options from a config dict (e.g. a YAML file)."""
        accepted = set(inspect.signature(cls.__init__).parameters) - {"self", "motion_file"}
        check_known_keys(source_config, accepted, f"{cls.__name__} for {motion_file}", "options")
        return cls(motion_file, **source_config)

    @abstractmethod
    def load(self) -> MotionData:
        """Read the file into MotionData (positions (T, J, 3), metres, +Z up, names, framerate)."""
