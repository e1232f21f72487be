"""Reader of MPACT-Lab AFAR ``.mat`` flights (``mX, mY, mZ, mpower, mquality, mRoll, mPitch, mYaw,
timestamp_power``) into a :class:`~search.flightlog.FlightLog`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from search.errors import InputError
from search.flightlog import (_COLUMNS, _NEAR_HOME_M, _SOUNDER_PERIOD_S, FlightLog, _distance_m, _with_truth,
                              read_sidecar)

__all__ = ["read_flight_mat"]

#: ``timestamp_power`` must advance by a median step in this range (s): the sounder period is
#: 32.76 ms (33.75 ms on average in the real files, with drops); milliseconds or MATLAB datenum
#: days fall far outside it.
_MAT_STEP_RANGE_S = (0.005, 1.0)


def _median_distance_m(lat: np.ndarray, lon: np.ndarray, home: tuple[float, float]) -> float:
    """Great-circle distance (m) from *home* to the track's median point; inf if not a position."""
    mlat, mlon = float(np.nanmedian(lat)), float(np.nanmedian(lon))
    if not (math.isfinite(mlat) and math.isfinite(mlon) and abs(mlat) <= 90 and abs(mlon) <= 180):
        return math.inf
    return _distance_m(home[0], home[1], mlat, mlon)


def _default_home() -> tuple[float, float]:
    from search.field import Field  # imported here: the field pulls in shapely and channel

    home = Field.load().home
    return home.lat, home.lon


def read_flight_mat(path: str | Path, *, home: tuple[float, float] | None = None) -> FlightLog:
    """Read an MPACT-Lab AFAR ``.mat`` file and its sidecar.

    The variables are ``mX`` (longitude, deg), ``mY`` (latitude, deg), ``mZ`` (altitude, m),
    ``mpower``, ``mquality``, ``mRoll``, ``mPitch``, ``mYaw`` (deg) and ``timestamp_power``
    (seconds, any origin); MPACT-Lab's ``data_gener_afar_sensors.m`` reads
    ``lat_all = matdata.mY; lon_all = matdata.mX``. ``mRoll``/``mPitch``/``mYaw`` may be absent
    (zeros). Without ``timestamp_power`` the rows are taken one sounder period (32.76 ms) apart:
    the real files average 33.75 ms because of dropped readings, so deadlines then come about 3 %
    early in the flight.

    The unit of ``timestamp_power`` is checked: its median step must lie between 5 ms and 1 s
    (the sounder period is 32.76 ms); timestamps in milliseconds or in MATLAB datenum days are
    refused rather than read as seconds.

    At the AFAR site both orders are valid coordinates (35.7 N, 78.7 W), so the order is checked
    physically: the track's median point must lie within 5 km of the field's *home*. The
    MPACT-Lab order is used when it does; the transposed order (``mX`` latitude, as some
    converters write) only when it alone does.

    Parameters
    ----------
    path : str or Path
        The ``.mat`` file; ``F.json`` beside ``F.mat`` is read as the sidecar.
    home : tuple of float, optional
        ``(lat_deg, lon_deg)`` of the field's home; default: the shipped AFAR 2023 field's.

    Returns
    -------
    FlightLog

    Raises
    ------
    search.errors.InputError
        The file cannot be read; lacks a variable; a variable is not numeric (text timestamps),
        empty, or of another length than ``mY``; holds a non-finite value (naming the variable
        and index); has timestamps going back in time or not in seconds; or its track lies near
        *home* in neither order. Every message names the file and the variable.
    """
    import scipy.io

    path = Path(path)
    try:
        mat = scipy.io.loadmat(str(path), squeeze_me=True)
    except Exception as exc:  # scipy raises several types for broken files
        raise InputError(f"{path}: cannot read .mat ({exc})") from exc
    need = ("mX", "mY", "mZ", "mpower", "mquality")
    missing = [k for k in need if k not in mat]
    if missing:
        raise InputError(f"{path}: missing variables {missing}")

    def col(key: str) -> np.ndarray:
        arr = np.asarray(mat[key])
        # text (a datestr timestamp), cells, structs and complex numbers are no measurement column
        if arr.dtype.kind not in "biuf":
            raise InputError(f"{path}: variable {key}: not numeric (MATLAB class read as {arr.dtype}); "
                             "expected a numeric vector")
        return np.atleast_1d(arr.astype(np.float64)).ravel()

    source = dict(t_s="timestamp_power", lat_deg="mY", lon_deg="mX", alt_m="mZ", power_db="mpower",
                  quality_db="mquality", roll_deg="mRoll", pitch_deg="mPitch", yaw_deg="mYaw")
    lat = col("mY")
    n = len(lat)
    if n == 0:
        raise InputError(f"{path}: variable mY is empty: the file holds no measurement")
    raw: dict[str, np.ndarray] = {}
    for k, key in source.items():
        if key not in mat:
            continue  # only timestamp_power and the attitude may be absent (checked above)
        v = col(key)
        # an empty or short variable used to be zero-filled: a silent altitude of 0 m drops every bin
        if len(v) != n:
            raise InputError(f"{path}: variable for {k} has {len(v)} entries, expected {n} "
                             f"(variable {key}; mY has {n})")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:  # as the CSV reader: a NaN position or time would freeze a replay
            raise InputError(f"{path}: variable {key}: {bad.size} non-finite value(s), the first at "
                             f"index {int(bad[0])} ({v[bad[0]]!r})")
        raw[k] = v
    if "t_s" in raw:
        ts = raw["t_s"]
        back = np.flatnonzero(np.diff(ts) < 0)
        if back.size:
            raise InputError(f"{path}: variable timestamp_power goes back in time at index {int(back[0]) + 1}")
        if n > 1:
            step = float(np.median(np.diff(ts)))
            lo, hi = _MAT_STEP_RANGE_S
            if not lo <= step <= hi:
                raise InputError(
                    f"{path}: variable timestamp_power: median step {step:.6g} between rows, expected seconds "
                    f"(the sounder period is {_SOUNDER_PERIOD_S * 1e3:.2f} ms; accepted {lo * 1e3:g} ms to "
                    f"{hi:g} s): milliseconds or MATLAB datenum days?")
        raw["t_s"] = ts - ts[0]
    else:
        raw["t_s"] = np.arange(n) * _SOUNDER_PERIOD_S
    cols = {k: raw.get(k, np.zeros(n)) for k in _COLUMNS}
    lon = cols["lon_deg"]
    home = _default_home() if home is None else (float(home[0]), float(home[1]))
    if _median_distance_m(lat, lon, home) > _NEAR_HOME_M:
        if _median_distance_m(lon, lat, home) > _NEAR_HOME_M:
            raise InputError(f"{path}: the track (median mY={np.nanmedian(lat):.6f}, mX={np.nanmedian(lon):.6f}) "
                             f"lies more than {_NEAR_HOME_M / 1000:.0f} km from the field's home "
                             f"({home[0]:.6f}, {home[1]:.6f}) with mY/mX as latitude/longitude and with "
                             "them swapped; wrong field or not a position")
        cols["lat_deg"], cols["lon_deg"] = lon, lat  # transposed file: mX holds the latitude
    log = FlightLog(name=path.stem, **cols)
    return _with_truth(log, read_sidecar(path), path)


# -- AERPAW logs -------------------------------------------------------------------------------
