"""What turns one clip's row of device quality figures (metrics.device.batch_figures) into its
QualityReport, without JAX: the converter's workers write the sidecars with it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .report import FIGURES, QualityReport


@dataclass(frozen=True)
class QualityLabels:
    """What report() needs besides a clip's figures (picklable, for the converter's workers):
    the names behind the figures' indices, which joint limits are set, the thresholds and
    the report's settings."""

    body_names: tuple[str, ...]  # of the bodies with terrain points, in column order
    sphere_body_names: tuple[str, ...]  # of each sphere
    joint_names: tuple[str, ...]
    target_names: tuple[str, ...]
    speed_limited: bool
    acceleration_limited: bool
    thresholds: object  # QualityThresholds
    settings: dict

    def _pair_name(self, flat: int) -> str | None:
        """"body / body" of the sphere pair at flat index i S + j, None for -1."""
        if flat < 0:
            return None
        i, j = divmod(flat, len(self.sphere_body_names))
        return f"{self.sphere_body_names[i]} / {self.sphere_body_names[j]}"

    def report(self, row: dict, clip: str, framerate: float, scale: float | None) -> QualityReport:
        """The QualityReport of one clip's row of figures (numpy, no batch axis)."""
        value = lambda name: float(row[name])  # noqa: E731
        count = lambda name: int(row[name])  # noqa: E731
        figures: dict = {name: None for name in FIGURES}
        pair = int(row["self_penetration_worst_pair_index"])
        worst_joint = int(row["joint_limit_worst_joint_index"])
        contacts = count("contact_frames")
        figures.update(
            penetration_duration=value("penetration_duration"),
            penetration_max_depth_m=value("penetration_max_depth_m"),
            penetration_worst_body=self.body_names[int(row["penetration_worst_body_index"])],
            self_penetration_duration=value("self_penetration_duration"),
            self_penetration_max_depth_m=value("self_penetration_max_depth_m"),
            self_penetration_worst_pair=self._pair_name(pair),
            foot_sliding_duration=value("foot_sliding_duration"),
            foot_sliding_max_speed_m_s=value("foot_sliding_max_speed_m_s"),
            stance_frames_left=count("stance_frames_left"),
            stance_frames_right=count("stance_frames_right"),
            contact_preservation=count("contact_preserved") / contacts if contacts else None,
            contact_frames=contacts,
            joint_limit_violations=count("joint_limit_violations"),
            joint_limit_worst_violation_rad=value("joint_limit_worst_violation_rad"),
            joint_limit_worst_joint=self.joint_names[worst_joint] if worst_joint >= 0 else None,
            joint_limit_margin_min_rad=value("joint_limit_margin_min_rad"),
            joint_speed_peak_rad_s=value("joint_speed_peak"),
            joint_speed_peak_joint=self.joint_names[int(row["joint_speed_peak_index"])],
            joint_speed_peak_ratio=value("joint_speed_peak_ratio") if self.speed_limited else None,
            joint_speed_violations=count("joint_speed_violations"),
            joint_acceleration_peak_rad_s2=value("joint_acceleration_peak"),
            joint_acceleration_peak_joint=self.joint_names[int(row["joint_acceleration_peak_index"])],
            joint_acceleration_peak_ratio=value("joint_acceleration_peak_ratio") if self.acceleration_limited else None,
            joint_acceleration_violations=count("joint_acceleration_violations"),
            tracking_error_mean_m=value("tracking_error_mean_m"),
            tracking_error_max_m=value("tracking_error_max_m"),
            tracking_error_per_point_m=dict(zip(self.target_names, np.asarray(row["tracking_error_per_point_m"], float).tolist())),
            laplacian_energy_mean=value("laplacian_energy_mean"),
            laplacian_energy_max=value("laplacian_energy_max"),
        )
        return QualityReport(
            clip=clip,
            frames=count("frames"),
            framerate=float(framerate),
            scale=scale,
            figures=figures,
            settings=self.settings,
            rejected=tuple(self.thresholds.reasons(figures)),
        )


def covers(prepared) -> bool:
    """Whether the device figures make a prepared clip's whole report: it has no object."""
    return not prepared.motion.has_object
