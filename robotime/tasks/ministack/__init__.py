"""The embedded ministack task."""

from robotime.tasks.ministack.env import MiniStackEnv

__all__ = ["MiniStackEnv"]
