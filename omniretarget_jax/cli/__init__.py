"""The omniretarget-jax command line: `omniretarget-jax [SUBCOMMAND] FLAGS`.

Subcommands: retarget (the default when the first argument is a flag or absent), batch, eval,
make-profile. `omniretarget-jax --help` lists them; `omniretarget-jax --version` prints the
installed package version.
"""

from __future__ import annotations

import sys
from importlib.metadata import version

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

SUMMARIES = {
    "retarget": "retarget one clip onto a robot, on flat ground or a terrain mesh (the default)",
    "batch": "convert a folder of clips, resumably, in shards for clusters",
    "eval": "quality reports, a dataset summary and plots of retargeted clips",
    "make-profile": "write a robot profile (JSON) for a humanoid URDF or MJCF",
}


def top_level_help() -> str:
    """The text of `omniretarget-jax --help`: usage and one line per subcommand."""
    width = max(map(len, SUMMARIES))
    lines = [
        "usage: omniretarget-jax [-h] [--version] [SUBCOMMAND] [FLAGS]",
        "",
        "Interaction-preserving humanoid motion retargeting in JAX.",
        "",
        "subcommands:",
        *(f"  {name:<{width}}  {summary}" for name, summary in SUMMARIES.items()),
        "",
        "`omniretarget-jax FLAGS` is `omniretarget-jax retarget FLAGS`;",
        "`omniretarget-jax SUBCOMMAND --help` lists a subcommand's flags.",
        "",
        "options:",
        "  -h, --help  show this help and exit",
        "  --version   show the package version and exit",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to a subcommand; `omniretarget-jax FLAGS` means `omniretarget-jax retarget FLAGS`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv in (["-h"], ["--help"]):
        print(top_level_help())
        return 0
    if argv == ["--version"]:
        print(f"omniretarget-jax {version('omniretarget-jax')}")
        return 0
    if argv and argv[0] in SUBCOMMANDS:
        return SUBCOMMANDS[argv[0]](argv[1:])
    if argv and not argv[0].startswith("-"):
        print(
            f"omniretarget-jax: unknown subcommand {argv[0]!r}; known: {sorted(SUBCOMMANDS)}",
            file=sys.stderr,
        )
        return 2
    return retarget_main(argv)
