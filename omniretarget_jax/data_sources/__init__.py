"""Source adapters: each module registers one format with the registry."""

from .base import DataSource
from .registry import create_data_source, register, registered_sources
from . import smplx  # noqa: F401  registers "smplx"
from . import joint_positions  # noqa: F401  registers "joint_positions"
from . import bvh  # noqa: F401  registers "bvh"
from . import omomo  # noqa: F401  registers "omomo"
from . import asf  # noqa: F401  registers "asf"

__all__ = ["DataSource", "create_data_source", "register", "registered_sources"]
