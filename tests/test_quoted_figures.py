"""Figures of the reference implementation quoted in the README and the benchmarks are those of
shared/METHOD.md section 1 (its working install: 0.47 to 0.86 s per frame)."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = "0.47 to 0.86 s per frame"


@pytest.mark.parametrize("path", ["README.md", "scripts/bench.py", "benchmarks/core_cpu.json"])
def test_the_reference_speed_is_the_working_installs(path):
    text = " ".join((ROOT / path).read_text().split())
    assert REFERENCE in text, path
    assert "6 to 8 frames/s" not in text, path
