"""The registry of source adapters: adapters register themselves by name.

    @register("my_format")
    class MyFormatSource(DataSource): ...

    create_data_source("my_format", "clip.ext", {"option": 1}).load()  -> MotionData
"""

from __future__ import annotations

from pathlib import Path
from .base import DataSource

_ADAPTERS: dict[str, type[DataSource]] = {}


def register(name: str):
    """Class decorator: make the adapter available to create_data_source under name."""

    def decorate(adapter: type[DataSource]) -> type[DataSource]:
        if name in _ADAPTERS and _ADAPTERS[name] is not adapter:
            raise ValueError(f"source adapter {name!r} is already registered by {_ADAPTERS[name]!r}")
        _ADAPTERS[name] = adapter
        return adapter

    return decorate


def registered_sources() -> list[str]:
    """Names of the registered adapters, sorted."""
    return sorted(_ADAPTERS)


def create_data_source(source_type: str, motion_file: str | Path, source_config: dict | None = None) -> DataSource:
    """The adapter registered as source_type, for motion_file with source_config options."""
    if source_type not in _ADAPTERS:
        raise ValueError(f"unknown source type {source_type!r}; known: {registered_sources()}")
    return _ADAPTERS[source_type].from_config(motion_file, dict(source_config or {}))
