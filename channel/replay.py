"""Simulate the sounder's measurements along a recorded trajectory (measurement fidelity)."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError
from .flights import Flight
from .link import Link
from .profile import Profile, load_profile

__all__ = ["replay_flight", "check_seed"]


def replay_flight(flight: Flight, profile: Profile | str, seed: int) -> dict[str, np.ndarray]:
    """One realisation of the channel along ``flight``'s trajectory, one period per row.

    Only the trajectory (times, positions, attitude, velocities) and the rover position are
    used; the flight's own measurements are ignored. Returns ``t_s, power_db, quality_db,
    locked, snr_db, signal_db, distance_m, elevation_deg, dropped``.
    """
    link = Link(load_profile(profile), flight.rover_pose, np.random.default_rng(check_seed(seed)))
    return link.measure_many(flight.track)


def check_seed(seed: int, name: str = "seed") -> int:
    """``seed`` as an ``int`` if it is a valid random-generator seed (an integer >= 0).

    Raises
    ------
    ConfigError
        It is negative or not an integer (numpy would raise a bare ``ValueError``/``TypeError``).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"{name} = {seed!r}: must be an integer >= 0")
    return int(seed)
