"""One-second bins of sounder measurements: the unit of evidence of the estimators.

Consecutive sounder readings (30.5 per second) are strongly correlated; treating them as
independent makes any likelihood wildly over-confident. A bin keeps the median power of its
locked readings, the fraction that locked, the mean vehicle state, and the median power of the
readings that did not lock (on the real flights it still rises with the signal).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from search.errors import ConfigError, InputError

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


def _positive_finite(value) -> bool:
    """Whether *value* is a real number > 0 and finite (a bool or a string is not)."""
    if isinstance(value, (bool, str, bytes)):
        return False
    try:
        number = float(value)
    except (TypeError, ValueError):
        return False
    return number > 0 and np.isfinite(number)


def _make_bin(t, e, n, u, roll, pitch, yaw, p, q, lock_quality_db) -> Bin:
    locked = q >= lock_quality_db
    p_locked = p[locked]
    if np.isnan(p_locked).any():   # a NaN reading must not make the bin's power NaN (scored as unlocked)
        p_locked = p_locked[np.isfinite(p_locked)]
    yaw_mean = float(np.degrees(np.arctan2(np.mean(np.sin(np.radians(yaw))),
                                           np.mean(np.cos(np.radians(yaw))))) % 360.0)
    return Bin(t_s=float(t[-1]), east_m=float(np.mean(e)), north_m=float(np.mean(n)),
               up_m=float(np.mean(u)), roll_deg=float(np.mean(roll)), pitch_deg=float(np.mean(pitch)),
               yaw_deg=yaw_mean, n=int(len(t)), n_locked=int(locked.sum()),
               power_db=float(np.median(p_locked)) if len(p_locked) else float("nan"),
               quality_db=float(np.mean(q)),
               power_unlocked_db=float(np.median(p[~locked])) if not locked.all() else float("nan"))


def bin_samples(t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db,
                *, bin_s: float = 1.0, lock_quality_db: float = 60.0) -> list[Bin]:
    """Cut a recorded series into bins of ``bin_s`` seconds (by ``floor(t / bin_s)``)."""
    t = np.asarray(t_s, dtype=np.float64)
    if len(t) == 0:
        return []
    back = np.flatnonzero(~(np.diff(t) >= 0))   # also catches NaN times
    if len(back) or not np.isfinite(t[0]):
        i = int(back[0]) + 1 if len(back) else 0
        raise InputError(f"bin_samples: t_s must be finite and non-decreasing; reading {i} (t = {float(t[i])!r}) "
                         f"goes back from reading {max(i - 1, 0)} (t = {float(t[max(i - 1, 0)])!r})")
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
    """Streaming binner: feed readings one by one, get a :class:`Bin` when one closes.

    Parameters
    ----------
    bin_s : float
        Bin length (s); bins are keyed by ``floor(t / bin_s)`` as in :func:`bin_samples`.
    lock_quality_db : float
        Quality at or above which a reading counts as locked.
    period_s : float, "auto" or None
        The reading spacing. ``None`` (default): a bin closes when the first reading of a later
        bin arrives, i.e. one reading late. With a spacing a bin closes *with its last reading*:
        once the next reading, ``period_s`` later, would fall in a later bin. So a bin ending at a
        deadline is available before the deadline, as in the batch replay (which uses every bin
        whose last reading is at or before it). ``"auto"`` uses the smallest positive spacing seen
        so far that is at least half the median spacing (no early close before the second
        reading; a near-duplicate time stamp does not collapse it; dropped readings only make the
        real spacing longer, so they never split a bin).

    Notes
    -----
    On readings at least ``period_s`` apart the bins equal :func:`bin_samples`'s for every
    ``period_s`` setting. A reading that arrives closer than ``period_s`` after a bin closed early,
    in that same bin, starts a new bin with the same key (nothing is dropped).
    """

    def __init__(self, bin_s: float = 1.0, lock_quality_db: float = 60.0, *,
                 period_s: float | str | None = None) -> None:
        if period_s is not None and period_s != "auto" and not _positive_finite(period_s):
            raise ConfigError(f"Binner: period_s={period_s!r} must be None, 'auto' or a positive finite number")
        self.bin_s = bin_s
        self.lock_quality_db = lock_quality_db
        self.period_s = period_s
        self._spacing: float | None = None if period_s in (None, "auto") else float(period_s)
        self._last_t: float | None = None
        self._gaps: list[float] = []   # positive gaps seen, sorted ("auto")
        self._key: int | None = None
        self._rows: list[tuple[float, ...]] = []

    def _key_of(self, t_s: float) -> int:
        return int(np.floor(t_s / self.bin_s))

    def _observe(self, t_s: float) -> None:
        """Learn the spacing (``period_s="auto"``): the smallest positive gap that is at least half
        the median gap so far. A near-duplicate time stamp (gaps of a few ms occur in real logs)
        would otherwise collapse the spacing and stop the early close; on regular readings this is
        the smallest gap, as before."""
        if self.period_s == "auto" and self._last_t is not None:
            dt = t_s - self._last_t
            if dt > 0:
                gaps = self._gaps
                bisect.insort(gaps, dt)
                med = gaps[len(gaps) // 2]
                self._spacing = gaps[bisect.bisect_left(gaps, 0.5 * med)]
        self._last_t = t_s

    def _push(self, row: tuple[float, ...], early: bool) -> list[Bin]:
        t_s = row[0]
        key = self._key_of(t_s)
        closed = []
        if self._key is not None and key != self._key:
            closed.append(self.flush())
        self._observe(t_s)
        self._key = key
        self._rows.append(row)
        # the next reading (one spacing later) would open a later bin: this one is complete
        if early and self._spacing is not None and self._key_of(t_s + self._spacing) != key:
            closed.append(self.flush())
        return [b for b in closed if b is not None]

    def push(self, t_s: float, east_m: float, north_m: float, up_m: float, roll_deg: float,
             pitch_deg: float, yaw_deg: float, power_db: float, quality_db: float) -> list[Bin]:
        """Add one reading; return every bin it closed, oldest first (with ``period_s`` a reading
        after a gap can close the previous bin and its own)."""
        row = (t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db)
        return self._push(row, early=True)

    def add(self, t_s: float, east_m: float, north_m: float, up_m: float, roll_deg: float,
            pitch_deg: float, yaw_deg: float, power_db: float, quality_db: float) -> Bin | None:
        """Add one reading; return the bin it closed, if any.

        Closes at most one bin: where :meth:`push` would close two, the reading's own bin is
        left open (it closes with the next reading, nothing is lost).
        """
        row = (t_s, east_m, north_m, up_m, roll_deg, pitch_deg, yaw_deg, power_db, quality_db)
        early = self._key is None or self._key_of(t_s) == self._key
        closed = self._push(row, early=early)
        return closed[-1] if closed else None

    def flush(self) -> Bin | None:
        """Close the current bin (if it has readings) and return it."""
        if not self._rows:
            return None
        cols = np.array(self._rows, dtype=np.float64).T
        self._rows = []
        self._key = None
        return _make_bin(*cols, self.lock_quality_db)
