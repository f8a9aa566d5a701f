"""omniretarget-jax: interaction-preserving humanoid motion retargeting in JAX."""

from .demo import carry_box, demo_motion
from .metrics import Evaluator, QualityReport, evaluate, evaluator_from_profile
from .motion import MotionData
from .retargeter import OmniRetargeter, RetargetResult, from_profile
from .robot.make_profile import make_profile, write_profile
from .robot.profile import RobotProfile, load_robot_config, with_retargeting
from .scene.objects import ObjectTrack
from .settings import FootStabilization, PreparationSettings, RetargetingSettings, SceneSettings, SolveSettings
from .solve.programs import enable_compilation_cache

__all__ = [
    "Evaluator",
    "MotionData",
    "FootStabilization",
    "ObjectTrack",
    "OmniRetargeter",
    "PreparationSettings",
    "QualityReport",
    "RetargetResult",
    "RetargetingSettings",
    "RobotProfile",
    "SceneSettings",
    "SolveSettings",
    "carry_box",
    "demo_motion",
    "enable_compilation_cache",
    "evaluate",
    "evaluator_from_profile",
    "from_profile",
    "load_robot_config",
    "make_profile",
    "with_retargeting",
    "write_profile",
]
