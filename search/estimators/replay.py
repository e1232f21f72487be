"""Causal replay of an estimator over a recorded flight.

Only rows up to each deadline (seconds after the file's first row) reach the estimator: the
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
from search.flightlogs import FlightLog

__all__ = ["DEADLINES_S", "replay_flight", "closest_approach_m"]

DEADLINES_S = (180.0, 600.0)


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
    (``t0``: the first row's time): what a file cut at the deadline gives.

    The record has ``flight``, ``estimator``, ``samples``, ``duration_s``, ``truth`` (or None),
    ``notes`` (the reader's, see :attr:`~search.flightlogs.FlightLog.notes`) and ``estimates``:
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
    t0 = float(log.t_s[0]) if len(log) else 0.0
    out = []
    for dl in sorted(deadlines_s):
        # cut, then bin: the bin in progress at the deadline counts in the full file as in the cut one
        part = log.until(t0 + dl)
        est = make_estimator(estimator, field.rover_area, model, cell_m)
        e, n, u = flight_enu(frame, part.lat_deg, part.lon_deg, part.alt_m)
        for b in bin_samples(part.t_s, e, n, u, part.roll_deg, part.pitch_deg, part.yaw_deg, part.power_db,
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
            "truth": truth, "notes": list(log.notes), "estimates": out}
