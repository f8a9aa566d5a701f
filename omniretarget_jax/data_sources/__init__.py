"""Source adapters: each module registers one format with the registry."""

from .base import DataSource
from .registry import create_data_source, register, registered_sources

__all__ = ["DataSource", "create_data_source", "register", "registered_sources"]
