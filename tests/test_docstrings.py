"""Docstrings that document data the code returns name all of it."""

import ast
from pathlib import Path

from omniretarget_jax.retargeter import RetargetResult

ROOT = Path(__file__).resolve().parent.parent


def diagnostic_keys() -> list[str]:
    """The keys of the diagnostics dict that solve/frame.py's solve_frame returns."""
    tree = ast.parse((ROOT / "omniretarget_jax/solve/frame.py").read_text())
    solve_frame = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "solve_frame")
    for node in ast.walk(solve_frame):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "diagnostics" for t in node.targets):
            assert isinstance(node.value, ast.Dict)
            return [k.value for k in node.value.keys]
    raise AssertionError("solve_frame builds no diagnostics dict")


def test_retarget_result_names_every_diagnostic():
    keys = diagnostic_keys()
    assert "violation" in keys
    missing = [k for k in keys if k not in RetargetResult.__doc__]
    assert not missing, f"RetargetResult's docstring does not describe diagnostics {missing}"
