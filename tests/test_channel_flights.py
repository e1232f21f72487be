"""Flight reader errors, and the replay / fit / validate commands on real flights."""

from __future__ import annotations

import json

import numpy as np
import pytest

from channel import InputError
from channel.cli import main
from channel.flights import read_flight

HEADER = "t_s,time_local,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,speed_mps,vz_mps,power_db,quality_db\n"
ROW = "{t},2023-12-13T12:00:00,35.7273,-78.6962,{alt},0.1,-2.0,90.0,5.0,0.0,-10.0,70.0\n"
SIDECAR = {"rover_lat_deg": 35.72806709, "rover_lon_deg": -78.69730398, "rover_antenna_height_m": 1.5}


def _write(tmp_path, rows, header=HEADER, sidecar=SIDECAR, name="f.csv"):
    path = tmp_path / name
    path.write_text(header + "".join(rows))
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


def test_reads_a_small_flight(tmp_path):
    path = _write(tmp_path, [ROW.format(t=0.1 * k, alt=10 + k) for k in range(20)])
    f = read_flight(path)
    assert len(f) == 20 and f.power_db is not None
    assert f.rover_pose.up_m == 1.5 and f.rover_pose.north_m == pytest.approx(85.1, abs=0.5)
    # vz_mps is 0 throughout while the altitude climbs 10 m/s: its sign cannot be told from the
    # data, so the altitude's rate is used (channel.flights.vertical_velocity)
    assert f.meta["vz_convention"] == "from_alt"
    np.testing.assert_allclose(f.track.vu_mps, 10.0)


@pytest.mark.parametrize("rows,header,match", [
    ([ROW.format(t=0, alt=1), ROW.format(t=0.1, alt="x1")], HEADER, r"f\.csv:3: column alt_m: 'x1' is not a number"),
    ([ROW.format(t=0, alt=1), ROW.format(t=0, alt=1)], HEADER, r"f\.csv:3: t_s = 0\.0 does not increase"),
    ([ROW.format(t=0, alt=1), "0.1,2023,35.7\n"], HEADER, r"f\.csv:3: 3 fields, expected 12"),
    ([ROW.format(t=0, alt=1)] * 2, HEADER.replace("roll_deg", "roll"), r"f\.csv:1: missing column\(s\) roll_deg"),
    ([ROW.format(t=0, alt=1)], HEADER, r"need at least 2 data rows"),
    ([], "", r"empty file"),
])
def test_broken_flights_name_file_and_line(tmp_path, rows, header, match):
    with pytest.raises(InputError, match=match):
        read_flight(_write(tmp_path, rows, header=header))


def test_sidecar_errors(tmp_path):
    rows = [ROW.format(t=0.1 * k, alt=10) for k in range(3)]
    with pytest.raises(InputError, match=r"f\.json: sidecar with the rover position not found"):
        read_flight(_write(tmp_path, rows, sidecar=None))
    with pytest.raises(InputError, match=r"rover_lat_deg = 'north'"):
        read_flight(_write(tmp_path, rows, sidecar={"rover_lat_deg": "north", "rover_lon_deg": 1.0}))
    assert read_flight(_write(tmp_path, rows, sidecar=None, name="g.csv"), rover=(35.728, -78.697)).rover_pose.up_m == 1.5


def test_replay_reads_trajectory_columns_only(tmp_path, shared_data):
    src = shared_data / "afar2023" / "flights" / "testbed_team328_loc1.csv"
    lines = src.read_text().splitlines()[:1500]
    full = _write(tmp_path, [ln + "\n" for ln in lines[1:]], header=lines[0] + "\n",
                  sidecar=json.loads(src.with_suffix(".json").read_text()), name="full.csv")
    cols = lines[0].split(",")[:-2]
    bare = _write(tmp_path, [",".join(ln.split(",")[:-2]) + "\n" for ln in lines[1:]], header=",".join(cols) + "\n",
                  sidecar=json.loads(src.with_suffix(".json").read_text()), name="bare.csv")
    outs = []
    for path in (full, bare):
        out = tmp_path / f"out_{path.stem}.csv"
        assert main(["replay", "--flight", str(path), "--profile", "testbed", "--seed", "3", "--out", str(out)]) == 0
        outs.append(out.read_text())
    assert outs[0] == outs[1]
    rows = outs[0].splitlines()
    assert rows[0] == "t_s,power_db,quality_db" and len(rows) == len(lines)
    assert rows[5].split(",")[0] == lines[5].split(",")[0]


def test_cli_profiles_show_and_errors(tmp_path, capsys):
    assert main(["profiles", "--json"]) == 0
    names = [p["name"] for p in json.loads(capsys.readouterr().out)]
    assert {"free", "twin2023", "testbed"} <= set(names)
    assert main(["show", "twin2023"]) == 0
    assert 'name = "twin2023"' in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[noise]\nenabled = 3\n")
    assert main(["show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "[noise] enabled" in err
    assert main(["replay", "--flight", str(tmp_path / "none.csv"), "--profile", "free", "--out", str(tmp_path / "o.csv")]) == 2


def test_fit_and_validate_commands(tmp_path, shared_data, capsys):
    """A quick fit on two real flights (their first 5000 rows, one censoring iteration) writes a
    loadable profile that records its command, and validate reports per-flight and pooled metrics
    as JSON, with plots."""
    flights = [str(_truncated(tmp_path, shared_data, f"testbed_team{n}", 5000)) for n in ("328_loc1", "328_loc2")]
    out = tmp_path / "fitted.toml"
    assert main(["fit", "--flights", *flights, "--out", str(out), "--iterations", "1"]) == 0
    from channel import load_profile

    prof = load_profile(out)
    assert prof.source.startswith("foxhunt channel fit --flights") and prof.noise.enabled
    assert len(prof.antenna.airframe_gain_db) == len(prof.antenna.airframe_elevation_deg)
    capsys.readouterr()
    plots = tmp_path / "plots"
    assert main(["validate", "--flights", flights[0], "--profile", str(out), "--n-seeds", "1", "--json",
                 "--plot", str(plots)]) == 0
    res = json.loads(capsys.readouterr().out)
    m = res["flights"]["testbed_team328_loc1"]
    for key in ("rmse_elevation_db", "rmse_distance_db", "lost_fraction_real", "lost_fraction_sim",
                "quality_ks", "fluctuation_1s_real_db", "fluctuation_1s_sim_db"):
        assert np.isfinite(m[key])
    assert m["rmse_elevation_db"] < 10.0  # fitted on this flight: a loose sanity bound
    assert (plots / "testbed_team328_loc1.png").stat().st_size > 1000


def _truncated(tmp_path, shared_data, name, rows):
    src = shared_data / "afar2023" / "flights" / f"{name}.csv"
    lines = src.read_text().splitlines()[: rows + 1]
    return _write(tmp_path, [ln + "\n" for ln in lines[1:]], header=lines[0] + "\n",
                  sidecar=json.loads(src.with_suffix(".json").read_text()), name=f"{name}.csv")


def test_validate_leave_one_out_command(tmp_path, shared_data, capsys):
    """`validate --loo` on two truncated real flights: each is replayed with a profile fitted on
    the other, next to a free-space baseline fitted the same way; the JSON has both per flight,
    pooled and as means, and the free-space baseline (no dropouts, no loss of lock, flights within
    ~250 m) loses under 5 % of the rows while the real flights lose more."""
    paths = [str(_truncated(tmp_path, shared_data, n, 4000)) for n in ("testbed_team328_loc1", "testbed_team328_loc2")]
    assert main(["validate", "--loo", "--flights", *paths, "--iterations", "1", "--n-seeds", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["mode"] == "leave-one-out" and set(res["flights"]) == {"testbed_team328_loc1", "testbed_team328_loc2"}
    for part in (res, res["free_space"]):
        for m in list(part["flights"].values()) + [part["overall"]]:
            for key in ("rmse_elevation_db", "rmse_distance_db", "rmse_elevation_locked_db", "quality_ks",
                        "lost_fraction_sim", "fluctuation_1s_real_db"):
                assert np.isfinite(m[key]), key
        assert np.isfinite(part["summary"]["mean_rmse_elevation_db"])
    assert res["free_space"]["overall"]["lost_fraction_sim"] < 0.05 < res["overall"]["lost_fraction_real"]
    assert set(res["fits"]) == set(res["flights"])
