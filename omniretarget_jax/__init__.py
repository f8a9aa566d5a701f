"""omniretarget-jax: interaction-preserving humanoid motion retargeting in JAX.

The names below are imported on first use (PEP 562), so that `import omniretarget_jax.cli`
or a worker process's imports load only the modules they need: JAX, for one, only where a
module that uses it is imported.
"""

from __future__ import annotations

import importlib

# public name -> the module (relative to this package) that defines it
_EXPORTS = {
    "Evaluator": ".metrics",
    "QualityReport": ".metrics",
    "evaluate": ".metrics",
    "evaluator_from_profile": ".metrics",
    "MotionData": ".motion",
    "ObjectTrack": ".scene.objects",
    "OmniRetargeter": ".retargeter",
    "RetargetResult": ".result",
    "from_profile": ".retargeter",
    "RobotProfile": ".robot.profile",
    "load_robot_config": ".robot.profile",
    "with_retargeting": ".robot.profile",
    "make_profile": ".robot.make_profile",
    "write_profile": ".robot.make_profile",
    "FootStabilization": ".settings",
    "PreparationSettings": ".settings",
    "RetargetingSettings": ".settings",
    "SceneSettings": ".settings",
    "SolveSettings": ".settings",
    "carry_box": ".demo",
    "demo_motion": ".demo",
    "enable_compilation_cache": ".solve.programs",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """The public name `name`, imported from its module on first use."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
