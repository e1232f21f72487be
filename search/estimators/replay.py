"""Causal replay of an estimator over a recorded flight.

Only rows up to each deadline reach the estimator. Deadlines count from the take-off when the
sidecar gives it (``takeoff_t_s``, seconds after the first row, as ``foxhunt mission`` writes
it: the mission's search clock, so a mission's own ``flight.csv`` replays with the mission's
cuts and bins), else from the file's first row (the shared real flights). The
flight is cut at the deadline (:meth:`~search.flightlogs.FlightLog.until`, which for AERPAW logs
also re-interpolates the poses from the vehicle positions logged by then) and then binned, so
the bin in progress at the deadline counts with the readings it has, and the estimate equals
the one from the file cut at the deadline, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from search.estimators import make_estimator
from search.estimators.binning import bin_samples
from search.estimators.geo import flight_enu
from search.estimators.model import MeasurementModel, load_model
from search.errors import InputError
from search.flightlogs import FlightLog

__all__ = ["DEADLINES_S", "replay_flight", "closest_approach_m", "time_zero"]

DEADLINES_S = (180.0, 600.0)


def time_zero(log: FlightLog) -> tuple[float, str]:
    """The time (on ``log.t_s``) the deadlines count from, and which zero it is.

    ``"takeoff"``: the sidecar's ``takeoff_t_s`` (seconds after the first row; a mission's
    search clock starts at the take-off command). ``"first_row"``: the first row's time, when
    the sidecar has no take-off time (absent or null, as in the shared real flights).

    Raises
    ------
    InputError
        ``takeoff_t_s`` is given but is not a finite JSON number, or is after the file's last row.
    """
    t_first = float(log.t_s[0]) if len(log) else 0.0
    v = log.meta.get("takeoff_t_s") if isinstance(log.meta, dict) else None
    if v is None:
        return t_first, "first_row"
    x = None
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        try:
            x = float(v)
        except OverflowError:  # a JSON integer too large for a float
            x = math.inf
    if x is None or not math.isfinite(x):
        raise InputError(f"flight {log.name!r}: sidecar takeoff_t_s = {v!r}: must be a finite JSON number "
                         "(seconds after the first row) or null")
    if len(log) and t_first + x > float(log.t_s[-1]):
        raise InputError(f"flight {log.name!r}: sidecar takeoff_t_s = {v!r} s is after the file's last row "
                         f"({float(log.t_s[-1]) - t_first:g} s after the first): every row would fall in one bin")
    return t_first + x, "takeoff"


def closest_approach_m(log: FlightLog, frame, until_s: float) -> float | None:
    """Smallest horizontal distance of the UAV to the true rover before *until_s* (None if no truth)."""
    if not log.has_truth:
        return None
    part = log.until(until_s)
    if len(part) == 0:
        return None
    e, n, _ = flight_enu(frame, part.lat_deg, part.lon_deg, part.alt_m)
    re_, rn_, _ = frame.to_enu(log.rover_lat_deg, log.rover_lon_deg, 0.0)
    return float(np.min(np.hypot(e - float(re_), n - float(rn_))))


def replay_flight(log: FlightLog, field, estimator: str = "bayes", model: MeasurementModel | None = None,
                  deadlines_s=DEADLINES_S, cell_m: float = 4.0) -> dict:
    """Run *estimator* causally over *log*; return a JSON-ready record.

    Each deadline gets a fresh estimator fed with the bins of ``log.until(t0 + deadline)``
    (``t0``: :func:`time_zero`, the take-off when the sidecar gives ``takeoff_t_s``, else the
    first row's time): what a file cut at the deadline gives. From the take-off the bins are
    keyed on the mission's search clock, ``max(0, t - t0)`` (rows before the take-off count at
    0, as the mission delivered them); from the first row, on the file's own ``t_s`` (unchanged).

    The record has ``flight``, ``estimator``, ``samples``, ``duration_s``, ``truth`` (or None),
    ``time_zero`` (``"takeoff"`` or ``"first_row"``), ``time_zero_t_s`` (its time after the
    first row), ``notes`` (the reader's, see :attr:`~search.flightlogs.FlightLog.notes`, plus one
    saying so when the deadlines count from the take-off) and ``estimates``:
    one entry per deadline with ``lat_deg``, ``lon_deg``, ``east_m``, ``north_m``,
    ``radius90_m``, ``bins`` and, with a truth, ``error_m``, ``inside90`` and
    ``closest_approach_m``.
    """
    model = model or load_model()
    frame = field.frame
    truth = None
    if log.has_truth:
        te, tn, _ = frame.to_enu(log.rover_lat_deg, log.rover_lon_deg, 0.0)
        truth = {"lat_deg": log.rover_lat_deg, "lon_deg": log.rover_lon_deg,
                 "east_m": float(te), "north_m": float(tn)}
    t0, zero = time_zero(log)
    t_first = float(log.t_s[0]) if len(log) else 0.0
    notes = list(log.notes)
    if zero == "takeoff":
        notes.append(f"deadlines count from the take-off (sidecar takeoff_t_s = {t0 - t_first:g} s after the "
                     "first row), the mission's search clock")
    out = []
    for dl in sorted(deadlines_s):
        # cut, then bin: the bin in progress at the deadline counts in the full file as in the cut one
        part = log.until(t0 + dl)
        est = make_estimator(estimator, field.rover_area, model, cell_m)
        e, n, u = flight_enu(frame, part.lat_deg, part.lon_deg, part.alt_m)
        # the search clock from a take-off; the file's own times otherwise (as before)
        tb = np.maximum(part.t_s - t0, 0.0) if zero == "takeoff" else part.t_s
        for b in bin_samples(tb, e, n, u, part.roll_deg, part.pitch_deg, part.yaw_deg, part.power_db,
                             part.quality_db, bin_s=model.bin_s, lock_quality_db=model.lock_quality_db):
            est.update(b)
        x = est.estimate()
        lat, lon, _ = frame.to_geodetic(x.east_m, x.north_m, 0.0)
        rec = {"deadline_s": float(dl), "lat_deg": float(lat), "lon_deg": float(lon),
               "east_m": x.east_m, "north_m": x.north_m,
               "radius90_m": None if not math.isfinite(x.radius90_m) else x.radius90_m, "bins": x.n_bins}
        if truth is not None:
            err = float(math.hypot(x.east_m - truth["east_m"], x.north_m - truth["north_m"]))
            rec["error_m"] = err
            rec["inside90"] = None if rec["radius90_m"] is None else bool(err <= x.radius90_m)
            rec["closest_approach_m"] = closest_approach_m(part, frame, t0 + dl)
        out.append(rec)
    return {"flight": log.name, "estimator": estimator, "samples": len(log),
            "duration_s": float(log.t_s[-1] - log.t_s[0]) if len(log) else 0.0,
            "truth": truth, "time_zero": zero, "time_zero_t_s": t0 - t_first, "notes": notes, "estimates": out}
