"""Unknown-key errors of configuration files (robot profiles, source configs, settings blocks)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from difflib import get_close_matches


def check_known_keys(values: Mapping, known: Iterable[str], where: str, what: str = "keys") -> None:
    """Raise ValueError when values has keys outside known.

    The message is ``<where>: unknown <what> [<keys>] (closest known: '<key>' -> '<known key>',
    ...); known: [...]``, the closest known key by difflib.get_close_matches, for each unknown
    key that has one.
    """
    known = sorted(known)
    unknown = [key for key in values if key not in known]
    if not unknown:
        return
    closest = []
    for key in unknown:
        match = get_close_matches(str(key), known, n=1, cutoff=0.6)
        if match:
            closest.append(f"{key!r} -> {match[0]!r}")
    hint = f" (closest known: {', '.join(closest)})" if closest else ""
    raise ValueError(f"{where}: unknown {what} {unknown}{hint}; known: {known}")
