"""`python -m omniretarget_jax.main FLAGS` is `omniretarget-jax retarget FLAGS`."""

import sys

from .cli.retarget import retarget_main

if __name__ == "__main__":
    sys.exit(retarget_main(sys.argv[1:]))
