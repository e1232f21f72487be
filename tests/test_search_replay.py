"""``foxhunt replay`` on real flights in all three formats, causality, and broken files.

The real flight (a shared testbed CSV with its sidecar) is the reference; the ``.mat`` (MPACT-Lab
AFAR variables) and AERPAW power/quality/vehicle logs are written here from the same rows, so
each reader must reproduce the CSV replay. Replays use an 8 m grid to stay fast.
"""

from __future__ import annotations

import csv
import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from search.errors import InputError
from search.flightlogs import read_flight
from search.replay_cli import main

__all__: list[str] = []

FLIGHT = "testbed_team309_loc2"
QUICK = ["--cell-m", "8", "--json"]


@pytest.fixture(scope="module")
def real_csv(shared_data) -> Path:
    path = shared_data / "afar2023" / "flights" / f"{FLIGHT}.csv"
    if not path.exists():
        pytest.skip(f"{path} not found")
    return path


def _rows_until(path: Path, t_max_s: float) -> tuple[list[str], list[list[str]]]:
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        j = header.index("t_s")
        rows = [r for r in reader if r and float(r[j]) <= t_max_s]
    return header, rows


def _write_csv(path: Path, header, rows, sidecar: dict | None) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


def _replay(capsys, *args) -> dict:
    assert main(["--flight", *map(str, args), *QUICK]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def short_copy(real_csv, tmp_path_factory) -> Path:
    """The first 200 s of the real flight, with its sidecar."""
    d = tmp_path_factory.mktemp("short")
    header, rows = _rows_until(real_csv, 200.0)
    return _write_csv(d / f"{FLIGHT}.csv", header, rows, json.loads(real_csv.with_suffix(".json").read_text()))


def test_real_flight_reports_both_deadlines_with_errors(capsys, real_csv):
    rec = _replay(capsys, real_csv)
    assert rec["flight"] == FLIGHT and rec["truth"] is not None and rec["samples"] > 15000
    assert [e["deadline_s"] for e in rec["estimates"]] == [180.0, 600.0]
    for e in rec["estimates"]:
        assert np.isfinite(e["error_m"]) and e["radius90_m"] > 0 and isinstance(e["inside90"], bool)
        assert 0 <= e["closest_approach_m"] < 400
    # this flight passed over the rover: the final estimate is close (tolerance: 25 m,
    # the leave-all-in model errs 3-8 m here)
    assert rec["estimates"][-1]["error_m"] < 25.0
    assert rec["estimates"][-1]["bins"] > rec["estimates"][0]["bins"]


def test_replay_is_causal(capsys, real_csv, short_copy):
    """Data after a deadline cannot change the estimate at that deadline."""
    full = _replay(capsys, real_csv)["estimates"][0]
    cut = _replay(capsys, short_copy)["estimates"][0]
    assert cut["deadline_s"] == 180.0
    for key in ("east_m", "north_m", "radius90_m", "bins", "error_m"):
        assert cut[key] == pytest.approx(full[key], abs=1e-9)


def test_without_sidecar_only_estimates(capsys, real_csv, tmp_path):
    header, rows = _rows_until(real_csv, 200.0)
    path = _write_csv(tmp_path / "anonymous.csv", header, rows, None)
    rec = _replay(capsys, path)
    assert rec["truth"] is None
    for e in rec["estimates"]:
        assert "error_m" not in e and "inside90" not in e
        assert np.isfinite(e["lat_deg"]) and np.isfinite(e["lon_deg"])


def test_mat_file_matches_the_csv(capsys, short_copy, tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    log = read_flight(short_copy)
    epoch = 1702470000.0   # any origin: times are taken relative to the first row
    scipy_io.savemat(tmp_path / "flight.mat", {
        "mX": log.lon_deg, "mY": log.lat_deg, "mZ": log.alt_m, "mpower": log.power_db,
        "mquality": log.quality_db, "mRoll": log.roll_deg, "mPitch": log.pitch_deg, "mYaw": log.yaw_deg,
        "timestamp_power": epoch + log.t_s})
    (tmp_path / "flight.json").write_text(short_copy.with_suffix(".json").read_text())
    mat = read_flight(tmp_path / "flight.mat")
    assert len(mat) == len(log) and mat.has_truth
    np.testing.assert_allclose(mat.t_s, log.t_s, atol=1e-6)
    np.testing.assert_array_equal(mat.lat_deg, log.lat_deg)
    np.testing.assert_array_equal(mat.yaw_deg, log.yaw_deg)
    a = _replay(capsys, short_copy)["estimates"][0]
    b = _replay(capsys, tmp_path / "flight.mat")["estimates"][0]
    assert b["error_m"] == pytest.approx(a["error_m"], abs=0.5)


def _write_aerpaw(d: Path, log, stem: str = "run1", vehicle_every: int = 3) -> Path:
    """AERPAW-style logs: ``[ts] counter value`` radio logs and a CSV vehicle log."""
    t0 = datetime(2023, 12, 13, 12, 33, 13)
    stamp = [(t0 + timedelta(seconds=float(t))).isoformat(sep=" ", timespec="microseconds") for t in log.t_s]
    power = "\n".join(f"[{s}] {k} {p:.4f}" for k, (s, p) in enumerate(zip(stamp, log.power_db)))
    quality = "\n".join(f"[{s}] {k} {q:.4f}" for k, (s, q) in enumerate(zip(stamp, log.quality_db)))
    (d / f"{stem}_power_log.txt").write_text(power + "\n")
    (d / f"{stem}_quality_log.txt").write_text(quality + "\n")
    lines = ["timestamp,lat,lon,alt,roll,pitch,yaw"]
    for k in range(0, len(log), vehicle_every):
        lines.append(f"{stamp[k]},{log.lat_deg[k]:.8f},{log.lon_deg[k]:.8f},{log.alt_m[k]:.3f},"
                     f"{log.roll_deg[k]:.3f},{log.pitch_deg[k]:.3f},{log.yaw_deg[k]:.3f}")
    (d / f"{stem}_vehicle_log.txt").write_text("\n".join(lines) + "\n")
    return d / f"{stem}_power_log.txt"


def test_aerpaw_logs_match_the_csv(capsys, short_copy, tmp_path):
    log = read_flight(short_copy)
    power_log = _write_aerpaw(tmp_path, log)
    (tmp_path / "run1_power_log.json").write_text(short_copy.with_suffix(".json").read_text())
    ap = read_flight(power_log)
    assert len(ap) == len(log) and ap.has_truth and ap.name == "run1"
    np.testing.assert_allclose(ap.t_s, log.t_s, atol=2e-6)
    np.testing.assert_allclose(ap.power_db, log.power_db, atol=1e-4)
    # the vehicle log at a third of the rate is interpolated: within a few cm of the real track
    np.testing.assert_allclose(ap.lat_deg, log.lat_deg, atol=2e-6)
    a = _replay(capsys, short_copy)["estimates"][0]
    b = _replay(capsys, power_log)["estimates"][0]
    assert b["error_m"] == pytest.approx(a["error_m"], abs=1.0)


# -- broken files -------------------------------------------------------------------------
def _csv_text(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "broken.csv"
    p.write_text(text)
    return p


HEADER = "t_s,lat_deg,lon_deg,alt_m,power_db,quality_db\n"
ROW = "{t},35.7273,-78.6962,30.0,-10.0,70.0\n"


@pytest.mark.parametrize("body, needle", [
    (HEADER + ROW.format(t=0) + "0.5,35.7273,oops,30.0,-10.0,70.0\n", "broken.csv:3: column lon_deg: bad value 'oops'"),
    (HEADER + ROW.format(t=0) + "0.5,35.7273\n", "broken.csv:3: row has 2 fields"),
    (HEADER + ROW.format(t=1) + ROW.format(t=2) + ROW.format(t=1.5), "broken.csv:4: column t_s goes back"),
    ("t_s,lat_deg,alt_m\n0,1,2\n", "missing columns ['lon_deg', 'power_db', 'quality_db']"),
    (HEADER, "no data rows"),
    ("", "cannot read flight CSV"),
])
def test_broken_csv_names_file_and_line(tmp_path, body, needle):
    with pytest.raises(InputError, match=None) as info:
        read_flight(_csv_text(tmp_path, body))
    assert needle in str(info.value)


def test_broken_sidecar_is_named(tmp_path):
    p = _csv_text(tmp_path, HEADER + ROW.format(t=0))
    p.with_suffix(".json").write_text("{not json")
    with pytest.raises(InputError, match=r"broken\.json: not valid JSON"):
        read_flight(p)


def test_broken_mat_files(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    scipy_io.savemat(tmp_path / "a.mat", {"mX": np.ones(5), "mY": np.ones(5), "mZ": np.ones(5), "mpower": np.ones(5)})
    with pytest.raises(InputError, match=r"a\.mat: missing variables \['mquality'\]"):
        read_flight(tmp_path / "a.mat")
    scipy_io.savemat(tmp_path / "b.mat", {"mX": np.ones(5), "mY": np.ones(5), "mZ": np.ones(5),
                                          "mpower": np.ones(5), "mquality": np.ones(4)})
    with pytest.raises(InputError, match=r"b\.mat: variable for quality_db has 4 entries, expected 5"):
        read_flight(tmp_path / "b.mat")
    (tmp_path / "c.mat").write_bytes(b"not a mat file at all")
    with pytest.raises(InputError, match=r"c\.mat: cannot read \.mat"):
        read_flight(tmp_path / "c.mat")


def test_broken_aerpaw_logs(tmp_path, short_copy):
    log = read_flight(short_copy).until(3.0)
    power_log = _write_aerpaw(tmp_path, log)
    lines = power_log.read_text().splitlines()
    lines[4] = lines[4].rsplit(" ", 1)[0] + " NaNx"
    power_log.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"run1_power_log\.txt:5: bad value 'NaNx'"):
        read_flight(power_log)
    power_log = _write_aerpaw(tmp_path, log)
    veh = tmp_path / "run1_vehicle_log.txt"
    vl = veh.read_text().splitlines()
    vl[3] = vl[3] + ",17"
    veh.write_text("\n".join(vl) + "\n")
    with pytest.raises(InputError, match=r"run1_vehicle_log\.txt:4: 8 fields, header has 7"):
        read_flight(power_log)
    veh.write_text("timestamp,lat,alt\n")
    with pytest.raises(InputError, match=r"run1_vehicle_log\.txt: vehicle log header lacks 'lon'"):
        read_flight(power_log)
    (tmp_path / "run1_quality_log.txt").unlink()
    with pytest.raises(InputError, match="run1_quality_log.txt"):
        read_flight(power_log)


def test_cli_reports_errors_with_status_2(capsys, tmp_path):
    assert main(["--flight", str(tmp_path / "nothing.csv")]) == 2
    assert "nothing.csv: no such flight file" in capsys.readouterr().err
    bad = _csv_text(tmp_path, HEADER + "0,35.7,x,1,1,1\n")
    assert main(["--flight", str(bad), "--json"]) == 2
    assert "broken.csv:2: column lon_deg" in capsys.readouterr().err
    assert main(["--flight", str(bad), "--deadlines", "0"]) == 2
