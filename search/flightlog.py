"""The recorded flight every reader returns (:class:`FlightLog`, with its :class:`VehicleTrack`),
and the JSON sidecar that gives the true rover position.

Times are seconds since the first row, so a deadline of 180 s means "180 s after the log
starts". The readers are in :mod:`search.flightlogs` (the shared CSV and the dispatch),
:mod:`search.flightlogs_mat` (MPACT-Lab AFAR ``.mat``) and :mod:`search.flightlogs_aerpaw`
(AERPAW's power, quality and vehicle logs).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from search.errors import InputError

__all__ = ["FlightLog", "VehicleTrack", "read_sidecar"]

_COLUMNS = ("t_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg",
            "power_db", "quality_db")
_POSE = ("lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg")

#: One sounder measurement: a 4095-chip m-sequence at 125 kchip/s (32.76 ms).
_SOUNDER_PERIOD_S = 4095 / 125e3

#: A ``.mat`` track whose median point lies farther than this from the field's home is refused,
#: and so is a sidecar rover this far from the flight's median point.
_NEAR_HOME_M = 5000.0


@dataclass(frozen=True)
class VehicleTrack:
    """The vehicle positions that AERPAW rows take their poses from, kept for causal replays.

    Times are seconds since the flight's first row (a point may precede it). Points are in time
    order and are known (logged) in that order, so the points known by any time form a prefix.

    Attributes
    ----------
    t_s : ndarray
        When the vehicle was at the point.
    known_s : ndarray
        When the point was logged: a hover's start takes its position from the line that ends
        the hover, so it is known only then.
    logged : ndarray of bool
        The point is a log line's own position (not a hover start); the spacing of these points
        sets how far past the ends of the track a row may take the end position.
    lat_deg, lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg : ndarray
        The vehicle state at the points.
    """

    t_s: np.ndarray
    known_s: np.ndarray
    logged: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    yaw_deg: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    def upto(self, t_s: float) -> "VehicleTrack":
        """The points logged at or before *t_s*."""
        keep = self.known_s <= t_s
        return VehicleTrack(**{k: getattr(self, k)[keep] for k in self.__dataclass_fields__})

    @property
    def tolerance_s(self) -> float:
        """Median spacing of the logged points (nan with fewer than two)."""
        t = self.t_s[self.logged]
        return float(np.median(np.diff(t))) if len(t) > 1 else math.nan

    def poses(self, t_s: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Interpolate the track at times *t_s*.

        Returns
        -------
        ok : ndarray of bool
            The rows that have a pose: within one :attr:`tolerance_s` of the track's ends (the
            end position is held there); none with fewer than two logged points.
        pose : dict
            ``lat_deg`` ... ``yaw_deg`` at every time (linear, yaw on the circle; clamped at the ends).
        """
        t = np.asarray(t_s, dtype=np.float64)
        tol = self.tolerance_s
        if not math.isfinite(tol):
            return np.zeros(len(t), bool), {k: np.zeros(len(t)) for k in _POSE}
        ok = (t >= self.t_s[0] - tol) & (t <= self.t_s[-1] + tol)
        pose = {k: np.interp(t, self.t_s, getattr(self, k)) for k in ("lat_deg", "lon_deg", "alt_m",
                                                                       "roll_deg", "pitch_deg")}
        rad = np.radians(self.yaw_deg)
        pose["yaw_deg"] = np.degrees(np.arctan2(np.interp(t, self.t_s, np.sin(rad)),
                                                np.interp(t, self.t_s, np.cos(rad)))) % 360.0
        return ok, pose


@dataclass
class FlightLog:
    """One recorded flight: arrays of equal length, one entry per sounder measurement.

    Attributes
    ----------
    name : str
        File stem, used in reports.
    t_s : ndarray
        Seconds since the first row (non-decreasing).
    lat_deg, lon_deg, alt_m : ndarray
        UAV position (WGS84) and altitude above the take-off point.
    roll_deg, pitch_deg, yaw_deg : ndarray
        UAV attitude (yaw 0 = north, clockwise); zeros when the log has none.
    power_db, quality_db : ndarray
        Sounder power and quality.
    rover_lat_deg, rover_lon_deg : float or None
        The true rover position when a sidecar gives it.
    meta : dict
        The sidecar's other fields.
    known_s : ndarray or None
        When each row was complete (AERPAW: the later of its power and quality lines); None: at
        ``t_s``.
    track : VehicleTrack or None
        AERPAW: the vehicle positions the poses come from; :meth:`until` re-interpolates the
        poses from the points logged by then. None: the poses are the file's own.
    notes : list of str
        What the reader did that the user should know (rows dropped, time zone assumed).
    """

    name: str
    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    roll_deg: np.ndarray
    pitch_deg: np.ndarray
    yaw_deg: np.ndarray
    power_db: np.ndarray
    quality_db: np.ndarray
    rover_lat_deg: float | None = None
    rover_lon_deg: float | None = None
    meta: dict = field(default_factory=dict)
    known_s: np.ndarray | None = None
    track: VehicleTrack | None = None
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.t_s)
        for name in _COLUMNS:
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise InputError(f"flight {self.name!r}: column {name} has shape {arr.shape}, expected ({n},)")
            setattr(self, name, arr)
        if self.known_s is not None:
            self.known_s = np.asarray(self.known_s, dtype=np.float64)
            if self.known_s.shape != (n,):
                raise InputError(f"flight {self.name!r}: known_s has shape {self.known_s.shape}, expected ({n},)")
        if n and np.any(np.diff(self.t_s) < 0):
            raise InputError(f"flight {self.name!r}: t_s is not non-decreasing")

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def has_truth(self) -> bool:
        """True when the true rover position is known."""
        return self.rover_lat_deg is not None and self.rover_lon_deg is not None

    def until(self, t_s: float) -> "FlightLog":
        """What was recorded by *t_s* (causal replay): the same as reading the files cut there.

        Rows with ``t_s <= t_s`` that were complete by then; with a :attr:`track`, their poses
        are interpolated from the vehicle positions logged by then only (the last known
        position is held, for at most one track spacing; rows past that have no pose yet). Exact
        for the CSV and ``.mat`` formats and for AERPAW logs paired by od offset; AERPAW logs
        paired by nearest stamp may differ in the last row before *t_s*.
        """
        k = int(np.searchsorted(self.t_s, t_s, side="right"))
        cols = {c: getattr(self, c)[:k] for c in _COLUMNS}
        keep = np.ones(k, bool) if self.known_s is None else self.known_s[:k] <= t_s
        track = None
        if self.track is not None:
            track = self.track.upto(t_s)
            ok, pose = track.poses(cols["t_s"])
            keep &= ok
            cols.update(pose)
        cols = {c: v[keep] for c, v in cols.items()}
        known = None if self.known_s is None else self.known_s[:k][keep]
        return FlightLog(name=self.name, rover_lat_deg=self.rover_lat_deg, rover_lon_deg=self.rover_lon_deg,
                         meta=dict(self.meta), known_s=known, track=track, notes=list(self.notes), **cols)


def read_sidecar(path: str | Path) -> dict:
    """Read the JSON sidecar beside a flight file (``F.json`` for ``F.csv``); ``{}`` if absent."""
    side = Path(path).with_suffix(".json")
    if not side.exists():
        return {}
    try:
        meta = json.loads(side.read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{side}: cannot read the sidecar ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{side}: not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise InputError(f"{side}: expected a JSON object")
    return meta


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance (m)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dl = math.radians(lon2 - lon1)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * 6371008.8 * math.asin(min(1.0, math.sqrt(a)))


def _with_truth(log: FlightLog, meta: dict, path: Path) -> FlightLog:
    """Attach the sidecar's rover position (checked) and its other fields to *log*.

    Raises
    ------
    InputError
        Only one of ``rover_lat_deg``/``rover_lon_deg`` is given, one is not a finite JSON number
        in range, or the rover lies more than 5 km from the flight's median point (lat/lon
        swapped, another site); the message names the ``.json`` and the key.
    """
    side = Path(path).with_suffix(".json")
    keys = (("rover_lat_deg", 90.0), ("rover_lon_deg", 180.0))
    given = [k for k, _ in keys if meta.get(k) is not None]
    if len(given) == 1:
        other = "rover_lon_deg" if given[0] == "rover_lat_deg" else "rover_lat_deg"
        raise InputError(f"{side}: {given[0]} is given without {other}: give both or neither")
    if given:
        vals = []
        for k, lim in keys:
            v = meta[k]
            try:
                x = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
            except OverflowError:  # a JSON integer too large for a float
                x = math.inf
            if x is None or not math.isfinite(x) or abs(x) > lim:
                raise InputError(f"{side}: {k} = {v!r}: must be a JSON number, finite, in [{-lim:g}, {lim:g}]")
            vals.append(x)
        lat, lon = vals
        if len(log):
            mlat, mlon = float(np.median(log.lat_deg)), float(np.median(log.lon_deg))
            d = _distance_m(lat, lon, mlat, mlon)
            if d > _NEAR_HOME_M:
                raise InputError(f"{side}: rover_lat_deg/rover_lon_deg ({lat:.6f}, {lon:.6f}) lie {d / 1000:.1f} km "
                                 f"from the flight's median position ({mlat:.6f}, {mlon:.6f}), more than "
                                 f"{_NEAR_HOME_M / 1000:.0f} km (latitude and longitude swapped?)")
        log.rover_lat_deg, log.rover_lon_deg = lat, lon
    log.meta = {k: v for k, v in meta.items() if k not in ("rover_lat_deg", "rover_lon_deg")}
    return log
