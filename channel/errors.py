"""The exception tree of ``channel``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = ["ChannelError", "ConfigError", "InputError"]


class ChannelError(Exception):
    """Base class of every error raised by ``channel``."""


class ConfigError(ChannelError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(ChannelError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""
