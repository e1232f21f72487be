"""Simulate the sounder's measurements along a recorded trajectory (measurement fidelity)."""

from __future__ import annotations

import numpy as np

from .flights import Flight
from .link import Link
from .profile import Profile, load_profile

__all__ = ["replay_flight"]


def replay_flight(flight: Flight, profile: Profile | str, seed: int) -> dict[str, np.ndarray]:
    """One realisation of the channel along ``flight``'s trajectory, one period per row.

    Only the trajectory (times, positions, attitude, velocities) and the rover position are
    used; the flight's own measurements are ignored. Returns ``t_s, power_db, quality_db,
    locked, snr_db, signal_db, distance_m, elevation_deg, dropped``.
    """
    link = Link(load_profile(profile), flight.rover_pose, np.random.default_rng(seed))
    return link.measure_many(flight.track)
