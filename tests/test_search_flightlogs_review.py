"""Review fixes of :mod:`search.flightlogs` and ``foxhunt replay``.

* ``.mat``: MPACT-Lab stores longitude in ``mX`` and latitude in ``mY``
  (``data_gener_afar_sensors.m``: ``lat_all = matdata.mY; lon_all = matdata.mX``); the reader
  checks the track against the field's home and refuses a file whose track lies near neither order;
  non-finite values and timestamps going back are errors naming the variable and the index.
* CSV: non-finite values and rows with more fields than the header are errors naming path:line.
* AERPAW: logs that do not overlap in time, quality rows far from every power row and unsorted
  logs are errors naming the files.
* ``foxhunt replay``: ``--deadlines`` must be finite and positive; ``--json`` never prints NaN.

All files are small and written under ``tmp_path``.
"""

from __future__ import annotations

import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from search.errors import InputError
from search.field import Field
from search.flightlogs import read_flight, read_flight_mat

__all__: list[str] = []

N = 40
HOME = Field.load().home


def _track(lat0: float = HOME.lat, lon0: float = HOME.lon) -> tuple[np.ndarray, np.ndarray]:
    """A short north-east leg of about 40 m starting at (lat0, lon0)."""
    k = np.arange(N)
    return lat0 + k * 1e-5, lon0 + k * 1e-5


def _savemat(path: Path, mx: np.ndarray, my: np.ndarray) -> Path:
    scipy_io = pytest.importorskip("scipy.io")
    scipy_io.savemat(path, {"mX": mx, "mY": my, "mZ": np.full(N, 30.0), "mpower": np.full(N, -20.0),
                            "mquality": np.full(N, 70.0), "timestamp_power": 1000.0 + 0.03276 * np.arange(N)})
    return path


def _mat_vars() -> dict[str, np.ndarray]:
    lat, lon = _track()
    return {"mX": lon, "mY": lat, "mZ": np.full(N, 30.0), "mpower": np.full(N, -20.0), "mquality": np.full(N, 70.0),
            "mYaw": np.full(N, 10.0), "timestamp_power": 1000.0 + 0.03276 * np.arange(N)}


def _savemat_with(path: Path, **over) -> Path:
    scipy_io = pytest.importorskip("scipy.io")
    scipy_io.savemat(path, {**_mat_vars(), **over})
    return path


@pytest.mark.parametrize("key,index,value", [("mpower", 7, np.nan), ("mZ", 0, np.inf), ("mY", 39, np.nan),
                                             ("timestamp_power", 3, np.nan), ("mYaw", 5, -np.inf)])
def test_mat_refuses_non_finite_values_naming_variable_and_index(tmp_path, key, index, value):
    arr = _mat_vars()[key].copy()
    arr[index] = value
    path = _savemat_with(tmp_path / "bad.mat", **{key: arr})
    with pytest.raises(InputError, match=rf"bad\.mat: variable {key}: 1 non-finite value\(s\), the first at index {index}"):
        read_flight(path)


def test_mat_refuses_timestamps_going_back(tmp_path):
    ts = 1000.0 + 0.03276 * np.arange(N)
    ts[20] = ts[18]
    with pytest.raises(InputError, match=r"back\.mat: variable timestamp_power goes back in time at index 20"):
        read_flight(_savemat_with(tmp_path / "back.mat", timestamp_power=ts))


# -- .mat: mX = longitude, mY = latitude ---------------------------------------------------
def test_mat_reads_the_mpact_lab_convention(tmp_path):
    lat, lon = _track()
    log = read_flight(_savemat(tmp_path / "mpact.mat", mx=lon, my=lat))
    np.testing.assert_array_equal(log.lat_deg, lat)
    np.testing.assert_array_equal(log.lon_deg, lon)


def test_mat_in_the_transposed_order_is_still_placed_at_the_field(tmp_path):
    # files written with mX = latitude (as this reader used to assume) put the track at the field
    # only in that order, so the check picks it
    lat, lon = _track()
    log = read_flight(_savemat(tmp_path / "transposed.mat", mx=lat, my=lon))
    np.testing.assert_array_equal(log.lat_deg, lat)


def test_mat_far_from_the_field_is_an_error_naming_the_file(tmp_path):
    lat, lon = _track(48.137, 11.575)  # Munich, nowhere near Lake Wheeler
    path = _savemat(tmp_path / "elsewhere.mat", mx=lon, my=lat)
    with pytest.raises(InputError, match=r"elsewhere\.mat: .*home"):
        read_flight(path)
    # with that site's home it reads, in the MPACT-Lab order
    log = read_flight_mat(path, home=(48.137, 11.575))
    np.testing.assert_array_equal(log.lat_deg, lat)


# -- CSV: finite values, exactly the header's fields ---------------------------------------
HEADER = "t_s,lat_deg,lon_deg,alt_m,power_db,quality_db\n"
ROW = "{t},35.7273,-78.6962,30.0,-10.0,70.0\n"


@pytest.mark.parametrize("bad_row, needle", [
    ("nan,35.7273,-78.6962,30.0,-10.0,70.0\n", "review.csv:3: column t_s"),
    ("0.5,NaN,-78.6962,30.0,-10.0,70.0\n", "review.csv:3: column lat_deg"),
    ("0.5,35.7273,inf,30.0,-10.0,70.0\n", "review.csv:3: column lon_deg"),
    ("0.5,35.7273,-78.6962,30.0,-Infinity,70.0\n", "review.csv:3: column power_db"),
    ("0.5,35.7273,-78.6962,30.0,-10.0,70.0,99\n", "review.csv:3: row has 7 fields, header has 6"),
])
def test_csv_rejects_non_finite_values_and_extra_fields(tmp_path, bad_row, needle):
    p = tmp_path / "review.csv"
    p.write_text(HEADER + ROW.format(t=0) + bad_row + ROW.format(t=1))
    with pytest.raises(InputError) as info:
        read_flight(p)
    assert needle in str(info.value)


# -- AERPAW: overlapping, sorted logs ------------------------------------------------------
T0 = datetime(2023, 12, 13, 12, 0, 0)


def _write_aerpaw(d: Path, *, vehicle_shift_s: float = 0.0, quality_shift_s: float = 0.0,
                  swap_quality: bool = False) -> Path:
    """10 s of logs at 2 Hz (radio) and 1 Hz (vehicle, UNIX seconds of the same local clock)."""
    tp = [T0 + timedelta(seconds=0.5 * k) for k in range(21)]
    tq = [t + timedelta(seconds=quality_shift_s) for t in tp]
    if swap_quality:
        tq[5], tq[6] = tq[6], tq[5]
    (d / "f_power_log.txt").write_text("".join(f"[{t.isoformat(sep=' ')}] {k} {-20 + 0.1 * k:.1f}\n"
                                               for k, t in enumerate(tp)))
    (d / "f_quality_log.txt").write_text("".join(f"[{t.isoformat(sep=' ')}] {k} 70\n" for k, t in enumerate(tq)))
    lines = ["lon,lat,alt,roll,pitch,yaw,timestamp"]
    for k in range(11):
        unix = (T0 + timedelta(seconds=k)).timestamp() + vehicle_shift_s
        lines.append(f"{HOME.lon + 1e-5 * k},{HOME.lat + 1e-5 * k},30,0,0,90,{unix}")
    (d / "f_vehicle_log.txt").write_text("\n".join(lines) + "\n")
    return d / "f_power_log.txt"


def test_aerpaw_overlapping_logs_still_read(tmp_path):
    log = read_flight(_write_aerpaw(tmp_path))
    assert len(log) == 21
    assert log.lat_deg[-1] == pytest.approx(HOME.lat + 1e-4)


def test_aerpaw_vehicle_log_in_another_time_zone_is_an_error(tmp_path):
    # a UTC-vs-local mix-up of five hours used to give one clamped position for every row
    power_log = _write_aerpaw(tmp_path, vehicle_shift_s=5 * 3600.0)
    with pytest.raises(InputError, match=r"f_power_log\.txt.*f_vehicle_log\.txt"):
        read_flight(power_log)


def test_aerpaw_quality_far_from_power_is_an_error(tmp_path):
    power_log = _write_aerpaw(tmp_path, quality_shift_s=0.2)
    with pytest.raises(InputError, match=r"f_quality_log\.txt"):
        read_flight(power_log)


def test_aerpaw_unsorted_quality_log_is_an_error(tmp_path):
    power_log = _write_aerpaw(tmp_path, swap_quality=True)
    with pytest.raises(InputError, match=r"f_quality_log\.txt:7: .*back in time"):
        read_flight(power_log)


# -- foxhunt replay: deadlines and JSON ----------------------------------------------------
@pytest.mark.parametrize("deadlines", ["nan", "180,nan", "inf", "-5"])
def test_replay_rejects_non_finite_deadlines(tmp_path, capsys, deadlines):
    from search.replay_cli import main

    p = tmp_path / "ok.csv"
    p.write_text(HEADER + ROW.format(t=0) + ROW.format(t=1))
    assert main(["--flight", str(p), "--deadlines", deadlines, "--json"]) == 2
    assert "--deadlines" in capsys.readouterr().err


def test_replay_json_never_prints_nan(tmp_path, capsys, monkeypatch):
    import search.estimators.replay as replay
    from search.replay_cli import main

    def fake(log, *args, **kwargs) -> dict:
        return {"flight": log.name, "duration_s": float("nan"),
                "estimates": [{"deadline_s": 180.0, "error_m": float("inf")}]}

    monkeypatch.setattr(replay, "replay_flight", fake)
    p = tmp_path / "ok.csv"
    p.write_text(HEADER + ROW.format(t=0) + ROW.format(t=1))
    assert main(["--flight", str(p), "--json"]) == 0

    def refuse(token: str) -> None:
        raise AssertionError(f"bare {token} in the JSON output")

    doc = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert doc["duration_s"] is None and doc["estimates"][0]["error_m"] is None
