"""One-second bins of sounder measurements: the unit of evidence of the estimators.

Consecutive sounder readings (30.5 per second) are strongly correlated; treating them as
independent makes any likelihood wildly over-confident. A bin keeps the median power of its
locked readings, the fraction that locked, the mean vehicle state, and the median power of the
readings that did not lock (on the real flights it still rises with the signal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Bin", "Binner", "bin_samples"]


@dataclass(frozen=True)
class Bin:
    """Evidence of one time bin (ENU metres, heights above the home point)."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    n: int
    n_locked: int
    power_db: float          # median of the locked readings (nan when none)
    quality_db: float        # mean quality of all readings
    power_unlocked_db: float = float("nan")   # median power of the readings that did not lock (nan when none)

    @property
    def locked_fraction(self) -> float:
        return self.n_locked / self.n if self.n else 0.0


def _make_bin(t, e, n, u, roll, pitch, yaw, p, q, lock_quality_db) -> Bin:
    locked = q >= lock_quality_db
    yaw_mean = float(np.degrees(np.arctan2(np.mean(np.sin(np.radians(yaw))),
                                           np.mean(np.cos(np.radians(yaw))))) % 360.0)
    return Bin(t_s=float(t[-1]), east_m=float(np.mean(e)), north_m=float(np.mean(n)),
               up_m=float(np.mean(u)), roll_deg=float(np.mean(roll)), pitch_deg=float(np.mean(pitch)),
               yaw_deg=yaw_mean, n=int(len(t)), n_locked=int(locked.sum()),
               power_db=float(np.median(p[locked])) if locked.any() else float("nan"),
               quality_db=float(np.mean(q)),
               power_unlocked_db=float(np.median(p[~locked])) if not locked.all() else float("nan"))


def bin_samples(t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db,
                *, bin_s: float = 1.0, lock_quality_db: float = 60.0) -> list[Bin]:
    """Cut a recorded series into bins of ``bin_s`` seconds (by ``floor(t / bin_s)``)."""
    t = np.asarray(t_s, dtype=np.float64)
    if len(t) == 0:
        return []
    arrays = [np.asarray(a, dtype=np.float64) for a in
              (east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db)]
    key = np.floor(t / bin_s).astype(np.int64)
    cuts = np.flatnonzero(np.diff(key)) + 1
    bounds = np.concatenate([[0], cuts, [len(t)]])
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        out.append(_make_bin(t[a:b], *(x[a:b] for x in arrays), lock_quality_db))
    return out


class Binner:
    """Streaming binner: feed readings one by one, get a :class:`Bin` when one closes."""

    def __init__(self, bin_s: float = 1.0, lock_quality_db: float = 60.0) -> None:
        self.bin_s = bin_s
        self.lock_quality_db = lock_quality_db
        self._key: int | None = None
        self._rows: list[tuple[float, ...]] = []

    def add(self, t_s: float, east_m: float, north_m: float, up_m: float, roll_deg: float,
            pitch_deg: float, yaw_deg: float, power_db: float, quality_db: float) -> Bin | None:
        """Add one reading; return the bin it closed, if any."""
        key = int(np.floor(t_s / self.bin_s))
        closed = None
        if self._key is not None and key != self._key:
            closed = self.flush()
        self._key = key
        self._rows.append((t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db))
        return closed

    def flush(self) -> Bin | None:
        """Close the current bin (if it has readings) and return it."""
        if not self._rows:
            return None
        cols = np.array(self._rows, dtype=np.float64).T
        self._rows = []
        self._key = None
        return _make_bin(*cols, self.lock_quality_db)
