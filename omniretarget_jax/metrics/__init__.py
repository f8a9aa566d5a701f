"""Quality metrics of retargeted clips (those of the OmniRetarget evaluation, Yang et al., arXiv 2509.26633, and more): pure functions
over arrays, one module per metric, and evaluate() to compute them all for a RetargetResult."""

from .contact import ContactPreservation, FootSliding, contact_preservation, foot_sliding
from .evaluate import EvalSettings, Evaluator, evaluate, evaluator_from_profile
from .geometry import CollisionSurface, body_terrain_distance, collision_surface
from .joints import JointLimits, JointRates, joint_limits, joint_rates
from .penetration import Penetration, penetration
from .report import FIGURES, QualityReport, summarize, summary_table
from .self_collision import SelfCollisionModel, self_collision_model, self_contact_distance
from ..settings import QualityThresholds
from .tracking import Tracking, interaction_energy, tracking_error

__all__ = [
    "CollisionSurface",
    "ContactPreservation",
    "EvalSettings",
    "Evaluator",
    "FIGURES",
    "FootSliding",
    "JointLimits",
    "JointRates",
    "Penetration",
    "QualityReport",
    "QualityThresholds",
    "SelfCollisionModel",
    "Tracking",
    "body_terrain_distance",
    "collision_surface",
    "contact_preservation",
    "evaluate",
    "evaluator_from_profile",
    "foot_sliding",
    "interaction_energy",
    "joint_limits",
    "joint_rates",
    "penetration",
    "self_collision_model",
    "self_contact_distance",
    "summarize",
    "summary_table",
    "tracking_error",
]
