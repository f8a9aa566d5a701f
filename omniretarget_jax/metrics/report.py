"""The quality report of one clip, its JSON form, and the summary of many.

A QualityReport holds the clip's per-clip figures (FIGURES: name -> meaning, every length in
metres, angles in radians, times in seconds), its per-frame arrays, the evaluation settings and
the reasons it was rejected (none: accepted). Figures that need the source motion are None
when the clip was evaluated without it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

SCHEMA = "omniretarget-jax-quality/1"

# name -> (meaning, needs the source, worse when "high" or "low"); None for labels and counts
FIGURES = {
    "penetration_duration": ("fraction of frames with a robot collision geom deeper than the tolerance in the terrain", False, "high"),
    "penetration_max_depth_m": ("largest depth of the robot's collision geometry in the terrain", False, "high"),
    "penetration_worst_body": ("body of the largest terrain penetration", False, None),
    "self_penetration_duration": ("fraction of frames with two non-adjacent bodies deeper than the tolerance in each other", False, "high"),
    "self_penetration_max_depth_m": ("largest depth between collision geoms of non-adjacent bodies", False, "high"),
    "self_penetration_worst_pair": ("bodies of the largest self-penetration", False, None),
    "foot_sliding_duration": ("share of source foot-contact frames where the robot foot slides", True, "high"),
    "foot_sliding_max_speed_m_s": ("largest horizontal robot foot speed on source contact frames", True, "high"),
    "stance_frames_left": ("frames the source's left foot is in contact", True, None),
    "stance_frames_right": ("frames the source's right foot is in contact", True, None),
    "contact_preservation": ("share of source point-terrain contacts the robot keeps", True, "low"),
    "contact_frames": ("source point-frames within the contact distance of the terrain", True, None),
    "object_penetration_duration": ("fraction of frames with a robot collision geom deeper than the tolerance in the object", True, "high"),
    "object_penetration_max_depth_m": ("largest depth of the robot's collision geometry in the object", True, "high"),
    "object_penetration_worst_body": ("body of the largest object penetration", True, None),
    "object_contact_preservation": ("share of source hand-object contacts the robot keeps", True, "low"),
    "object_contact_frames": ("source hand-frames within the contact distance of the object", True, None),
    "object_relation_error_mean_m": ("mean offset error of the robot hands from the object, on source contact frames", True, "high"),
    "object_relation_error_max_m": ("largest offset error of a robot hand from the object, on source contact frames", True, "high"),
    "joint_limit_violations": ("joint-frames beyond a joint limit", False, "high"),
    "joint_limit_worst_violation_rad": ("largest joint-limit violation", False, "high"),
    "joint_limit_worst_joint": ("joint of the largest violation", False, None),
    "joint_limit_margin_min_rad": ("smallest distance of a joint to its limits", False, "low"),
    "joint_speed_peak_rad_s": ("largest joint speed", False, "high"),
    "joint_speed_peak_joint": ("joint of the largest speed", False, None),
    "joint_speed_peak_ratio": ("largest joint speed over its limit", False, "high"),
    "joint_speed_violations": ("joint-frames above the speed limit", False, "high"),
    "joint_acceleration_peak_rad_s2": ("largest joint acceleration", False, "high"),
    "joint_acceleration_peak_joint": ("joint of the largest acceleration", False, None),
    "joint_acceleration_peak_ratio": ("largest joint acceleration over its limit", False, "high"),
    "joint_acceleration_violations": ("joint-frames above the acceleration limit", False, "high"),
    "tracking_error_mean_m": ("mean distance of mapped robot points to their scaled source targets", True, "high"),
    "tracking_error_max_m": ("largest distance of a mapped robot point to its target", True, "high"),
    "tracking_error_per_point_m": ("mean tracking error of each mapped point, by source target", True, None),
    "laplacian_energy_mean": ("mean interaction-mesh (Laplacian) energy per frame", True, "high"),
    "laplacian_energy_max": ("largest interaction-mesh energy of a frame", True, "high"),
}


def _plain(value):
    """JSON-ready value: numpy scalars to Python, non-finite floats to None, arrays to lists."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.ndim else _plain(value.item())
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


@dataclass(frozen=True)
class QualityReport:
    """One clip's quality.

    clip: its name; frames T; framerate (frames/s); scale: source-to-robot scale (None without
    the source); figures: FIGURES name -> value; per_frame: name -> (T,) or (T, n) arrays;
    settings: how it was evaluated; rejected: reasons the clip fails its thresholds.
    """

    clip: str
    frames: int
    framerate: float
    scale: float | None
    figures: dict
    per_frame: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    rejected: tuple[str, ...] = ()

    @property
    def accepted(self) -> bool:
        return not self.rejected

    def to_dict(self, per_frame: bool = True) -> dict:
        """A JSON-ready dict; per_frame False leaves out the per-frame arrays (sidecars)."""
        out = {
            "schema": SCHEMA,
            "clip": self.clip,
            "frames": self.frames,
            "framerate": self.framerate,
            "scale": self.scale,
            "accepted": self.accepted,
            "rejected": list(self.rejected),
            "figures": self.figures,
            "settings": self.settings,
        }
        if per_frame:
            out["per_frame"] = self.per_frame
        return _plain(out)

    def to_json(self, per_frame: bool = True) -> str:
        return json.dumps(self.to_dict(per_frame), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: dict, where: str = "report") -> QualityReport:
        """A report from its to_dict() form; ValueError naming `where` and the missing key."""
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            raise ValueError(f"{where}: not a quality report (key 'schema' is not {SCHEMA!r})")
        for key in ("clip", "frames", "framerate", "figures"):
            if key not in data:
                raise ValueError(f"{where}: quality report lacks key {key!r}")
        per_frame = {k: np.asarray(v, dtype=float) for k, v in (data.get("per_frame") or {}).items()}
        return cls(
            clip=data["clip"],
            frames=int(data["frames"]),
            framerate=float(data["framerate"]),
            scale=data.get("scale"),
            figures=dict(data["figures"]),
            per_frame=per_frame,
            settings=dict(data.get("settings") or {}),
            rejected=tuple(data.get("rejected") or ()),
        )


def summarize(reports: list[QualityReport]) -> dict:
    """Dataset summary: clip counts, per figure (numeric ones of FIGURES) the mean and worst
    over the clips that have it, the worst clip and how many clips fail a threshold on it, and
    the rejected clips with their reasons."""
    figures = {}
    for name, (_, _, worse) in FIGURES.items():
        if worse is None:
            continue
        values = [(r.figures.get(name), r.clip) for r in reports]
        values = [(v, c) for v, c in values if v is not None]
        failing = sum(any(reason.startswith(name + " ") for reason in r.rejected) for r in reports)
        if not values:
            figures[name] = {"clips": 0, "mean": None, "worst": None, "worst_clip": None, "failing": failing}
            continue
        pick = max if worse == "high" else min
        worst, worst_clip = pick(values, key=lambda vc: vc[0])
        figures[name] = {
            "clips": len(values),
            "mean": float(np.mean([v for v, _ in values])),
            "worst": worst,
            "worst_clip": worst_clip,
            "failing": failing,
        }
    rejected = [{"clip": r.clip, "reasons": list(r.rejected)} for r in reports if r.rejected]
    return _plain({
        "schema": SCHEMA,
        "clips": len(reports),
        "accepted": len(reports) - len(rejected),
        "rejected_count": len(rejected),
        "figures": figures,
        "rejected": rejected,
    })


def summary_table(summary: dict) -> str:
    """The summary as a Markdown table (figure, clips, mean, worst, worst clip, failing) of the
    figures some clip has, a line naming those no clip has (object_* without an object), and the
    list of rejected clips."""
    def number(v):
        return "-" if v is None else (f"{v:d}" if isinstance(v, int) else f"{v:.4g}")

    lines = [
        f"{summary['clips']} clips: {summary['accepted']} accepted, {summary['rejected_count']} rejected",
        "",
        "| figure | clips | mean | worst | worst clip | failing |",
        "| --- | ---: | ---: | ---: | --- | ---: |",
    ]
    for name, row in summary["figures"].items():
        if row["clips"]:
            lines.append(
                f"| {name} | {row['clips']} | {number(row['mean'])} | {number(row['worst'])} | "
                f"{row['worst_clip'] or '-'} | {row['failing']} |"
            )
    absent = [name for name, row in summary["figures"].items() if not row["clips"]]
    if absent:
        lines += ["", f"No clip has: {', '.join(absent)}"]
    if summary["rejected"]:
        lines += ["", "Rejected clips:"]
        lines += [f"- {r['clip']}: {'; '.join(r['reasons'])}" for r in summary["rejected"]]
    return "\n".join(lines) + "\n"
