"""Which robot-profile source entry a clip's source uses, and the names of its targets: one
choice for `retarget`, `batch` and `eval`.

The entry gives the joint mapping, height estimation and base orientation of the source. It is
named by a source config's ``source`` key or a --source flag (an entry name, or an adapter type
whose entry is taken), else it is the profile's entry of the adapter's type, else the profile's
active source.
"""

from __future__ import annotations

import json
from pathlib import Path


def profile_source_types(profile_path: Path | None) -> dict:
    """{entry name: adapter type} of a nested profile's source entries ({} for flat profiles or
    unreadable files, which load_robot_config then reports)."""
    from ..robot.profile import resolve_profile_path

    try:
        raw = json.loads(resolve_profile_path(profile_path).read_text())
    except (OSError, ValueError):
        return {}
    entries = raw.get("source") if isinstance(raw, dict) and isinstance(raw.get("robot"), dict) else None
    if isinstance(entries, dict):
        entries = [entries]
    if not isinstance(entries, list):
        return {}
    named = [e for e in entries if isinstance(e, dict) and (e.get("name") or e.get("type"))]
    return {e.get("name") or e.get("type"): e.get("type") for e in named}


def entry_of_type(profile_path: Path | None, source_type: str) -> str | None:
    """The name of the profile's first source entry of that adapter type, or None."""
    entries = profile_source_types(profile_path)
    return next((name for name, kind in entries.items() if kind == source_type), None)


def config_entry(profile_path: Path | None, config) -> str | None:
    """The profile source entry of a SourceConfig: its ``source`` key, else the entry of its type."""
    return config.source or entry_of_type(profile_path, config.type)


def choose_source(profile_path: Path | None, source: str | None, source_type: str | None) -> tuple[str, str | None]:
    """(adapter type, profile source entry name or None) of a --source NAME (a profile source
    entry or a registered adapter type) and an adapter type (None: that of the entry).
    ValueError naming the flag for a name that is neither, an adapter type that is not
    registered, or a --source type that contradicts the adapter type."""
    from .registry import registered_sources

    entries = profile_source_types(profile_path)
    if source is None:
        if source_type is None:
            raise ValueError("no source type: give --source-type or --source")
        entry = entry_of_type(profile_path, source_type)
    elif source in entries:
        entry, source_type = source, source_type or entries[source] or source
    elif source in registered_sources():
        if source_type is not None and source_type != source:
            raise ValueError(f"--source {source!r} names another source type than --source-type {source_type!r}")
        source_type, entry = source, entry_of_type(profile_path, source)
    else:
        raise ValueError(
            f"--source {source!r} is neither a source entry of the robot profile"
            f" ({sorted(entries)}) nor a registered source type ({registered_sources()})"
        )
    if source_type not in registered_sources():
        raise ValueError(f"source type {source_type!r} is not registered; known: {registered_sources()}")
    return source_type, entry


def target_names_for(
    mapping: dict[str, str], listed: tuple[str, ...] | None, motion, profile_source: str | None
) -> tuple[str, ...]:
    """The names of the clip's targets for the retargeter, given a profile's joint_mapping and
    source_target_names (listed): the clip's own, or the listed names when those have the
    clip's count and only they cover the mapping."""
    names = tuple(motion.target_names)
    if listed and len(listed) == len(names) and not set(mapping) <= set(names):
        names = tuple(listed)
    missing = [target for target in mapping if target not in names]
    if missing:
        entry = f"source entry {profile_source!r}" if profile_source else "default source entry"
        raise ValueError(
            f"{motion.source}: the joint mapping of the robot profile's {entry} names targets the"
            f" clip lacks: {missing}; choose a profile source entry that fits (the source config's"
            f" 'source' key). The clip's targets: {list(names)}"
        )
    return names
