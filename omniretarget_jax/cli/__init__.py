"""The omniretarget-jax command line: `omniretarget-jax [SUBCOMMAND] FLAGS`.

Subcommands: retarget (the default when the first argument is a flag or absent), batch, eval,
make-profile.
"""

from __future__ import annotations

import sys

from .batch import batch_main
from .eval import eval_main
from .make_profile import make_profile_main
from .retarget import retarget_main

SUBCOMMANDS = {
    "retarget": retarget_main,
    "batch": batch_main,
    "eval": eval_main,
    "make-profile": make_profile_main,
}


def main(argv: list[str] | None = None) -> int:
    """Dispatch to a subcommand; `omniretarget-jax FLAGS` means `omniretarget-jax retarget FLAGS`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        return SUBCOMMANDS[argv[0]](argv[1:])
    if argv and not argv[0].startswith("-"):
        print(
            f"omniretarget-jax: unknown subcommand {argv[0]!r}; known: {sorted(SUBCOMMANDS)}",
            file=sys.stderr,
        )
        return 2
    return retarget_main(argv)
