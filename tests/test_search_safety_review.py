"""Review fixes: the 20 m altitude floor is usable, non-finite commands are refused, and the
in-flight estimator scores every reading up to a deadline (the bins replay uses)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from search.errors import SafetyViolation
from search.estimators.binning import Binner, bin_samples
from search.estimators.online import OnlineEstimator
from search.field import Field
from search.geo import VectorNED
from search.mission import MissionConfig, MissionResult, run_mission
from search.safety import ALT_TOLERANCE_M, SafetyChecker
from search.strategy import Strategy

from .test_search_mission import fly

__all__: list[str] = []

PERIOD_S = 0.03276   # the sounder period: one reading per period in a mission


@pytest.fixture(scope="module")
def afar() -> Field:
    return Field.load()


# ---- 1. the 20 m floor ---------------------------------------------------------------------
@pytest.mark.parametrize("east_north", [(-3.0, -3.0), (-150.0, 80.0), (-297.0, 212.0)])
def test_round_tripped_band_edges_are_legal_targets(afar: Field, east_north: tuple[float, float]) -> None:
    """``to_coordinate(e, n, 20)`` comes back ~1e-9 m low; the band check must not refuse it."""
    s = SafetyChecker(afar)
    e, n = east_north
    start = (e + 1.0, n, 30.0)
    for alt in (afar.min_alt_m, afar.max_alt_m):
        target = afar.coordinate_to_enu(afar.to_coordinate(e, n, alt))
        assert s.goto_problem(start, target, 5.0) is None
    # the tolerance is round-off only: a centimetre out is still refused
    assert "outside 20-110" in s.goto_problem(start, (e, n, afar.min_alt_m - 0.01), 5.0)
    assert "outside 20-110" in s.goto_problem(start, (e, n, afar.max_alt_m + 0.01), 5.0)
    assert s.goto_problem(start, (e, n, afar.min_alt_m - 0.5 * ALT_TOLERANCE_M), 5.0) is None
    assert s.takeoff_problem(afar.min_alt_m - 0.5 * ALT_TOLERANCE_M, airborne=False) is None


def test_unt_at_the_20_m_floor_flies_clean() -> None:
    """``unt --option alt_m=20`` (accepted by check_flight_limits) is not a flagged mission."""
    rec = run_mission(MissionConfig(strategy="unt", fidelity="measurement", profile="free", seed=1,
                                    options={"alt_m": "20"}, final_deadline_s=40, fast_deadline_s=30)).record
    assert rec["violations"] == 0 and not rec["flagged"], rec["violation_log"]
    assert rec["path_m"] > 20.0           # the gotos at 20 m were accepted and flown


class FloorHover(Strategy):
    """Takes off to the floor, hovers, then commands a descent below it."""

    name = "floor-hover"

    async def run(self, drone, mission):
        await drone.takeoff(20)
        self.climbing_after_takeoff = drone.climbing
        await mission.sleep(20)
        self.climbing_after_hover = drone.climbing
        self.u_after_hover = drone.enu[2]
        await drone.set_velocity(VectorNED(0, 0, 1.0))     # down at 1 m/s: the monitor must still act


def test_the_climb_to_the_floor_is_not_flagged_but_the_floor_still_holds() -> None:
    res = fly(FloorHover, final_deadline_s=40, fast_deadline_s=30)
    s = res.strategy
    assert s.climbing_after_takeoff        # takeoff returned at 95 % (19 m), below the floor
    assert not s.climbing_after_hover and s.u_after_hover > 19.5
    log = res.record["violation_log"]
    # the only event is the later descent, braked before the floor
    assert [v["command"] for v in log] == ["set_velocity"], log
    assert log[0]["t_s"] > 28.0


class FarCorner(Strategy):
    """Flies at the 20 m floor to a hand-built ``Coordinate(lat, lon, 20)`` far from home."""

    name = "far-corner"

    async def run(self, drone, mission):
        from search.geo import Coordinate

        await drone.takeoff(30)
        corner = mission.field.to_coordinate(-297.0, 212.0, 0.0)
        self.target = Coordinate(corner.lat, corner.lon, 20.0)
        self.accepted = drone.can_goto(self.target)
        await drone.goto_coordinates(self.target)
        self.reached_u = drone.enu[2]


def test_a_hand_built_coordinate_at_the_floor_far_from_home_is_legal(afar: Field) -> None:
    """The band applies to a Coordinate's altitude above home: 365 m from home its ENU up is
    10 mm lower (the earth's curvature), which the 1-micrometre round-off slack refused."""
    from search.geo import Coordinate

    corner = afar.to_coordinate(-297.0, 212.0, 0.0)
    up = afar.coordinate_to_enu(Coordinate(corner.lat, corner.lon, 20.0))[2]
    assert 20.0 - up > 0.005                        # what made it a false violation
    res = fly(FarCorner, final_deadline_s=120, fast_deadline_s=60)
    assert res.strategy.accepted and res.record["violations"] == 0, res.record["violation_log"]
    assert res.strategy.reached_u == pytest.approx(up, abs=0.05)
    s = SafetyChecker(afar)                         # ENU alone keeps the round-off-only slack
    assert "outside 20-110" in s.goto_problem((-290.0, 212.0, 30.0), (-297.0, 212.0, up), 5.0)
    assert s.goto_problem((-290.0, 212.0, 30.0), (-297.0, 212.0, up), 5.0, alt_m=20.0) is None
    assert "outside 20-110" in s.goto_problem((-290.0, 212.0, 30.0), (-297.0, 212.0, up), 5.0, alt_m=19.99)


# ---- 2. non-finite command arguments -------------------------------------------------------
NAN, INF = float("nan"), float("inf")


def test_pure_checks_refuse_non_finite_values(afar: Field) -> None:
    s = SafetyChecker(afar)
    here = (-100.0, 50.0, 30.0)
    assert "finite" in s.velocity_problem(here, (NAN, 0.0, 0.0), None)
    assert "finite" in s.velocity_problem(here, (0.0, 0.0, INF), None)
    assert "finite" in s.velocity_problem(here, (1.0, 0.0, 0.0), NAN)
    assert "duration" in s.velocity_problem(here, (0.0, 0.0, 0.0), -1.0)
    assert "finite" in s.goto_problem(here, (NAN, 50.0, 30.0), 5.0)
    assert "finite" in s.goto_problem(here, (-100.0, 50.0, 30.0), NAN)
    assert "finite" in s.heading_problem(NAN)
    assert s.heading_problem(-90.0) is None and s.heading_problem(725.0) is None
    assert "finite" in s.takeoff_problem(NAN, airborne=False)
    assert s.velocity_problem(here, (1.0, 0.0, 0.0), 0.0) is None
    assert s.count == 0


class NonFinite(Strategy):
    """Tries non-finite and negative-duration commands, catching each rejection."""

    name = "non-finite"

    async def run(self, drone, mission):
        await drone.takeoff(40)
        self.rejected = []
        start = drone.enu
        for bad in (lambda: drone.set_velocity(VectorNED(NAN, 0, 0)),
                    lambda: drone.set_velocity(VectorNED(0, INF, 0), global_relative=False),
                    lambda: drone.set_velocity(VectorNED(0, 0, NAN)),
                    lambda: drone.set_velocity(VectorNED(1, 0, 0), duration=NAN),
                    lambda: drone.set_velocity(VectorNED(0, -10, 0), duration=-200),
                    lambda: drone.set_heading(NAN),
                    lambda: drone.goto_coordinates(drone.position + VectorNED(10, 0), target_heading=NAN),
                    lambda: drone.goto_coordinates(drone.position + VectorNED(10, 0), tolerance=NAN)):
            try:
                await bad()
                self.rejected.append(None)
            except SafetyViolation as exc:
                self.rejected.append(str(exc))
        await mission.sleep(5)
        self.moved = math.dist(drone.enu[:2], start[:2])   # horizontally: the climb to 40 m goes on
        self.end = drone.enu + (drone.heading,)


def test_non_finite_commands_are_refused_and_the_vehicle_stays_finite() -> None:
    res = fly(NonFinite, final_deadline_s=40, fast_deadline_s=30)
    s = res.strategy
    assert None not in s.rejected, s.rejected
    assert all("rejected by the safety checker" in r for r in s.rejected)
    assert all(math.isfinite(x) for x in s.end) and s.moved < 1.0
    rec = res.record
    assert rec["violations"] == len(s.rejected) and rec["flagged"]
    assert [v["command"] for v in rec["violation_log"]] == ["set_velocity"] * 5 + ["set_heading"] + \
        ["goto_coordinates"] * 2
    assert all(np.isfinite(r[:9]).all() for r in res.log.rows)


# ---- 3. the last bin before a deadline ------------------------------------------------------
def _regular_series(rng: np.random.Generator, seconds: float, t0: float = 0.0):
    t = t0 + PERIOD_S * np.arange(1, int(seconds / PERIOD_S) + 1)
    n = len(t)
    cols = [rng.normal(-100, 20, n), rng.normal(100, 20, n), rng.uniform(20, 60, n), rng.normal(0, 3, n),
            rng.normal(0, 3, n), rng.uniform(0, 360, n), rng.normal(-60, 5, n), rng.uniform(50, 73, n)]
    return t, cols


@pytest.mark.parametrize("period_s", [PERIOD_S, "auto"])
def test_early_closing_binner_equals_batch_on_regular_readings(rng, period_s) -> None:
    t, cols = _regular_series(rng, 30.0, t0=0.011)
    batch = bin_samples(t, *cols)
    b = Binner(period_s=period_s)
    stream = [x for i, ti in enumerate(t) for x in b.push(ti, *(c[i] for c in cols))]
    last = b.flush()
    if last is not None:
        stream.append(last)
    assert len(stream) == len(batch)
    for x, y in zip(stream, batch):
        assert x.t_s == y.t_s
        for k in ("east_m", "up_m", "yaw_deg", "n", "n_locked", "power_db", "quality_db", "power_unlocked_db"):
            assert getattr(x, k) == pytest.approx(getattr(y, k), nan_ok=True)


def test_a_bin_closes_with_its_last_reading(rng) -> None:
    """The estimator folds the [179, 180) bin in at the reading before 180 s, not after it."""
    t, cols = _regular_series(rng, 181.0)
    afar = Field.load()
    est = OnlineEstimator(afar.rover_area, "sim-free", cell_m=10.0)
    for i, ti in enumerate(t):
        if ti > 180.0:
            break
        est.add(ti, *(c[i] for c in cols))
    assert len(est.bins) == 180 and math.floor(est.bins[-1].t_s) == 179
    assert est.bins[-1].t_s == t[t < 180.0][-1]
    # the same bins replay uses at a 180 s deadline (every bin whose last reading is <= 180 s)
    batch = [b for b in bin_samples(t, *cols) if b.t_s <= 180.0]
    assert [b.t_s for b in est.bins] == [b.t_s for b in batch]


@pytest.fixture(scope="module")
def short_foxhunt() -> MissionResult:
    return run_mission(MissionConfig(strategy="foxhunt", rover="spot2", profile="testbed", seed=3,
                                     fidelity="measurement", fast_deadline_s=20.0, final_deadline_s=30.0))


def test_the_scored_estimate_includes_the_last_second_before_each_deadline(short_foxhunt) -> None:
    res = short_foxhunt
    bins = res.strategy.estimator.bins
    for key, dl in (("fast", 20.0), ("final", 30.0)):
        scored = res.record[key]
        assert not scored["missing"]
        # the estimate scored at the deadline came after the bin [dl - 1, dl) was folded in
        last = max(b.t_s for b in bins if b.t_s <= dl)
        assert math.floor(last) == dl - 1.0
        assert last - PERIOD_S < scored["t_s"] <= dl


def test_after_a_gap_push_closes_both_bins_and_add_loses_nothing() -> None:
    """A reading after a gap, just before a bin edge, completes the previous bin and its own."""
    row = (0.0, 0.0, 30.0, 0.0, 0.0, 0.0, -60.0, 70.0)
    times = (0.5, 0.5 + PERIOD_S, 1.99)            # gap, then the last reading of bin 1
    pushed, added = Binner(period_s=PERIOD_S), Binner(period_s=PERIOD_S)
    p = [[b.t_s for b in pushed.push(t, *row)] for t in times]
    a = [added.add(t, *row) for t in times]
    assert p == [[], [], [0.5 + PERIOD_S, 1.99]]
    # add() closes one bin per reading: bin 1 waits for the next reading, then closes
    assert [None if b is None else b.t_s for b in a] == [None, None, 0.5 + PERIOD_S]
    assert added.add(2.0 + PERIOD_S, *row).t_s == 1.99
