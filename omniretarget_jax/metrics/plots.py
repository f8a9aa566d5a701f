"""PNG plots of a quality report: per-frame penetration, foot height and speed with the
source's stance shaded, and joint angles against their limits.

matplotlib (the `plots` extra) draws them on its Agg canvas through Figure objects, without
pyplot's global state; each file is written under a temporary name and renamed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import write_atomic
from .contact import REFERENCE_RATE
from .report import QualityReport


def _figure(rows: int, columns: int, size: tuple[float, float]):
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise ImportError("PNG plots need matplotlib: pip install 'omniretarget-jax[plots]'") from None
    figure = Figure(figsize=size, layout="constrained")
    return figure, figure.subplots(rows, columns, squeeze=False)


def _save(figure, path: Path) -> Path:
    return write_atomic(path, lambda stream: figure.savefig(stream, format="png", dpi=100))


def _shade(axis, time: np.ndarray, flags: np.ndarray, color: str, label: str) -> None:
    """Shade the frames where flags (T,) is true."""
    axis.fill_between(time, 0, 1, where=flags, transform=axis.get_xaxis_transform(), color=color, alpha=0.2, step="mid", label=label)


def plot_penetration(report: QualityReport, path: Path) -> Path:
    """Terrain and self-penetration depth per frame (cm), with the tolerance."""
    figure, axes = _figure(1, 1, (9, 3.5))
    axis = axes[0, 0]
    time = np.arange(report.frames) / report.framerate
    axis.plot(time, 100 * np.asarray(report.per_frame["penetration_depth_m"]), label="terrain")
    axis.plot(time, 100 * np.asarray(report.per_frame["self_penetration_depth_m"]), label="self (non-adjacent bodies)")
    axis.axhline(100 * report.settings["penetration_tolerance"], color="k", linestyle="--", linewidth=0.8, label="tolerance")
    axis.set(xlabel="time (s)", ylabel="largest depth (cm)", title=f"{report.clip}: penetration")
    axis.legend(loc="upper right")
    return _save(figure, path)


def plot_feet(report: QualityReport, path: Path) -> Path:
    """Per foot: the lowest point of its collision geometry above the terrain (cm) and its
    horizontal sole speed (m/s), source stance shaded when the source is known."""
    figure, axes = _figure(2, 2, (11, 5.5))
    time = np.arange(report.frames) / report.framerate
    clearance = 100 * np.asarray(report.per_frame["foot_clearance_m"])
    speed = np.asarray(report.per_frame["foot_speed_m_s"])
    stance = report.per_frame.get("source_stance")
    slide = report.settings["slide_step"] * REFERENCE_RATE
    for foot, name in enumerate(report.settings["feet"]):
        top, bottom = axes[0, foot], axes[1, foot]
        top.plot(time, clearance[:, foot])
        top.axhline(0.0, color="k", linewidth=0.8)
        top.set(ylabel="lowest point above terrain (cm)", title=name)
        bottom.plot(time, speed[:, foot])
        bottom.axhline(slide, color="r", linestyle="--", linewidth=0.8, label=f"sliding above {slide:g} m/s")
        bottom.set(xlabel="time (s)", ylabel="horizontal speed (m/s)")
        if stance is not None:
            for axis in (top, bottom):
                _shade(axis, time, np.asarray(stance)[:, foot] > 0, "tab:green", "source stance")
        bottom.legend(loc="upper right")
    return _save(figure, path)


def plot_joints(report: QualityReport, joints: np.ndarray, lower: np.ndarray, upper: np.ndarray, names, path: Path) -> Path:
    """Every joint angle (T, D) over time with its limits (D,) as dashed lines."""
    count = joints.shape[1]
    columns = 6
    rows = -(-count // columns)
    figure, axes = _figure(rows, columns, (2.6 * columns, 1.8 * rows))
    time = np.arange(len(joints)) / report.framerate
    for j in range(rows * columns):
        axis = axes[j // columns, j % columns]
        if j >= count:
            axis.set_visible(False)
            continue
        axis.plot(time, joints[:, j], linewidth=1.0)
        for limit in (lower[j], upper[j]):
            if np.isfinite(limit):
                axis.axhline(limit, color="r", linestyle="--", linewidth=0.8)
        axis.set_title(names[j], fontsize=8)
        axis.tick_params(labelsize=7)
    figure.suptitle(f"{report.clip}: joint angles (rad) and limits")
    return _save(figure, path)


def write_plots(report: QualityReport, joints: np.ndarray, lower: np.ndarray, upper: np.ndarray, names, prefix: Path) -> list[Path]:
    """The three plots as <prefix>_penetration.png, <prefix>_feet.png, <prefix>_joints.png."""
    prefix = Path(prefix)
    return [
        plot_penetration(report, prefix.with_name(prefix.name + "_penetration.png")),
        plot_feet(report, prefix.with_name(prefix.name + "_feet.png")),
        plot_joints(report, np.asarray(joints), np.asarray(lower), np.asarray(upper), names, prefix.with_name(prefix.name + "_joints.png")),
    ]
