"""scripts/bench.py loaded as a module (it is a script, not part of the package), for the tests
of its figures and of the figures it defines (floating frames)."""

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location("bench", Path(__file__).resolve().parents[1] / "scripts" / "bench.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)
