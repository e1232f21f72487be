"""Baselines against the teams' published code (review of 2026-12-18; each failed before).

* ``nyu_early`` counts a step before it sizes it (k = m = 1 for the first), as the team's
  ``go_forward`` does; before, k and m were one lower and the annealed steps 11-13 % longer.
* ``nyu``: an out-of-bounds leg fixes only the coordinate it measured; the other follows the best
  observed point (before, both froze for the rest of the mission); a mission shorter than the
  sweeps still reports the best sample so far.
* ``uga`` flies its final circle once, after 180 s, when five estimates agree within 20 m
  (before: from the second sample on, at 113-183 s, and again at every 10 m move).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from search.field import Field
from search.mission import MissionConfig, run_mission
from search.strategies.nyu import early_step_m
from search.strategies.uga import HoverSample, UgaStrategy


def test_nyu_early_counts_each_step_before_sizing_it():
    res = run_mission(MissionConfig(strategy="nyu_early", profile="twin2023", fidelity="measurement", seed=1,
                                    rover="spot1", final_deadline_s=200.0, fast_deadline_s=100.0),
                      raise_strategy_errors=True)
    steps = res.strategy.steps
    assert len(steps) >= 5
    assert steps[0][:2] == (1, 1)
    for i, (k, m, step) in enumerate(steps):
        assert k == i + 1 and m >= 1
        assert step in (early_step_m(k, m), early_step_m(k, m, 0.5))
    # m restarts at 1 on a new heading, k never does
    assert any(m == 1 for _, m, _ in steps[1:])


def test_nyu_out_of_bounds_fixes_one_coordinate_and_the_other_follows_the_best_point():
    # a rover 2.5 m inside the UAV area's north edge: the check fires, the north coordinate comes
    # from the leg, the east one from the best observed point (it had frozen: 18.0 m final error)
    res = run_mission(MissionConfig(strategy="nyu", profile="twin2023", fidelity="measurement", seed=1,
                                    rover="35.72928760,-78.69787219", final_deadline_s=300.0,
                                    fast_deadline_s=150.0), raise_strategy_errors=True)
    s, f = res.strategy, res.field
    assert s.oob is not None and s.oob[0] == "north"
    k = int(np.argmax([p for _, _, p in s.observed]))
    best_e = s.observed[k][0]
    last = res.estimates[-1]
    e, n, _ = f.coordinate_to_enu(type(res.rover)(last.lat_deg, last.lon_deg, 0.0))
    assert e == pytest.approx(best_e, abs=0.01)          # follows the best point
    assert n == pytest.approx(s._fixed[1], abs=0.01)     # the leg's north coordinate
    re_, rn, _ = f.coordinate_to_enu(res.rover)
    assert math.hypot(e - re_, n - rn) < 10.0            # tolerance: the fit's 2 m past the edge plus GPS-free sampling


def test_nyu_reports_before_its_sweeps_end():
    res = run_mission(MissionConfig(strategy="nyu", profile="twin2023", fidelity="measurement", seed=1,
                                    rover="spot2", final_deadline_s=90.0, fast_deadline_s=90.0),
                      raise_strategy_errors=True)
    assert not res.record["fast"]["missing"] and not res.record["final"]["missing"]


def _uga_with_estimates(estimates, n_accepted=4):
    s = UgaStrategy(Field.load(), np.random.default_rng(0))
    s.samples = [HoverSample(float(i), 0.0, 0.0, 0.0, 0.0, True) for i in range(n_accepted)]
    s.estimates = list(estimates)
    return s


def test_uga_final_circle_waits_for_the_three_minutes_and_five_agreeing_estimates_and_flies_once():
    rng = np.random.default_rng(3)
    near = [(100.0 + a, 50.0 + b) for a, b in rng.uniform(-8, 8, (6, 2))]   # within 20 m of their centre
    s = _uga_with_estimates(near)
    assert s._settled(179.0) is None                    # before 180 s: no circle (it had started at 113 s)
    centre = s._settled(181.0)
    assert centre is not None and math.hypot(centre[0] - 100, centre[1] - 50) < 8
    s.circles.append(centre)
    assert s._settled(400.0) is None                    # once only
    assert _uga_with_estimates(near[:4])._settled(300.0) is None           # four estimates are not five
    spread = near[:4] + [(160.0, 50.0)]
    assert _uga_with_estimates(spread)._settled(300.0) is None              # one of five 50 m away
    assert _uga_with_estimates(near, n_accepted=1)._settled(300.0) is None  # no radio map yet
