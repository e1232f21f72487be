"""Flight logs in the formats the real files are in, and the checks the readers owe them.

All files are synthesised under ``tmp_path`` with made-up values, in the line shapes of the real
AERPAW sessions (SunLab-UGA/AERPAW_AFAR):

* radio logs are ``od -f -w4`` output stamped per line: ``[2023-12-13 16:15:49.169530] 0000000
  -29.518409``; the address is an octal byte offset (4 bytes a float32 reading); ``[ts] *``
  stands for repeats of the line before, as many as the next offset tells; the last line may be
  od's final offset alone;
* the vehicle log is the rover search script's text log: ``Home location is {"lat": ..}``, then
  per hover 12 ``Taking measurements @ ..`` lines and one ``Filtered data (avg): Pwr:..,
  {"lat": .., "lon": .., "alt": ..}, heading:H`` line (the hover's average position).

Also: ``.mat`` time units and empty variables, the sidecar's rover position, causality (the full
file against the file cut at a non-integer deadline, bit for bit) and small CLI checks.
"""

from __future__ import annotations

import json
import math
import os
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from search.errors import ConfigError, InputError
from search.estimators.replay import replay_flight
from search.field import Field
from search.flightlogs import read_flight
from search.replay_cli import main

__all__: list[str] = []

FIELD = Field.load()
HOME = FIELD.home
PERIOD = 4095 / 125e3
T0 = datetime(2023, 12, 13, 16, 15, 49, 169530)  # the radio logs' first stamp (local wall clock)
ROVER_EN = (FIELD.rover_area.centroid.x + 10.0, FIELD.rover_area.centroid.y - 5.0)


def _geo(east: float, north: float) -> tuple[float, float]:
    lat, lon, _ = FIELD.frame.to_geodetic(east, north, 0.0)
    return float(lat), float(lon)


def _stamp(dt: datetime) -> str:
    return f"[{dt.isoformat(sep=' ', timespec='microseconds')}]"


def _at(t_s: float) -> datetime:
    """Wall-clock time *t_s* seconds after T0, to the microsecond (as AERPAW stamps are)."""
    return T0 + timedelta(microseconds=round(t_s * 1e6))


def _od(stamps: list[datetime], values: np.ndarray, end: datetime | None = None) -> str:
    """``od -f -w4`` output, each line stamped: repeated values collapse into one ``*`` line."""
    lines, in_run = [], False
    for i, (t, v) in enumerate(zip(stamps, values)):
        if i and v == values[i - 1]:
            if not in_run:
                lines.append(f"{_stamp(t)} *")
                in_run = True
            continue
        in_run = False
        lines.append(f"{_stamp(t)} {4 * i:07o} {float(v)!r:>15}")
    if end is not None:
        lines.append(f"{_stamp(end)} {4 * len(values):07o}")
    return "\n".join(lines) + "\n"


def _pos(lat: float, lon: float, alt: float) -> str:
    return json.dumps({"lat": lat, "lon": lon, "alt": alt})


# -- a synthetic session: od radio logs and the search script's log ---------------------------
HOVER_START = [10.0 + 12.0 * i for i in range(8)]      # first 'Taking measurements' of each hover
HOVER_END = [s + 6.2 for s in HOVER_START]               # its 'Filtered data (avg)' line
HOVER_EN = [(ROVER_EN[0] + 40.0 * (i - 3.5), ROVER_EN[1] + 25.0 * (-1) ** i) for i in range(8)]
HEADING = [30.0 * i % 360 for i in range(8)]
HOME_T = -4.0


def _true_track(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East, north, up of the synthetic vehicle: on the ground at home, then hover to hover."""
    kt = [HOME_T] + [x for s, e in zip(HOVER_START, HOVER_END) for x in (s, e)]
    ke = [0.0] + [x for en in HOVER_EN for x in (en[0], en[0])]
    kn = [0.0] + [x for en in HOVER_EN for x in (en[1], en[1])]
    ku = [0.5] + [40.0] * 16
    return np.interp(t, kt, ke), np.interp(t, kt, kn), np.interp(t, kt, ku)


def _script_log(hovers: int = 8) -> str:
    """The rover search script's log (made-up values, the real lines' shapes)."""
    out = [(HOME_T - 5.0, "Starting rover search script"), (HOME_T - 4.9, "Loading other libraries"),
           (HOME_T - 1.0, "Current time is 16:15:40"),
           (HOME_T, "Home location is " + _pos(HOME.lat, HOME.lon, 0.5)),
           (HOME_T + 0.01, "Taking off... (after arm command) to 40 meters")]
    for i in range(hovers):
        s, e = HOVER_START[i], HOVER_END[i]
        lat, lon = _geo(*HOVER_EN[i])
        out.append((s - 0.01, "Command to turn issued"))
        for k in range(12):
            out.append((s + 0.5 * k, f"Taking measurements @ {_at(s + 0.5 * k):%H:%M:%S:%f}"))
        out.append((e, f"Filtered data (avg): Pwr:-29.518409729003906,P_Var:8.163708686828613, "
                       f"Qual:42.59555435180664, Q_Var:27.489377975463867, {_pos(lat, lon, 39.98)}, "
                       f"heading:{HEADING[i]}"))
        # lines with other positions (the best so far, the next waypoint) are no vehicle position
        out.append((e + 0.00002, f"New highest power measurement: -29.5 @ {_pos(lat + 0.001, lon, 40.0)}"))
        out.append((e + 0.3, f"Moving to next waypoint: {_pos(lat + 0.002, lon - 0.002, 0)}"))
        out.append((e + 0.31, "Command to waypoint issued"))
    end = HOVER_END[hovers - 1] if hovers else 0.0
    out += [(end + 1.0, "Returning to launch @ " + _pos(HOME.lat, HOME.lon, 39.9)), (end + 30.0, "Landing..."),
            (end + 60.0, "Done!")]
    return "".join(f"{_stamp(_at(t))} {body}\n" for t, body in out)


def _csv_vehicle(duration_s: float, every_s: float = 1.0) -> str:
    """A CSV vehicle log along the synthetic track (ISO stamps on the radio logs' wall clock)."""
    rows = ["timestamp,lat,lon,alt,roll,pitch,yaw"]
    for t in np.arange(0.0, duration_s + every_s, every_s):
        e, n, u = _true_track(np.array([t]))
        lat, lon = _geo(float(e[0]), float(n[0]))
        rows.append(f"{_at(float(t)).isoformat(sep=' ')},{lat:.9f},{lon:.9f},{float(u[0]):.3f},1,-2,"
                    f"{(7 * t) % 360:.1f}")
    return "\n".join(rows) + "\n"


def _session(d: Path, duration_s: float = 118.0, stem: str = "run", rover: bool = True,
             vehicle: str | None = None, repeats: bool = True, end: bool = True) -> tuple[Path, dict]:
    """Write ``stem_{power,quality,vehicle}_log.txt`` (and a sidecar) into *d*; return the power log.

    The radio logs hold od's repeat marks unless *repeats* is false, and its final offset line
    unless *end* is false (so that a test of something else does not depend on them); the vehicle
    log is the search script's unless *vehicle* gives one.
    """
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(7)
    n = int(duration_s / PERIOD)
    t = np.arange(n) * PERIOD
    e, nn, u = _true_track(t)
    dist = np.sqrt((e - ROVER_EN[0]) ** 2 + (nn - ROVER_EN[1]) ** 2 + (u - 1.5) ** 2)
    power = np.round(-10.0 - 20.0 * np.log10(dist) + rng.normal(0.0, 1.0, n), 6)
    quality = np.round(70.0 + rng.uniform(0.0, 5.0, n), 5)
    k_cut = 1443  # a run of two repeats around the deadline 47.315 s, the next line after it
    if repeats:
        power[100] = power[99]
        power[201] = power[202] = power[200]
        if n > k_cut + 2:
            power[k_cut] = power[k_cut + 1] = power[k_cut - 1]
    stamps = [_at(x) for x in t]
    last = _at(t[-1] + PERIOD) if end else None
    (d / f"{stem}_power_log.txt").write_text(_od(stamps, power, end=last))
    (d / f"{stem}_quality_log.txt").write_text(_od([s + timedelta(microseconds=9) for s in stamps], quality, end=last))
    (d / f"{stem}_vehicle_log.txt").write_text(vehicle if vehicle is not None else _script_log())
    if rover:
        lat, lon = _geo(*ROVER_EN)
        (d / f"{stem}_power_log.json").write_text(json.dumps({"rover_lat_deg": lat, "rover_lon_deg": lon}))
    return d / f"{stem}_power_log.txt", {"t": t, "power": power, "quality": quality, "k_cut": k_cut}


def _cut(src: Path, dst: Path, t_s: float) -> Path:
    """Copy the session beside power log *src* into *dst*, each log cut after ``T0 + t_s``."""
    dst.mkdir(parents=True, exist_ok=True)
    limit = _at(t_s)
    stem = src.name[: -len("_power_log.txt")]
    for kind in ("power", "quality", "vehicle"):
        lines = (src.parent / f"{stem}_{kind}_log.txt").read_text().splitlines()
        if lines[0].startswith("["):
            keep = [ln for ln in lines if datetime.fromisoformat(ln[1:ln.index("]")]) <= limit]
        else:  # a CSV vehicle log, stamped in its first column
            keep = lines[:1] + [ln for ln in lines[1:] if datetime.fromisoformat(ln.split(",")[0]) <= limit]
        (dst / f"{stem}_{kind}_log.txt").write_text("\n".join(keep) + "\n")
    side = src.with_suffix(".json")
    if side.exists():
        (dst / side.name).write_text(side.read_text())
    return dst / src.name


# -- 1. od radio logs ---------------------------------------------------------------------------
def test_od_repeat_lines_restore_the_repeated_readings(tmp_path):
    power_log, s = _session(tmp_path, duration_s=60.0, vehicle=_csv_vehicle(60.0), end=False)
    text = power_log.read_text()
    assert "] *\n" in text  # the file really holds od's repeat marks
    log = read_flight(power_log)
    # every reading is there, the repeats with their value
    np.testing.assert_array_equal(log.power_db, s["power"])
    np.testing.assert_array_equal(log.quality_db, s["quality"])
    # the first repeat at its '*' line's stamp; the second of a run halfway to the next line
    np.testing.assert_allclose(log.t_s[[100, 201, 202]], s["t"][[100, 201, 202]], atol=2e-6)


def test_od_final_offset_line_is_no_reading(tmp_path):
    power_log, s = _session(tmp_path, duration_s=40.0, vehicle=_csv_vehicle(40.0), repeats=False)
    assert power_log.read_text().splitlines()[-1].count(" ") == 2  # '[date time] OFFSET'
    log = read_flight(power_log)
    assert len(log) == len(s["t"])
    assert log.power_db.max() == s["power"].max() < 0  # the offset was read as a power of ~4e5 dB


def test_one_field_line_inside_a_radio_log_is_an_error(tmp_path):
    power_log, _ = _session(tmp_path, duration_s=40.0, vehicle=_csv_vehicle(40.0), repeats=False, end=False)
    lines = power_log.read_text().splitlines()
    lines[10] = lines[10].rsplit(" ", 1)[0].rstrip()  # '[ts] 0000050' with its value lost
    power_log.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"run_power_log\.txt:11: .*only last"):
        read_flight(power_log)


def test_repeat_mark_without_od_offsets_is_an_error(tmp_path):
    power_log, _ = _session(tmp_path, duration_s=40.0, vehicle=_csv_vehicle(40.0), repeats=False, end=False)
    lines = power_log.read_text().splitlines()
    # renumber as a plain row counter (not od's address) and add a '*'
    lines = [f"{ln[:ln.index(']') + 1]} {k} {ln.split()[-1]}" for k, ln in enumerate(lines)]
    lines.insert(5, lines[5][: lines[5].index("]") + 1] + " *")
    power_log.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"run_power_log\.txt:6: '\*' .*od's octal byte offsets"):
        read_flight(power_log)


def test_power_and_quality_are_paired_by_od_offset(tmp_path):
    # od can print two readings 18 us apart (a late one and the next): the nearest quality stamp
    # to the second power reading is then the first's quality reading
    p = [T0 + timedelta(seconds=PERIOD * i) for i in range(10)]
    p[5] = p[4] + timedelta(microseconds=18)
    q = [x + timedelta(microseconds=12) for x in p]
    power = np.round(-30.0 + np.arange(10) * 0.5, 3)
    quality = np.round(70.0 + np.arange(10) * 0.25, 3)
    (tmp_path / "b_power_log.txt").write_text(_od(p, power))
    (tmp_path / "b_quality_log.txt").write_text(_od(q, quality))
    lat, lon = _geo(*HOVER_EN[0])
    (tmp_path / "b_vehicle_log.txt").write_text(
        "timestamp,lat,lon,alt\n" + "".join(f"{(T0 + timedelta(seconds=s)).isoformat(sep=' ')},{lat},{lon},30\n"
                                            for s in (0.0, 0.5)))
    log = read_flight(tmp_path / "b_power_log.txt")
    np.testing.assert_array_equal(log.quality_db, quality)


# -- 2. the rover search script's log as the vehicle log -----------------------------------------
def test_search_script_log_is_read_as_a_coarse_track(tmp_path):
    power_log, s = _session(tmp_path, repeats=False, end=False)
    log = read_flight(power_log)
    assert log.has_truth
    assert np.all(log.roll_deg == 0) and np.all(log.pitch_deg == 0)
    for i in (2, 5):
        # while hovering: the hover's average position and heading
        inside = (log.t_s > HOVER_START[i] + 0.1) & (log.t_s < HOVER_END[i] - 0.1)
        lat, lon = _geo(*HOVER_EN[i])
        np.testing.assert_allclose(log.lat_deg[inside], lat, atol=1e-12)
        np.testing.assert_allclose(log.lon_deg[inside], lon, atol=1e-12)
        np.testing.assert_allclose(log.yaw_deg[inside], HEADING[i], atol=1e-9)
        np.testing.assert_allclose(log.alt_m[inside], 39.98, atol=1e-9)
    # between hovers: interpolated (the true track flies straight from hover to hover)
    mid = int(np.argmin(np.abs(log.t_s - (HOVER_END[3] + HOVER_START[4]) / 2)))
    e, n, _ = _true_track(log.t_s[[mid]])
    want = _geo(float(e[0]), float(n[0]))
    assert (log.lat_deg[mid], log.lon_deg[mid]) == pytest.approx(want, abs=1e-8)
    # before the first hover: from the home point (on the ground, 4 s before the radio) up to it
    assert log.alt_m[0] == pytest.approx(0.5 + (39.98 - 0.5) * 4.0 / (HOVER_START[0] + 4.0))
    # the radio logs run on after the last hover; those rows have no position and are dropped
    assert log.t_s[-1] <= HOVER_END[-1] + 12.0 + 1e-6 < s["t"][-1]
    assert any("dropped" in note for note in log.notes)


def test_search_script_log_with_one_position_is_refused(tmp_path):
    power_log, _ = _session(tmp_path, duration_s=20.0, vehicle=_script_log(0), repeats=False, end=False)
    with pytest.raises(InputError, match=r"run_vehicle_log\.txt: .*1 position.*at least two"):
        read_flight(power_log)


def test_replay_cli_reads_a_real_format_session(tmp_path, capsys):
    power_log, _ = _session(tmp_path)
    assert main(["--flight", str(power_log), "--json", "--cell-m", "8", "--deadlines", "60,100"]) == 0
    captured = capsys.readouterr()
    rec = json.loads(captured.out)
    assert rec["flight"] == "run" and rec["truth"] is not None and len(rec["estimates"]) == 2
    assert rec["estimates"][-1]["bins"] > rec["estimates"][0]["bins"] > 0
    assert rec["notes"] and "note: run:" in captured.err


# -- 3./4. .mat time units and empty variables ---------------------------------------------------
N = 40


def _mat(path: Path, **over) -> Path:
    scipy_io = pytest.importorskip("scipy.io")
    lat, lon = _geo(*HOVER_EN[0])
    k = np.arange(N)
    var = {"mX": lon + k * 1e-5, "mY": lat + k * 1e-5, "mZ": np.full(N, 30.0), "mpower": np.full(N, -20.0),
           "mquality": np.full(N, 70.0), "mYaw": np.full(N, 10.0), "timestamp_power": 1000.0 + PERIOD * k}
    var.update(over)
    scipy_io.savemat(path, {k: v for k, v in var.items() if v is not None})
    return path


@pytest.mark.parametrize("scale, offset", [(1e3, 0.0), (1 / 86400, 739233.0)], ids=["ms", "datenum"])
def test_mat_timestamps_not_in_seconds_are_refused(tmp_path, scale, offset):
    ts = offset + (1000.0 + PERIOD * np.arange(N)) * scale
    with pytest.raises(InputError, match=r"units\.mat: variable timestamp_power: median step"):
        read_flight(_mat(tmp_path / "units.mat", timestamp_power=ts))


@pytest.mark.parametrize("over, needle", [
    ({"mquality": np.zeros(0)}, "variable mquality"),
    ({"mZ": np.zeros(0)}, "variable mZ"),
    ({"mYaw": np.zeros(0)}, "variable mYaw"),
    ({"timestamp_power": np.zeros(0)}, "variable timestamp_power"),
    ({k: np.zeros(0) for k in ("mX", "mY", "mZ", "mpower", "mquality", "mYaw", "timestamp_power")},
     "variable mY is empty"),
    ({k: np.zeros(0) for k in ("mX", "mY", "mZ", "mpower", "mquality", "mYaw")} | {"timestamp_power": None},
     "variable mY is empty"),
    ({"timestamp_power": np.array(["2023-12-13 16:15:49.1"] * N)}, "variable timestamp_power: not numeric"),
], ids=["quality", "altitude", "yaw", "timestamps", "all", "all-without-timestamps", "text-timestamps"])
def test_mat_empty_or_text_variables_are_refused(tmp_path, over, needle):
    with pytest.raises(InputError) as info:
        read_flight(_mat(tmp_path / "empty.mat", **over))
    assert "empty.mat" in str(info.value) and needle in str(info.value)


# -- 5. the sidecar's rover position --------------------------------------------------------------
CSV_HEADER = "t_s,lat_deg,lon_deg,alt_m,power_db,quality_db\n"


def _csv(path: Path, n: int = 5) -> Path:
    lat, lon = _geo(*HOVER_EN[0])
    path.write_text(CSV_HEADER + "".join(f"{k * PERIOD:.6f},{lat},{lon},30,-20,70\n" for k in range(n)))
    return path


@pytest.mark.parametrize("side, key", [
    ('{"rover_lat_deg": %(lon)r, "rover_lon_deg": %(lat)r}', "rover_lat_deg/rover_lon_deg"),
    ('{"rover_lat_deg": NaN, "rover_lon_deg": %(lon)r}', "rover_lat_deg"),
    ('{"rover_lat_deg": %(lat)r, "rover_lon_deg": 1e999}', "rover_lon_deg"),
    ('{"rover_lat_deg": [%(lat)r], "rover_lon_deg": %(lon)r}', "rover_lat_deg"),
    ('{"rover_lat_deg": "abc", "rover_lon_deg": %(lon)r}', "rover_lat_deg"),
    ('{"rover_lat_deg": true, "rover_lon_deg": %(lon)r}', "rover_lat_deg"),
    ('{"rover_lat_deg": %(lat)r}', "rover_lat_deg"),
    ('{"rover_lon_deg": %(lon)r, "team_id": 1}', "rover_lon_deg"),
], ids=["swapped", "nan", "inf", "list", "text", "bool", "only-lat", "only-lon"])
def test_bad_sidecar_rover_is_refused_naming_the_json_and_key(tmp_path, side, key):
    lat, lon = _geo(*ROVER_EN)
    path = _csv(tmp_path / "flight.csv")
    path.with_suffix(".json").write_text(side % {"lat": lat, "lon": lon})
    with pytest.raises(InputError) as info:
        read_flight(path)
    assert "flight.json" in str(info.value) and key in str(info.value)


# -- 6. causality: the full file against the file cut at the deadline, bit for bit ----------------
def _same_replay(full: Path, cut: Path, deadline: float) -> None:
    a = replay_flight(read_flight(full), FIELD, "bayes", None, (deadline,), 8.0)["estimates"]
    b = replay_flight(read_flight(cut), FIELD, "bayes", None, (deadline,), 8.0)["estimates"]
    assert a == b and a[0]["bins"] > 0


def test_csv_replay_at_a_non_integer_deadline_equals_the_cut_file(tmp_path):
    n = int(90 / PERIOD)
    t = np.arange(n) * PERIOD
    e, nn, _ = _true_track(t + 10.0)
    lat, lon, _ = FIELD.frame.to_geodetic(e, nn, np.zeros(n))
    power = -10.0 - 20.0 * np.log10(np.hypot(e - ROVER_EN[0], nn - ROVER_EN[1]) + 1.0)
    rows = [f"{t[k]:.6f},{lat[k]:.8f},{lon[k]:.8f},40,{power[k]:.4f},70\n" for k in range(n)]
    full = tmp_path / "full.csv"
    full.write_text(CSV_HEADER + "".join(rows))
    cut = tmp_path / "cut.csv"
    cut.write_text(CSV_HEADER + "".join(r for r, x in zip(rows, t) if x <= 60.5))
    _same_replay(full, cut, 60.5)  # the bin in progress at 60.5 s counts in both


def test_aerpaw_replay_at_a_non_integer_deadline_equals_the_cut_files(tmp_path):
    # 47.315 s is inside hover 3: its start is known only from the line that ends it (52.2 s), so
    # the rows since the last hover keep the last known position; and of the od run of two
    # repeats before it, the second shows only with the next line, after the deadline
    full, s = _session(tmp_path / "full")
    deadline = 47.315
    k = s["k_cut"]
    assert s["t"][k] < s["t"][k + 1] < deadline < s["t"][k + 2]
    cut = _cut(full, tmp_path / "cut", deadline)
    assert cut.read_text().splitlines()[-1].endswith("] *")
    a, b = read_flight(full).until(deadline), read_flight(cut)
    assert len(a) == len(b)
    for col in ("t_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg", "power_db", "quality_db"):
        np.testing.assert_array_equal(getattr(a, col), getattr(b, col), err_msg=col)
    _same_replay(full, cut, deadline)


def test_aerpaw_csv_vehicle_log_replay_equals_the_cut_files(tmp_path):
    # a vehicle row logged after the deadline must not move the rows before it
    rows = ["timestamp,lat,lon,alt,roll,pitch,yaw"]
    for k in range(0, 60, 3):
        e, nn, _ = _true_track(np.array([k + 10.0]))
        lat, lon = _geo(float(e[0]), float(nn[0]))
        rows.append(f"{_at(k + 0.4).isoformat(sep=' ')},{lat:.8f},{lon:.8f},40,1,-2,{(7 * k) % 360}")
    full, _ = _session(tmp_path / "full", duration_s=60.0, vehicle="\n".join(rows) + "\n", repeats=False, end=False)
    cut = _cut(full, tmp_path / "cut", 31.7)
    a, b = read_flight(full).until(31.7), read_flight(cut)
    np.testing.assert_array_equal(a.lat_deg, b.lat_deg)
    np.testing.assert_array_equal(a.yaw_deg, b.yaw_deg)
    _same_replay(full, cut, 31.7)


# -- 7. small checks --------------------------------------------------------------------------------
def test_replay_names_a_bad_deadline_and_cell(tmp_path, capsys):
    path = _csv(tmp_path / "flight.csv")
    assert main(["--flight", str(path), "--deadlines", "abc"]) == 2
    assert "--deadlines 'abc'" in capsys.readouterr().err
    for bad in ("nan", "inf"):
        assert main(["--flight", str(path), "--cell-m", bad]) == 2
        assert "--cell-m" in capsys.readouterr().err


@pytest.mark.parametrize("cell", [math.nan, math.inf])
def test_grid_refuses_a_non_finite_cell(cell):
    from search.estimators.bayes import grid_cells

    with pytest.raises(ConfigError, match="finite"):
        grid_cells(FIELD.rover_area, cell)


@pytest.mark.parametrize("kind, text", [("power", ""), ("quality", ""), ("vehicle", "timestamp,lat,lon,alt\n")])
def test_empty_aerpaw_log_is_named(tmp_path, kind, text):
    power_log, _ = _session(tmp_path, duration_s=20.0, vehicle=_csv_vehicle(20.0), repeats=False, end=False)
    (tmp_path / f"run_{kind}_log.txt").write_text(text)
    with pytest.raises(InputError, match=rf"run_{kind}_log\.txt"):
        read_flight(power_log)


def test_csv_with_a_byte_order_mark_reads(tmp_path):
    path = _csv(tmp_path / "bom.csv")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert len(read_flight(path)) == 5


def test_long_vehicle_log_gap_is_noted(tmp_path):
    rows = ["timestamp,lat,lon,alt"]
    lat, lon = _geo(*HOVER_EN[0])
    for k in [x * 0.5 for x in range(20)] + [30.0 + x * 0.5 for x in range(20)]:
        rows.append(f"{_at(k).isoformat(sep=' ')},{lat + k * 1e-6},{lon},40")
    power_log, _ = _session(tmp_path, duration_s=39.0, vehicle="\n".join(rows) + "\n", repeats=False, end=False)
    log = read_flight(power_log)
    assert len(log) == int(39.0 / PERIOD)  # noted, not dropped
    assert any("run_vehicle_log.txt:22: no vehicle position for 20.5 s" in note for note in log.notes)


@pytest.fixture
def machine_zone():
    """Set this process's time zone (TZ) for a test, and restore it."""
    old = os.environ.get("TZ")

    def set_zone(name: str) -> None:
        os.environ["TZ"] = name
        time.tzset()

    yield set_zone
    if old is None:
        os.environ.pop("TZ", None)
    else:
        os.environ["TZ"] = old
    time.tzset()


def test_unix_vehicle_log_against_wall_clock_radio_logs_is_explicit(tmp_path, machine_zone):
    # the radio logs read AERPAW's local wall clock (US Eastern, UTC-5 in December); the vehicle
    # log the same instants in UNIX seconds: with tz the result cannot depend on this machine's zone
    rows_iso, rows_unix = ["timestamp,lat,lon,alt"], ["timestamp,lat,lon,alt"]
    for k in range(0, 40, 2):
        e, nn, _ = _true_track(np.array([k + 10.0]))
        lat, lon = _geo(float(e[0]), float(nn[0]))
        wall = _at(float(k))
        unix = wall.replace(tzinfo=timezone(timedelta(hours=-5))).timestamp()
        rows_iso.append(f"{wall.isoformat(sep=' ')},{lat:.8f},{lon:.8f},40")
        rows_unix.append(f"{unix:.6f},{lat:.8f},{lon:.8f},40")
    plain = {"duration_s": 38.0, "repeats": False, "end": False}
    ref = read_flight(_session(tmp_path / "iso", vehicle="\n".join(rows_iso) + "\n", **plain)[0])
    unix_log = _session(tmp_path / "unix", vehicle="\n".join(rows_unix) + "\n", **plain)[0]
    for zone in ("Asia/Tokyo", "UTC"):
        machine_zone(zone)
        log = read_flight(unix_log, tz="America/New_York")
        np.testing.assert_array_equal(log.lat_deg, ref.lat_deg)
        assert not log.notes
    # without tz the machine's zone is assumed, and the notes say so
    machine_zone("America/New_York")
    log = read_flight(unix_log)
    np.testing.assert_array_equal(log.lat_deg, ref.lat_deg)
    assert any("time zone" in note for note in log.notes)
    with pytest.raises(ConfigError, match="Mars/Olympus"):
        read_flight(unix_log, tz="Mars/Olympus")
