"""The exception tree of ``vusrp``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = ["VusrpError", "ConfigError", "InputError"]


class VusrpError(Exception):
    """Base class of every error raised by ``vusrp``."""


class ConfigError(VusrpError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(VusrpError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""
