"""Real against simulated: the realism metrics of a channel profile on recorded flights.

Metrics (airborne rows only, ``alt_m >= MIN_ALT_M``; a row is *lost* when ``quality_db <
LOST_QUALITY_DB``, the sounder receiver's lock threshold):

* median ``power_db`` per elevation bin (``ELEVATION_BIN_DEG``) and per 3-D distance bin
  (``DISTANCE_BIN_M``), real vs simulated, and the RMSE over bins with enough rows in both; over
  all rows (``rmse_*_db``: a bin where the signal is lost half the time has its median between
  the noise floor and the signal, so it jumps with the lost fraction) and over locked rows only
  (``rmse_*_locked_db``: the signal level when there is one; the lost fraction is its own metric);
* lost-signal fraction;
* quality distribution: 10/50/90 % quantiles and the Kolmogorov-Smirnov distance;
* 1-s power fluctuation: the median, over 1-s windows of locked rows, of the standard
  deviation of ``power_db`` inside the window.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from .errors import ConfigError, InputError
from .flights import Flight, flight_keys
from .replay import check_seed, replay_flight

__all__ = ["flight_metrics", "compare", "validate_flights", "MIN_ALT_M", "LOST_QUALITY_DB", "ELEVATION_BIN_DEG",
           "DISTANCE_BIN_M", "fluctuation_1s_db", "binned_median", "check_n_seeds", "check_validation_flights"]

MIN_ALT_M = 5.0
LOST_QUALITY_DB = 55.0
ELEVATION_BIN_DEG = 10.0
DISTANCE_BIN_M = 25.0
MIN_ROWS_PER_BIN = 60


def binned_median(x: np.ndarray, y: np.ndarray, width: float, lo: float = 0.0):
    """Median of ``y`` in bins of ``x`` (left edges ``lo + k*width``) and the row counts."""
    k = np.floor((x - lo) / width).astype(int)
    edges = np.unique(k)
    med = {int(e): float(np.median(y[k == e])) for e in edges}
    cnt = {int(e): int(np.sum(k == e)) for e in edges}
    return med, cnt


def fluctuation_1s_db(t_s: np.ndarray, power_db: np.ndarray, locked: np.ndarray, min_rows: int = 15) -> float:
    """Median over 1-s windows of locked rows of the std of ``power_db`` in the window."""
    w = np.floor(t_s).astype(int)
    sel = locked
    if not np.any(sel):
        return float("nan")
    ws, p = w[sel], power_db[sel]
    order = np.argsort(ws, kind="stable")
    ws, p = ws[order], p[order]
    starts = np.flatnonzero(np.r_[True, np.diff(ws) != 0])
    ends = np.r_[starts[1:], ws.size]
    stds = [np.std(p[a:b]) for a, b in zip(starts, ends) if b - a >= min_rows]
    return float(np.median(stds)) if stds else float("nan")


def flight_metrics(t_s, power_db, quality_db, distance_m, elevation_deg, air) -> dict:
    """The raw per-flight summaries from which :func:`compare` computes errors."""
    t, p, q = t_s[air], power_db[air], quality_db[air]
    lost = q < LOST_QUALITY_DB
    el_med, el_cnt = binned_median(elevation_deg[air], p, ELEVATION_BIN_DEG)
    d_med, d_cnt = binned_median(distance_m[air], p, DISTANCE_BIN_M)
    lk = ~lost
    el_lk = binned_median(elevation_deg[air][lk], p[lk], ELEVATION_BIN_DEG)
    d_lk = binned_median(distance_m[air][lk], p[lk], DISTANCE_BIN_M)
    return {"elevation_bins_locked": el_lk, "distance_bins_locked": d_lk, "rows": int(air.sum()), "lost_fraction": float(lost.mean()) if lost.size else float("nan"),
            "quality_q10_50_90": [float(v) for v in np.percentile(q, [10, 50, 90])] if q.size else [],
            "fluctuation_1s_db": fluctuation_1s_db(t, p, ~lost), "median_power_db": float(np.median(p)),
            "elevation_bins": (el_med, el_cnt), "distance_bins": (d_med, d_cnt), "_quality": q}


def _rmse(real_bins, sim_bins, width) -> tuple[float, list]:
    (rm, rc), (sm, sc) = real_bins, sim_bins
    rows, err = [], []
    for k in sorted(rm):
        if rc[k] >= MIN_ROWS_PER_BIN and k in sm and sc[k] >= MIN_ROWS_PER_BIN:
            rows.append({"bin_lo": k * width, "real_db": rm[k], "sim_db": sm[k], "rows": rc[k]})
            err.append(sm[k] - rm[k])
    return (float(np.sqrt(np.mean(np.square(err)))) if err else float("nan")), rows


def compare(real: dict, sim: dict) -> dict:
    """Errors of a simulation against the real flight(s) (see the module docstring)."""
    rmse_el, el_rows = _rmse(real["elevation_bins"], sim["elevation_bins"], ELEVATION_BIN_DEG)
    rmse_d, d_rows = _rmse(real["distance_bins"], sim["distance_bins"], DISTANCE_BIN_M)
    rmse_el_lk, el_lk_rows = _rmse(real["elevation_bins_locked"], sim["elevation_bins_locked"], ELEVATION_BIN_DEG)
    rmse_d_lk, d_lk_rows = _rmse(real["distance_bins_locked"], sim["distance_bins_locked"], DISTANCE_BIN_M)
    ks = float(stats.ks_2samp(real["_quality"], sim["_quality"]).statistic) if real["_quality"].size and sim["_quality"].size else float("nan")
    return {
        "rows": real["rows"],
        "rmse_elevation_db": rmse_el,
        "rmse_distance_db": rmse_d,
        "rmse_elevation_locked_db": rmse_el_lk,
        "rmse_distance_locked_db": rmse_d_lk,
        "lost_fraction_real": real["lost_fraction"],
        "lost_fraction_sim": sim["lost_fraction"],
        "lost_fraction_error_pts": 100.0 * (sim["lost_fraction"] - real["lost_fraction"]),
        "quality_real_q10_50_90": real["quality_q10_50_90"],
        "quality_sim_q10_50_90": sim["quality_q10_50_90"],
        "quality_ks": ks,
        "fluctuation_1s_real_db": real["fluctuation_1s_db"],
        "fluctuation_1s_sim_db": sim["fluctuation_1s_db"],
        "fluctuation_1s_error_db": sim["fluctuation_1s_db"] - real["fluctuation_1s_db"],
        "median_power_real_db": real["median_power_db"],
        "median_power_sim_db": sim["median_power_db"],
        "elevation_table": el_rows,
        "distance_table": d_rows,
        "elevation_table_locked": el_lk_rows,
        "distance_table_locked": d_lk_rows,
    }


def _pooled(parts: list[dict]) -> dict:
    cat = {k: np.concatenate([p[k] for p in parts]) for k in ("t_s", "power_db", "quality_db", "distance_m",
                                                               "elevation_deg", "air")}
    # keep 1-s windows of different flights apart
    offset = np.concatenate([np.full(p["t_s"].size, 1e6 * i) for i, p in enumerate(parts)])
    return flight_metrics(cat["t_s"] + offset, cat["power_db"], cat["quality_db"], cat["distance_m"],
                          cat["elevation_deg"], cat["air"].astype(bool))


def simulate_rows(flight: Flight, profile, seeds) -> list[dict]:
    """Replays of ``flight`` for each seed, as row dicts for the metrics."""
    geo = flight.geometry()
    air = flight.track.up_m >= MIN_ALT_M
    out = []
    for s in seeds:
        sim = replay_flight(flight, profile, int(s))
        out.append({"t_s": flight.t_s, "power_db": sim["power_db"], "quality_db": sim["quality_db"],
                    "distance_m": geo["distance_m"], "elevation_deg": geo["elevation_deg"], "air": air})
    return out


def check_n_seeds(n_seeds: int, name: str = "n_seeds") -> int:
    """``n_seeds`` as an ``int`` if it is a valid replay count (an integer >= 1).

    Raises
    ------
    ConfigError
        It is below 1 or not an integer (no replay leaves nothing to pool).
    """
    if isinstance(n_seeds, bool) or not isinstance(n_seeds, (int, np.integer)) or n_seeds < 1:
        raise ConfigError(f"{name} = {n_seeds!r}: must be an integer >= 1")
    return int(n_seeds)


def check_validation_flights(flights: list[Flight]) -> list[str]:
    """Refuse flights that cannot be validated, before any replay; their result keys.

    Parameters
    ----------
    flights : list of Flight
        The recorded flights.

    Returns
    -------
    list of str
        The name of each flight's results (:func:`channel.flights.flight_keys`: the file stem, with
        parent folders where stems repeat).

    Raises
    ------
    InputError
        No flight; a flight without ``power_db``/``quality_db``, or without a row at
        ``alt_m >= MIN_ALT_M`` (its metrics would all be NaN, and "validated"); the same file twice.
    """
    if not flights:
        raise InputError("validation needs at least one flight")
    for f in flights:
        if f.power_db is None or f.quality_db is None:
            raise InputError(f"{f.path}: validation needs power_db and quality_db columns")
        if not np.any(f.track.up_m >= MIN_ALT_M):
            raise InputError(f"{f.path}: no airborne rows (alt_m >= {MIN_ALT_M:g}): nothing to validate")
    return flight_keys(flights)


def validate_flights(flights: list[Flight], profile, *, seed: int = 0, n_seeds: int = 3, progress=None) -> dict:
    """Per-flight and overall comparison of ``profile`` replays with the real measurements.

    Each flight is replayed ``n_seeds`` times (seeds ``seed + 1000*i + k``); the simulated side
    pools the replays, so a per-realisation transmit-level draw averages out. Results are keyed by
    :func:`check_validation_flights` (the file stem; ``folder/stem`` where stems repeat).

    Raises
    ------
    InputError
        See :func:`check_validation_flights` (checked before the first replay).
    ConfigError
        A bad ``seed`` or ``n_seeds``.
    """
    check_seed(seed)
    check_n_seeds(n_seeds)
    keys = check_validation_flights(flights)
    per, real_all, sim_all = {}, [], []
    for i, (f, key) in enumerate(zip(flights, keys)):
        geo = f.geometry()
        air = f.track.up_m >= MIN_ALT_M
        real_rows = {"t_s": f.t_s, "power_db": f.power_db, "quality_db": f.quality_db,
                     "distance_m": geo["distance_m"], "elevation_deg": geo["elevation_deg"], "air": air}
        sims = simulate_rows(f, profile, [seed + 1000 * i + k for k in range(n_seeds)])
        per[key] = compare(_pooled([real_rows]), _pooled(sims))
        real_all.append(real_rows)
        sim_all.extend(sims)
        if progress is not None:
            progress(key)
    return {"flights": per, "overall": compare(_pooled(real_all), _pooled(sim_all))}
