"""Review fixes of the channel's inputs: the free-space baseline, flight columns, the rover
position, seeds and replay counts, and exact profile TOML round trips."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from channel import ConfigError, InputError, load_profile
from channel.cli import main
from channel.flights import Flight, read_flight
from channel.geometry import EnuFrame, Pose, PoseTrack
from channel.loo import free_space_baseline, leave_one_out
from channel.profile import profile_to_toml
from channel.replay import replay_flight
from channel.validate import validate_flights

__all__: list[str] = []

HEADER = "t_s,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,power_db,quality_db\n"
SIDECAR = {"rover_lat_deg": 35.7005, "rover_lon_deg": -78.69}


def _flight_csv(tmp_path: Path, n: int = 40, bad: tuple[int, str, str] | None = None) -> Path:
    """A small climbing flight with a sidecar; ``bad = (row, column, text)`` breaks one field."""
    cols = HEADER.strip().split(",")
    lines = []
    for i in range(n):
        vals = [f"{i * 0.03276:.5f}", "35.7", "-78.69", f"{20 + 0.1 * i:.1f}", "0", "0", "0", "-30", "70"]
        if bad is not None and bad[0] == i:
            vals[cols.index(bad[1])] = bad[2]
        lines.append(",".join(vals) + "\n")
    path = tmp_path / "f.csv"
    path.write_text(HEADER + "".join(lines))
    path.with_suffix(".json").write_text(json.dumps(SIDECAR))
    return path


def _overhead_flight(n: int = 400) -> Flight:
    """A UAV hovering 40 m above (2 m beside) the rover: elevation ~87 deg, ~19 dB SNR once fitted."""
    t = np.arange(n) * 0.03276
    track = PoseTrack(t, np.full(n, 2.0), np.zeros(n), np.full(n, 40.0))
    return Flight(Path("overhead.csv"), EnuFrame(35.7, -78.69), track, t * 0, t * 0, Pose(0, 0, 0, 1.5),
                  power_db=np.full(n, 20.0), quality_db=np.full(n, 70.0))


# 1. the free-space baseline has no loss of lock, near overhead included


def test_free_space_baseline_has_no_overhead_loss_of_lock() -> None:
    """The testbed profile's fitted overhead table must not leak into the baseline."""
    f = _overhead_flight()
    base = free_space_baseline(load_profile("testbed"), [f])
    assert base.receiver.overhead_elevation_deg == () and base.receiver.overhead_unlock == ()
    sim = replay_flight(f, base, seed=0)
    assert sim["elevation_deg"].min() > 80.0
    assert sim["locked"].all()  # before the fix ~8 % of these rows were off lock


# 2. non-finite measurements are refused with file, line and column


@pytest.mark.parametrize("column,text", [("power_db", "nan"), ("quality_db", "nan"), ("quality_db", "inf")])
def test_non_finite_measurement_is_an_input_error(tmp_path: Path, column: str, text: str) -> None:
    """NaN quality would count as locked and NaN power would turn the medians into NaN."""
    path = _flight_csv(tmp_path, bad=(1, column, text))
    with pytest.raises(InputError, match=rf"f\.csv:3: column {column}: '{text}' is not finite"):
        read_flight(path)


# 3. an explicit rover position gets the sidecar's checks


@pytest.mark.parametrize("rover", [(95.0, 0.0), (-90.5, 0.0), (0.0, 400.0), (0.0, -181.0), (math.nan, 0.0),
                                   (0.0, math.nan), (math.inf, 0.0)])
def test_bad_rover_position_is_an_input_error(tmp_path: Path, rover: tuple[float, float]) -> None:
    with pytest.raises(InputError, match=r"rover_(lat|lon)_deg"):
        read_flight(_flight_csv(tmp_path), rover=rover)


def test_good_rover_position_is_used(tmp_path: Path) -> None:
    f = read_flight(_flight_csv(tmp_path), rover=(35.7005, -78.69))
    assert f.rover_pose.north_m == pytest.approx(55.5, abs=0.5)


def test_cli_replay_refuses_a_nan_rover(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o.csv"
    argv = ["replay", "--flight", str(_flight_csv(tmp_path)), "--profile", "free", "--out", str(out),
            "--rover", "nan", "nan"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("foxhunt channel replay: error:") and "rover_lat_deg" in err and "\n" not in err
    assert not out.exists()  # no garbage written


# 4. seeds and replay counts: a clean error, not numpy's traceback


def test_negative_seed_and_zero_replays_are_config_errors(tmp_path: Path) -> None:
    f = read_flight(_flight_csv(tmp_path))
    with pytest.raises(ConfigError, match=r"seed = -1: must be an integer >= 0"):
        replay_flight(f, "free", -1)
    with pytest.raises(ConfigError, match=r"seed = -1"):
        validate_flights([f], "free", seed=-1)
    with pytest.raises(ConfigError, match=r"n_seeds = 0: must be an integer >= 1"):
        validate_flights([f], "free", n_seeds=0)
    # refused before the first (minutes-long) fold fit
    with pytest.raises(ConfigError, match=r"n_seeds = 0"):
        leave_one_out([f, f], n_seeds=0)
    with pytest.raises(ConfigError, match=r"seed = -2"):
        leave_one_out([f, f], seed=-2)


@pytest.mark.parametrize("command,extra,option", [
    ("replay", ["--profile", "free", "--seed", "-1", "--out", "{tmp}/o.csv"], "--seed"),
    ("fit", ["--seed", "-1", "--out", "{tmp}/p.toml"], "--seed"),
    ("validate", ["--profile", "free", "--seed", "-1"], "--seed"),
    ("validate", ["--profile", "free", "--n-seeds", "0"], "--n-seeds"),
    ("validate", ["--loo", "--n-seeds", "0"], "--n-seeds"),
    ("fit", ["--iterations", "-1", "--out", "{tmp}/p.toml"], "--iterations"),
    ("validate", ["--loo", "--iterations", "-2"], "--iterations"),
])
def test_cli_bad_seed_or_count_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str,
                                       extra: list[str], option: str) -> None:
    path = str(_flight_csv(tmp_path))
    flights = ["--flight", path] if command == "replay" else ["--flights", path, path]
    assert main([command, *flights, *(a.format(tmp=tmp_path) for a in extra)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"foxhunt channel {command}: error: {option} = ") and "\n" not in err


# 5. profile TOML round-trips exactly


def test_profile_toml_round_trips_exactly(tmp_path: Path) -> None:
    """Small rates must not be rounded to 0 (that turns an effect off) and the digest must survive."""
    prof = load_profile("testbed").replace(dropout={"rate_per_dps": 4e-7}, link={"tx_power_dbm": 1 / 3},
                                           fit={"noise_bin_db": np.float64(-39.7330001), "seed": 0})
    path = tmp_path / "p.toml"
    path.write_text(profile_to_toml(prof, header="exact"))
    back = load_profile(path)
    assert back.dropout.rate_per_dps == 4e-7 and back.link.tx_power_dbm == 1 / 3
    assert back.fit["noise_bin_db"] == -39.7330001
    assert back == prof and back.digest() == prof.digest()


@pytest.mark.parametrize("name", ["free", "twin2023", "testbed"])
def test_shipped_profiles_survive_a_save(tmp_path: Path, name: str) -> None:
    prof = load_profile(name)
    path = tmp_path / f"{name}.toml"
    path.write_text(profile_to_toml(prof))
    assert load_profile(path) == prof and load_profile(path).digest() == prof.digest()
