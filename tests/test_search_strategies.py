"""The 2023 teams' baselines (aerpaw, nyu_early, nyu, unt, uga): real missions and their pieces.

Missions fly the real channel (``twin2023``/``testbed`` profiles) at measurement fidelity, shortened
where a full 10 minutes is not needed (the strategy contract is the same; the deadlines move).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely

from search.errors import ConfigError
from search.field import Field
from search.mission import MissionConfig, run_mission
from search.strategies.nyu import RSS_AT_0M_DB, RSS_PER_M_DB, NyuStrategy, early_step_m
from search.strategies.uga import UgaStrategy, area_grid, lcb_estimate
from search.strategies.unt import (
    Rect,
    UntStrategy,
    buffered_means,
    next_quadrant,
    sweep_intersection,
)

# search seconds per strategy: enough for each to reach the part that makes its estimates
_DURATION_S = {"aerpaw": 90.0, "nyu_early": 90.0, "nyu": 150.0, "unt": 170.0, "uga": 120.0}


def _fly(strategy: str, rover: str = "spot1", profile: str = "twin2023", seed: int = 1, **kw):
    final = kw.pop("final_deadline_s", _DURATION_S[strategy])
    cfg = MissionConfig(strategy=strategy, rover=rover, profile=profile, seed=seed, fidelity="measurement",
                        fast_deadline_s=min(final, kw.pop("fast_deadline_s", final - 10.0)),
                        final_deadline_s=final, **kw)
    return run_mission(cfg, raise_strategy_errors=True)


@pytest.fixture(scope="module")
def field() -> Field:
    return Field.load()


@pytest.mark.parametrize("strategy", sorted(_DURATION_S))
@pytest.mark.parametrize("profile", ["twin2023", "testbed"])
def test_each_baseline_flies_without_violations_and_reports_both_estimates(strategy, profile, field):
    result = _fly(strategy, profile=profile, rover="spot3" if profile == "testbed" else "spot1")
    rec = result.record
    assert rec["violations"] == 0, rec["violation_log"]
    assert rec["strategy_error"] is None
    for key in ("fast", "final"):
        est = rec[key]
        assert not est["missing"], f"{strategy}: no {key} estimate"
        assert est["radius90_m"] > 0
        e, n, _ = field.to_enu(est["lat"], est["lon"])
        # the hill-climbs report where the UAV was; the others a point of the rover area
        area = field.rover_area if strategy in ("nyu", "unt", "uga") else field.rover_area.union(field.uav_area)
        assert area.buffer(1.0).covers(shapely.Point(e, n)), f"{strategy}: estimate off the field"


def _strip(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "timing_s"}


@pytest.mark.parametrize("strategy", ["unt", "uga", "nyu_early"])
def test_baselines_are_deterministic_for_a_seed(strategy):
    a = _fly(strategy, profile="testbed", seed=3, final_deadline_s=80.0)
    b = _fly(strategy, profile="testbed", seed=3, final_deadline_s=80.0)
    c = _fly(strategy, profile="testbed", seed=4, final_deadline_s=80.0)
    assert _strip(a.record) == _strip(b.record)
    assert a.log.rows == b.log.rows
    # another seed: another channel realisation
    assert not np.array_equal(a.log.arrays()["power_db"][:500], c.log.arrays()["power_db"][:500])


def test_unt_sweeps_recurse_and_find_a_twin_rover_inside_the_overlap():
    # twin2023 is free space and nearly noiseless: the sweeps should land within 10 m of spot 1
    result = _fly("unt", rover="spot1", final_deadline_s=400.0)
    sweeps = result.strategy.sweeps
    assert len(sweeps) >= 3
    areas = [(s["rect"].x1 - s["rect"].x0) * (s["rect"].y1 - s["rect"].y0) for s in sweeps]
    assert all(b == pytest.approx(a / 4, rel=1e-6) for a, b in itertools.pairwise(areas))
    assert result.record["final"]["error_m"] < 10.0


def test_unt_first_rectangle_is_the_overlap_of_the_two_areas(field):
    s = UntStrategy(field, np.random.default_rng(0))
    overlap = field.uav_area.intersection(field.rover_area)
    x0, y0, x1, y1 = overlap.bounds
    r = s.first_rect
    assert (r.x0, r.y0, r.x1, r.y1) == pytest.approx((x0 + 3, y0 + 3, x1 - 3, y1 - 3), abs=0.01)


def test_buffered_means_average_full_buffers_only(rng):
    rows = [(0.1 * i, *rng.normal(size=3), rng.normal(), 70.0) for i in range(21)]
    out = buffered_means(rows, 8)
    assert len(out) == 2   # 21 rows: two full buffers, the last 5 dropped
    a = np.asarray(rows)
    for k, (e, n, p) in enumerate(out):
        sl = slice(8 * k, 8 * k + 8)
        assert (e, n, p) == pytest.approx((a[sl, 1].mean(), a[sl, 2].mean(), a[sl, 4].mean()))
    assert buffered_means(rows[:7], 8) == []


def test_sweep_intersection_and_next_quadrant():
    best = {"south": (2.0, 0.0, 1.0), "north": (2.0, 10.0, 1.0), "west": (0.0, 7.0, 1.0), "east": (10.0, 7.0, 3.0)}
    assert sweep_intersection(best) == pytest.approx((2.0, 7.0))
    # slanted lines: the intersection of the two segments
    best = {"south": (0.0, 0.0, 0), "north": (10.0, 10.0, 0), "west": (0.0, 10.0, 0), "east": (10.0, 0.0, 0)}
    assert sweep_intersection(best) == pytest.approx((5.0, 5.0))
    assert sweep_intersection({"south": (0, 0, 0), "north": (0, 1, 0)}) is None
    q = next_quadrant(Rect(0, 0, 100, 60), (90.0, 5.0))
    assert (q.x0, q.y0, q.x1, q.y1) == (50.0, 0.0, 100.0, 30.0)


def test_nyu_early_step_schedule():
    assert early_step_m(0, 0) == 100.0                              # clipped at 100 m
    assert early_step_m(15, 0) == pytest.approx(20 * math.exp(-3) * 40)
    assert early_step_m(15, 5) == pytest.approx(20 * math.exp(-3) * 1.5 * 40)
    assert early_step_m(15, 0, 0.5) == pytest.approx(10 * math.exp(-3) * 40)
    assert early_step_m(60, 0) == 2.5                               # floor


def test_nyu_rss_to_distance_inverts_the_twin_law(field):
    s = NyuStrategy(field, np.random.default_rng(0))
    edge, alt, past = 215.0, 50.0, 60.0   # rover 60 m north of the edge
    rows = []
    for i, inside in enumerate(np.linspace(0.0, 100.0, 200)):
        d3 = math.hypot(past + inside, alt - 1.5)
        rows.append((0.2 * i, -80.0, edge - inside, alt, RSS_AT_0M_DB - RSS_PER_M_DB * d3, 72.0))
    assert s.rss_distance_past_edge(rows, edge, axis=1) == pytest.approx(past, abs=0.5)
    assert s.rss_distance_past_edge(rows[:3], edge, axis=1) is None


def test_nyu_finds_a_rover_outside_the_uav_area_with_its_out_of_bounds_check():
    result = _fly("nyu", rover="spot3", final_deadline_s=150.0)
    assert result.strategy.oob is not None and result.strategy.oob[0] == "north"
    assert result.record["final"]["error_m"] < 30.0   # twin: the regression was fitted there


def test_uga_grids_and_lcb_estimate(field):
    grid = area_grid(field.rover_area, 10.0)
    assert len(grid) == pytest.approx(field.rover_area.area / 100.0, rel=0.05)
    assert shapely.contains_xy(field.rover_area, grid[:, 0], grid[:, 1]).all()
    mean = -np.hypot(grid[:, 0] + 100, grid[:, 1] - 80) / 10
    std = np.full(len(grid), 0.5)
    std[np.argmax(mean)] = 50.0   # the best mean with a huge std is not the lower-bound maximiser
    e, n, r = lcb_estimate(mean, std, grid, radius_db=1.0, floor_m=5.0)
    assert math.hypot(e + 100, n - 80) < 20.0 and (e, n) != tuple(grid[np.argmax(mean)])
    assert r >= 5.0


def test_uga_samples_and_circle(field):
    result = _fly("uga", rover="spot1", final_deadline_s=420.0)
    s = result.strategy
    assert len(s.accepted) >= 10
    assert s.circles, "the estimates settled in the twin: a circle should have been flown"
    assert result.record["final"]["error_m"] < 25.0


@pytest.mark.parametrize("cls,opts,msg", [
    (UntStrategy, {"alt_m": "5"}, "alt_m"), (UntStrategy, {"bogus": "1"}, "unknown option"),
    (UgaStrategy, {"speed_mps": "30"}, "speed_mps"), (UgaStrategy, {"hover_s": "x"}, "not a number"),
    (NyuStrategy, {"alt_m": "200"}, "alt_m")])
def test_bad_options_are_refused(cls, opts, msg, field):
    with pytest.raises(ConfigError, match=msg):
        cls(field, np.random.default_rng(0), **opts)
