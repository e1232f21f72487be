"""The exception tree of ``vusrp``: every error this package raises derives from one base."""

from __future__ import annotations

__all__ = [
    "VusrpError",
    "ConfigError",
    "InputError",
    "FrameError",
    "DeviceNotFound",
    "SecurityError",
    "StreamTimeout",
    "UHDCompatError",
]


class VusrpError(Exception):
    """Base class of every error raised by ``vusrp``."""


class ConfigError(VusrpError, ValueError):
    """A parameter or configuration value is out of range or malformed (names the field)."""


class InputError(VusrpError, ValueError):
    """Input data (a file, a frame, a sample buffer) is malformed (names what and where)."""


class FrameError(InputError):
    """A wire frame is malformed: bad magic, unknown version, wrong sizes (names the field)."""


class SecurityError(ConfigError):
    """A request that would weaken security (a wildcard bind, a missing key) was refused."""


class DeviceNotFound(VusrpError, LookupError):
    """No device matches the device arguments (UHD raises ``LookupError`` for this)."""


class StreamTimeout(VusrpError, TimeoutError):
    """A blocking stream operation gave up after its timeout."""


class UHDCompatError(VusrpError, RuntimeError):
    """The installed ``uhd`` module cannot stream here (e.g. built against another NumPy ABI)."""
