"""The exception tree of ``sounder``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = ["SounderError", "ConfigError", "InputError"]


class SounderError(Exception):
    """Base class of every error raised by ``sounder``."""


class ConfigError(SounderError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(SounderError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""
