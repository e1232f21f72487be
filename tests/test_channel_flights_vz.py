"""The vertical speed of a flight file has no agreed sign: it is taken from the data.

The 2023 testbed logs record ArduPilot's NED vertical speed (positive down), the twin's and
foxhunt's own files positive up; before, a testbed climb was read as a descent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from channel.flights import read_flight, vertical_velocity

FLIGHTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "afar2023" / "flights"


def _climb(n: int = 400):
    t = np.arange(n) * 0.1
    alt = 20 + 10 * np.sin(t / 5)          # climbs and descends
    return t, alt, np.cos(t / 5) * 2       # its exact rate, up-positive


def test_up_down_and_ambiguous_vertical_speeds():
    t, alt, rate = _climb()
    rng = np.random.default_rng(0)
    noisy = rate + rng.normal(0, 0.3, rate.size)
    vu, how = vertical_velocity(noisy, alt, t)
    assert how == "up" and np.array_equal(vu, noisy)
    vu, how = vertical_velocity(-noisy, alt, t)
    assert how == "down" and np.array_equal(vu, noisy)
    # missing, partly missing, flat or uncorrelated: the altitude's smoothed rate
    for vz in (None, np.where(np.arange(t.size) == 7, np.nan, noisy), np.zeros_like(t),
               rng.normal(0, 1, t.size)):
        vu, how = vertical_velocity(vz, alt, t)
        assert how == "from_alt"
        assert np.corrcoef(vu, rate)[0, 1] > 0.99
    vu, how = vertical_velocity(noisy, np.full_like(t, 30.0), t)   # a level flight cannot tell
    assert how == "from_alt" and np.all(vu == 0)


def test_flight_files_get_upward_vertical_velocity_whatever_their_convention(tmp_path):
    t, alt, rate = _climb()
    rows = ["t_s,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,vz_mps"]
    for ti, a, v in zip(t, alt, rate):
        rows.append(f"{ti:.3f},35.7275,-78.6960,{a:.3f},0,0,0,{-v:.4f}")   # NED: positive down
    p = tmp_path / "ned.csv"
    p.write_text("\n".join(rows) + "\n")
    f = read_flight(p, rover=(35.7280, -78.6965))
    assert f.meta["vz_convention"] == "down"
    assert np.corrcoef(f.track.vu_mps, rate)[0, 1] > 0.99


@pytest.mark.skipif(not FLIGHTS.exists(), reason="the shared flights are not here")
def test_the_shared_flights_conventions():
    got = {p.stem: read_flight(p).meta["vz_convention"] for p in sorted(FLIGHTS.glob("*.csv"))}
    assert all(v == "down" for k, v in got.items() if k.startswith("testbed_")), got
    assert all(v == "up" for k, v in got.items() if k.startswith("twin_")), got
    f = read_flight(FLIGHTS / "testbed_team288_loc1.csv")
    climb = np.gradient(f.track.up_m, f.track.t_s)
    assert np.corrcoef(f.track.vu_mps, climb)[0, 1] > 0.9   # was -0.99
