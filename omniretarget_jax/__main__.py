"""`python -m omniretarget_jax` is the `omniretarget-jax` command."""

import sys

from .cli import main

sys.exit(main())
