"""The safety checker: rejected commands, counted violations, the velocity fence, flagged missions."""

from __future__ import annotations

import pytest

from search.errors import SafetyViolation
from search.field import Field
from search.geo import VectorNED
from search.safety import SafetyChecker
from search.strategy import Strategy
from search.vehicle import Vehicle

from .test_search_mission import fly


@pytest.fixture(scope="module")
def afar() -> Field:
    return Field.load()


def test_pure_checks(afar):
    s = SafetyChecker(afar)
    here = (-100.0, 50.0, 30.0)
    assert s.goto_problem(here, (-150.0, 100.0, 30.0), 5.0) is None
    assert "outside the UAV area" in s.goto_problem(here, (50.0, 100.0, 30.0), 5.0)
    assert "altitude 15.0 m outside 20-110" in s.goto_problem(here, (-150.0, 100.0, 15.0), 5.0)
    assert "altitude 111.0 m" in s.goto_problem(here, (-150.0, 100.0, 111.0), 5.0)
    assert "over the 10 m/s limit" in s.goto_problem(here, (-150.0, 100.0, 30.0), 10.5)
    assert "over the 10 m/s limit" in s.velocity_problem(here, (8.0, 8.0, 0.0), None)
    assert "leaves the UAV area" in s.velocity_problem(here, (0.0, 5.0, 0.0), 60.0)
    assert "altitude after" in s.velocity_problem(here, (0.0, 0.0, -2.0), 10.0)
    assert s.takeoff_problem(30.0, airborne=False) is None
    assert "take-off altitude 10.0 m" in s.takeoff_problem(10.0, airborne=False)
    assert s.count == 0                       # asking is free


def test_home_on_the_fence_can_take_off_and_leave(afar):
    s = SafetyChecker(afar)
    assert s.goto_problem((0.0, 0.0, 30.0), (-50.0, 20.0, 30.0), 5.0) is None


def test_velocity_command_is_braked_before_the_fence_and_counted(afar):
    s = SafetyChecker(afar)
    v = Vehicle()
    v.takeoff(30.0)
    for _ in range(1000):
        v.step(0.03276)
    v.set_velocity(-8.0, 0.0, 0.0)            # due west, toward the west fence ~300 m away
    for _ in range(3000):
        v.step(0.03276)
        s.monitor(v, v.t_s, climbing=False)
    assert s.count == 1 and s.violations[0].command == "set_velocity"
    west = afar.uav_area.bounds[0]
    assert v.e > west - s.tolerance_m         # never crossed
    assert v.mode == "goto" and abs(v.ve) < 1e-6


class Rogue(Strategy):
    """Tries forbidden commands, catching each rejection, then reports."""

    name = "rogue"

    async def run(self, drone, mission):
        self.rejected = []
        for bad in (lambda: drone.takeoff(10),):
            try:
                await bad()
            except SafetyViolation as exc:
                self.rejected.append(str(exc))
        await drone.takeoff(30)
        start = drone.enu
        for bad in (lambda: drone.goto_coordinates(drone.position + VectorNED(0, 200)),       # east of the fence
                    lambda: drone.goto_coordinates(drone.position + VectorNED(-100, -50)),    # south of it
                    lambda: drone.goto_coordinates(drone.position + VectorNED(10, -10, 20)),  # 10 m altitude
                    lambda: drone.set_groundspeed(12),
                    lambda: drone.set_velocity(VectorNED(0, -11))):
            try:
                await bad()
            except SafetyViolation as exc:
                self.rejected.append(str(exc))
        self.unmoved = drone.enu == start
        self.can = drone.can_goto(drone.position + VectorNED(0, 200))
        c = drone.position
        mission.report_estimate(c.lat, c.lon, 50.0)


def test_rejected_commands_raise_count_and_flag_the_mission():
    result = fly(Rogue)
    rec = result.record
    strat = result.strategy
    assert len(strat.rejected) == 6
    assert "takeoff rejected" in strat.rejected[0]
    assert strat.unmoved and strat.can is False
    assert rec["violations"] == 6 and rec["flagged"]
    assert [v["command"] for v in rec["violation_log"]] == ["takeoff", "goto_coordinates", "goto_coordinates",
                                                             "goto_coordinates", "set_groundspeed", "set_velocity"]
    assert rec["strategy_error"] is None and not rec["final"]["missing"]


class Uncaught(Strategy):
    name = "uncaught"

    async def run(self, drone, mission):
        await drone.takeoff(30)
        await drone.goto_coordinates(drone.position + VectorNED(0, 500))


def test_an_uncaught_rejection_stops_the_strategy_but_not_the_mission():
    rec = fly(Uncaught).record
    assert rec["violations"] == 1 and rec["flagged"]
    assert rec["strategy_error"].startswith("SafetyViolation")
    assert rec["ended"] == "final deadline"


@pytest.mark.parametrize("rover", ["spot1", "spot2", "spot3"])
def test_the_aerpaw_baseline_flies_clean(rover):
    from search.strategies.aerpaw import AerpawStrategy

    rec = fly(AerpawStrategy, rover=rover).record
    assert rec["violations"] == 0 and rec["strategy_error"] is None
    assert not rec["fast"]["missing"] and not rec["final"]["missing"]
    # it homes in: the final estimate is much closer than home is (free-space stand-in; spot 3 lies
    # outside the UAV area, so the best point seen stays on the fence)
    assert rec["final"]["error_m"] < 80.0
