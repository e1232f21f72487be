"""bench/channel_lost_by_speed.py: the lost fraction by speed and the hover/pass table, on a real flight."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from channel.flights import read_flight
from channel.validate import LOST_QUALITY_DB, MIN_ALT_M

__all__: list[str] = []

_SPEC = importlib.util.spec_from_file_location(
    "channel_lost_by_speed", Path(__file__).resolve().parents[1] / "bench" / "channel_lost_by_speed.py")
lbs = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(lbs)

FLIGHT = "testbed_team328_loc1"


@pytest.fixture(scope="module")
def flight_path(shared_data) -> Path:
    return shared_data / "afar2023" / "flights" / f"{FLIGHT}.csv"


def test_real_fractions_and_rows_match_a_direct_count(flight_path):
    """Every airborne row lands in one speed bin, and each bin's real lost fraction is the
    count of its rows under the lost threshold (np.histogram, independent of the script's
    digitize); the replayed fraction is a fraction."""
    f = read_flight(flight_path).subsample(4)
    rows = lbs.lost_by_speed([f], "testbed", seeds=1)
    air = f.track.up_m >= MIN_ALT_M
    speed = np.hypot(f.track.ve_mps, f.track.vn_mps)[air]
    lost = (f.quality_db < LOST_QUALITY_DB)[air]
    n_all, _ = np.histogram(speed, bins=lbs.SPEED_BINS_MPS)
    n_lost, _ = np.histogram(speed[lost], bins=lbs.SPEED_BINS_MPS)
    assert [r["rows"] for r in rows] == n_all.tolist()
    assert sum(r["rows"] for r in rows) == int(air.sum())  # no airborne row outside the bins
    for r, n, k in zip(rows, n_all, n_lost):
        if n:
            assert r["lost_real"] == pytest.approx(k / n)
            assert 0.0 <= r["lost_sim"] <= 1.0
        else:
            assert r["lost_real"] is None and r["lost_sim"] is None


def test_hover_vs_pass_cells_need_their_rows(flight_path):
    """A cell reports a fraction only with MIN_ROWS rows or more, and that fraction is the
    count over the cell's rows."""
    f = read_flight(flight_path)
    cells = lbs.hover_vs_pass([f])[FLIGHT]
    assert len(cells) == len(lbs.ELEVATION_BINS_DEG) - 1
    air = f.track.up_m >= MIN_ALT_M
    speed = np.hypot(f.track.ve_mps, f.track.vn_mps)
    el = f.geometry()["elevation_deg"]
    lost = f.quality_db < LOST_QUALITY_DB
    reported = 0
    for c in cells:
        in_bin = air & (el >= c["elevation_lo_deg"]) & (el < c["elevation_hi_deg"])
        for name, m in (("hover", in_bin & (speed < lbs.HOVER_MPS)), ("pass", in_bin & (speed >= lbs.PASS_MPS))):
            assert c[f"{name}_rows"] == int(m.sum())
            if m.sum() >= lbs.MIN_ROWS:
                assert c[f"{name}_lost"] == pytest.approx(lost[m].mean())
                reported += 1
            else:
                assert c[f"{name}_lost"] is None
    assert reported >= 4  # this flight has both hovers and passes at several elevations


def test_main_json(flight_path, capsys):
    assert lbs.main(["--flights", str(flight_path), "--seeds", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["profile"] == "testbed" and out["seeds"] == 1
    assert len(out["by_speed"]) == len(lbs.SPEED_BINS_MPS) - 1 and list(out["hover_vs_pass"]) == [FLIGHT]
    with pytest.raises(SystemExit):
        lbs.main(["--flights", str(flight_path), "--seeds", "0"])
