"""The exception tree of ``search``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = ["SearchError", "ConfigError", "InputError", "SafetyViolation", "VirtualTimeError", "StrategyError"]


class SearchError(Exception):
    """Base class of every error raised by ``search``."""


class ConfigError(SearchError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(SearchError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""


class SafetyViolation(SearchError):
    """The safety checker rejected a vehicle command (leaves the UAV area, too fast, bad altitude).

    Raised inside the strategy from the rejected ``await drone.<command>(...)``; the command is not
    executed and the mission's violation count goes up (a mission with one is flagged). A strategy
    may catch it and carry on.
    """


class VirtualTimeError(SearchError):
    """A strategy awaited something other than the drone's or the mission's awaitables, or
    stopped advancing virtual time (an endless loop of commands that complete at once)."""


class StrategyError(SearchError):
    """A strategy could not be found, loaded or constructed (names the strategy)."""
