"""foxhunt's 3.4 GHz air-to-ground channel: geometry, propagation models, profiles, two fidelities.

Public names (``docs/architecture.md``): :func:`load_profile`, :func:`list_profiles`,
:class:`Profile`, :class:`Pose`, :class:`Link`, :class:`LinkState`, and the geodetic frame
:class:`channel.geometry.EnuFrame`.
"""

from __future__ import annotations

from .errors import ChannelError, ConfigError, InputError
from .geometry import EnuFrame, Pose, PoseTrack, interpolate_pose
from .link import Link, LinkState
from .profile import Profile, list_profiles, load_profile

__all__ = [
    "ChannelError",
    "ConfigError",
    "EnuFrame",
    "InputError",
    "Link",
    "LinkState",
    "Pose",
    "PoseTrack",
    "Profile",
    "interpolate_pose",
    "list_profiles",
    "load_profile",
]
