"""docs/ADDING_SOURCE_ADAPTERS.md: its worked example (the ```python example block) runs and
gives a working adapter."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from omniretarget_jax.data_sources import create_data_source, registered_sources, registry
from omniretarget_jax.motion import MotionData

DOC = Path(__file__).resolve().parents[1] / "docs" / "ADDING_SOURCE_ADAPTERS.md"


def example_blocks(text: str) -> list[str]:
    """The code of the ```python example blocks of a markdown text."""
    return re.findall(r"^```python example[^\n]*\n(.*?)^```", text, flags=re.M | re.S)


@pytest.fixture
def documented_adapter():
    """Run the documented example; the registry is restored afterwards (the sweep in
    test_registry.py must not see the example's adapter)."""
    saved = dict(registry._ADAPTERS)
    blocks = example_blocks(DOC.read_text())
    assert blocks, f"{DOC} has no ```python example block"
    namespace: dict = {"__name__": "adding_adapters_example"}
    for code in blocks:
        exec(compile(code, str(DOC), "exec"), namespace)
    yield namespace
    registry._ADAPTERS.clear()
    registry._ADAPTERS.update(saved)


def test_the_worked_example_registers_and_loads(documented_adapter, tmp_path):
    assert "csv_positions" in registered_sources()
    path = tmp_path / "walk.csv"
    rows = ["Hips_x,Hips_y,Hips_z,Head_x,Head_y,Head_z"]
    rows += [f"{0.1 * t},0,95,{0.1 * t},2,165" for t in range(5)]
    path.write_text("\n".join(rows) + "\n")
    motion = create_data_source("csv_positions", path, {"framerate": 60, "units": "cm"}).load()
    assert isinstance(motion, MotionData)
    assert motion.target_names == ("Hips", "Head") and motion.framerate == 60.0
    assert motion.positions.shape == (5, 2, 3)
    np.testing.assert_allclose(motion.positions[3], [[0.003, 0.0, 0.95], [0.003, 0.02, 1.65]])
    assert isinstance(create_data_source("csv_positions", path), documented_adapter["CsvPositionSource"])


def test_the_worked_example_reports_bad_input(documented_adapter, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("Hips_x,Hips_y,Hips_z\n1,2,3\n1,2\n")
    with pytest.raises(ValueError, match=r"bad.csv, line 3: 2 values for 3 columns"):
        create_data_source("csv_positions", path).load()
    path.write_text("Hips_x,Hips_y,Hips_z\n1,2,3\n")
    with pytest.raises(ValueError, match="at least 2 frames"):
        create_data_source("csv_positions", path).load()
    with pytest.raises(ValueError, match="unknown options"):
        create_data_source("csv_positions", path, {"fps": 30})


def test_the_example_is_gone_after_the_fixture():
    assert "csv_positions" not in registered_sources()
