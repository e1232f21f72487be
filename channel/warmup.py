"""Compile, or load from numba's cache, the kernels a link runs before a stream needs them.

A link's IQ kernels compile at its first block: with an empty numba cache the first
``Link.apply_iq`` took 25.6 s here, and loading them from the cache 0.49 s. The emulator's
realtime clock would hear either as a stall (its transmitters' samples fall behind and are
dropped), so it warms them up before it opens its endpoints.
"""

from __future__ import annotations

import time

import numpy as np

from sounder.config import SounderConfig

from .geometry import Pose
from .link import Link

__all__ = ["warm_up", "WARM_UP_SAMPLES"]

WARM_UP_SAMPLES = 4096  # one block's worth: the kernels' types do not depend on its length


def warm_up(profile, *, sounder: SounderConfig = SounderConfig(), geometry_step_s: float = 0.0) -> float:
    """Run one block through a throwaway link of *profile*; return the seconds it took.

    The link has its own generator (seed 0) and is dropped afterwards: the links a program
    then builds draw and apply exactly what they would have.

    Parameters
    ----------
    profile : Profile
        The profile the real links will use (its effects choose the kernels' paths).
    sounder : SounderConfig
        The waveform (its sample rate sets the block's duration).
    geometry_step_s : float
        As for :class:`~channel.Link`.
    """
    start = time.perf_counter()
    link = Link(profile, Pose(0.0, 0.0, 0.0, 1.5), np.random.default_rng(0), sounder=sounder,
                geometry_step_s=geometry_step_s)
    x = np.zeros(WARM_UP_SAMPLES, np.complex64)
    seconds = WARM_UP_SAMPLES / sounder.sample_rate_hz
    link.apply_iq(x, Pose(0.0, 30.0, 20.0, 40.0), Pose(seconds, 30.5, 20.0, 40.0))
    return time.perf_counter() - start
