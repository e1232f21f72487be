"""The exception tree of ``search``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = ["SearchError", "ConfigError", "InputError"]


class SearchError(Exception):
    """Base class of every error raised by ``search``."""


class ConfigError(SearchError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(SearchError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""
