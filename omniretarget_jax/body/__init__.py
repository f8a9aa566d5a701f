"""Human body skeletons: SMPL-X joint names and kinematic tree."""

from omniretarget_jax.body.names import SMPLX_BODY_JOINTS, SMPLX_BODY_PARENTS

__all__ = ["SMPLX_BODY_JOINTS", "SMPLX_BODY_PARENTS"]
