"""Mission rules, clock, deadlines, scoring, virtual time and determinism.

Most tests fly against a tiny free-space stand-in link (exact, cheap, independent of the channel
package's tuning); the real ``channel.Link`` flies in the integration tests at the end.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from search.errors import ConfigError, StrategyError
from search.field import Field
from search.geo import VectorNED
from search.mission import MissionConfig, resolve_rover, run_mission
from search.strategy import MeasurementRecord, Strategy


class FreeSpaceLink:
    """Stand-in for channel.Link (tests only): free-space power + 1 dB Gaussian noise, always locked."""

    def __init__(self, tx_pose, rng):
        self.tx = np.array([tx_pose.east_m, tx_pose.north_m, tx_pose.up_m])
        self.rng = rng

    def measure_many(self, a):
        d = np.sqrt((a["east_m"] - self.tx[0]) ** 2 + (a["north_m"] - self.tx[1]) ** 2 + (a["up_m"] - self.tx[2]) ** 2)
        power = -20 * np.log10(np.maximum(d, 1.0)) - 10.0 + self.rng.normal(0.0, 1.0, d.size)
        return {"power_db": power, "quality_db": np.full(d.size, 72.0), "snr_db": np.full(d.size, 30.0),
                "locked": np.ones(d.size, bool)}


def free_space(profile_name, rover_pose, rng, sounder):
    return FreeSpaceLink(rover_pose, rng), None


def fly(strategy_cls, *, rover="spot1", seed=1, fidelity="measurement", **kw):
    cfg = MissionConfig(strategy=strategy_cls.name, rover=rover, seed=seed, fidelity=fidelity, profile="free", **kw)
    return run_mission(cfg, strategy_cls=strategy_cls, link_factory=free_space)


class Reporter(Strategy):
    """Takes off, then reports at given search times (lat/lon offsets from the rover in metres)."""

    name = "reporter"
    plan: list[tuple[float, float, float]] = []     # (t_s, east offset, north offset)
    rover = "spot1"

    async def run(self, drone, mission):
        await drone.takeoff(25)
        # a test strategy that knows the truth on purpose (strategies are given no spots)
        rover = Field.load(None).spot(self.rover)
        for t, de, dn in self.plan:
            await mission.sleep(max(0.0, t - mission.t_s))
            c = rover + VectorNED(dn, de)
            mission.report_estimate(c.lat, c.lon, 10.0)


def reporter(plan):
    return type("R", (Reporter,), {"plan": plan})


def test_score_is_the_horizontal_error_at_each_deadline():
    result = fly(reporter([(20.0, 30.0, 40.0), (300.0, 3.0, -4.0)]))
    rec = result.record
    assert rec["fast"]["error_m"] == pytest.approx(50.0, abs=0.01)
    assert rec["final"]["error_m"] == pytest.approx(5.0, abs=0.01)
    assert rec["fast"]["t_s"] == pytest.approx(20.0, abs=0.04)
    assert rec["violations"] == 0 and not rec["flagged"]
    assert rec["ended"] == "final deadline" and rec["search_time_s"] >= 600.0
    assert rec["measurements"] == rec["periods"] == math.ceil(600.0 / 0.03276)


def test_an_estimate_after_the_fast_deadline_does_not_count_for_it():
    rec = fly(reporter([(170.0, 10.0, 0.0), (185.0, 0.0, 0.0)])).record
    assert rec["fast"]["error_m"] == pytest.approx(10.0, abs=0.01)
    assert rec["final"]["error_m"] == pytest.approx(0.0, abs=0.01)


def test_missing_estimates_score_as_missing():
    rec = fly(reporter([])).record
    assert rec["fast"]["missing"] and rec["final"]["missing"]
    assert rec["fast"]["error_m"] is None
    late = fly(reporter([(400.0, 0.0, 20.0)])).record
    assert late["fast"]["missing"] and late["final"]["error_m"] == pytest.approx(20.0, abs=0.01)


class LateTakeoff(Strategy):
    name = "late"
    wait_s = 10.0

    async def run(self, drone, mission):
        await mission.sleep(self.wait_s)
        assert mission.t_s == 0.0                  # the search clock has not started
        await drone.takeoff(30)
        self.takeoff_clock = mission.t_s           # after the climb
        c = drone.position
        mission.report_estimate(c.lat, c.lon, 1.0)


def test_search_clock_starts_at_the_takeoff_command():
    result = fly(LateTakeoff)
    rec = result.record
    assert rec["takeoff_at_s"] == pytest.approx(10.0, abs=0.04)
    assert rec["duration_s"] == pytest.approx(610.0, abs=0.07)   # both ends fall on period boundaries
    assert 12.0 < result.strategy.takeoff_clock < 20.0     # the climb time, on the search clock
    assert not rec["final"]["missing"]


def test_no_takeoff_within_30_s_ends_the_mission():
    rec = fly(type("L", (LateTakeoff,), {"wait_s": 40.0})).record
    assert rec["ended"] == "no take-off"
    assert rec["fast"]["missing"] and rec["final"]["missing"]
    assert rec["duration_s"] == pytest.approx(30.0, abs=0.04)


class Recorder(Strategy):
    """Flies a leg and checks what on_measurement sees against the drone."""

    name = "recorder"

    def __init__(self, field, rng, **options):
        super().__init__(field, rng, **options)
        self.records: list[MeasurementRecord] = []
        self.mismatch = 0.0
        self.drone = None
        self.mission = None

    async def run(self, drone, mission):
        self.drone, self.mission = drone, mission
        await drone.takeoff(30)
        await drone.goto_coordinates(drone.position + VectorNED(60, -60), tolerance=1)
        await mission.sleep(3)

    def on_measurement(self, m):
        self.records.append(m)
        if self.drone is not None:
            e, n, u = self.drone.enu
            self.mismatch = max(self.mismatch, abs(e - m.east_m), abs(n - m.north_m), abs(u - m.up_m),
                                abs(self.mission.t_s - m.t_s))


def test_measurements_arrive_every_period_with_the_state_of_their_time():
    result = fly(Recorder)
    recs = result.strategy.records
    assert len(recs) == result.record["measurements"]
    t = np.array([r.t_s for r in recs])
    steps = np.diff(t[t > 0])
    assert steps == pytest.approx(0.03276, abs=1e-9)          # ~30.5 Hz
    assert [r.period for r in recs] == list(range(len(recs)))
    assert result.strategy.mismatch == 0.0                    # drone and clock read as of the measurement
    top = max(r.up_m for r in recs)
    assert 0.95 * 30.0 <= top <= 30.0        # takeoff returns at 95 %; the goto keeps that altitude
    assert max(r.speed_mps for r in recs) <= 5.0 + 1e-9       # default cruise speed
    c = recs[-1].position
    assert (c.lat, c.lon) == (recs[-1].lat_deg, recs[-1].lon_deg)


class AsyncioSleeper(Strategy):
    name = "asyncio"

    async def run(self, drone, mission):
        await drone.takeoff(30)
        await asyncio.sleep(1)


class Crasher(Strategy):
    name = "crasher"

    async def run(self, drone, mission):
        await drone.takeoff(30)
        c = drone.position
        mission.report_estimate(c.lat, c.lon, 5.0)
        await mission.sleep(5)
        raise RuntimeError("boom")


class Spinner(Strategy):
    name = "spinner"

    async def run(self, drone, mission):
        await drone.takeoff(30)
        while True:
            await drone.set_heading(drone.heading)


@pytest.mark.parametrize("cls, message", [(AsyncioSleeper, "VirtualTimeError: a strategy awaited"),
                                          (Crasher, "RuntimeError: boom"),
                                          (Spinner, "VirtualTimeError: strategy resumed")])
def test_strategy_failures_are_recorded_and_the_mission_goes_on(cls, message):
    rec = fly(cls).record
    assert rec["strategy_error"].startswith(message)
    assert rec["ended"] == "final deadline"
    if cls is Crasher:
        assert not rec["final"]["missing"]


def test_raise_strategy_errors_for_debugging():
    with pytest.raises(RuntimeError, match="boom"):
        run_mission(MissionConfig(strategy="crasher", rover="spot1", fidelity="measurement"), strategy_cls=Crasher,
                    link_factory=free_space, raise_strategy_errors=True)


def test_same_seed_same_record_and_other_seed_differs():
    from search.strategies.aerpaw import AerpawStrategy

    a = fly(AerpawStrategy, seed=7, rover="spot2")
    b = fly(AerpawStrategy, seed=7, rover="spot2")
    c = fly(AerpawStrategy, seed=8, rover="spot2")
    assert a.record == b.record and a.log.rows == b.log.rows
    assert a.log.rows != c.log.rows


def test_rover_resolution_and_refusals():
    f = Field.load()
    c, label = resolve_rover(f, "35.7290,-78.6985")
    assert label == "custom" and c.lat == 35.729
    assert resolve_rover(f, "spot_3")[1] == "spot3"
    for bad, msg in [("spot7", "no hiding spot"), ("35.0,-78.0", "outside the rover area"), ("a,b", "LAT,LON"),
                     ("95,0", "out of range")]:
        with pytest.raises(ConfigError, match=msg):
            resolve_rover(f, bad)


@pytest.mark.parametrize("kw, msg", [({"seed": -1}, "seed"), ({"fidelity": "rf"}, "fidelity"),
                                     ({"receiver_mode": "gnu"}, "receiver_mode"),
                                     ({"fast_deadline_s": 700.0}, "deadlines")])
def test_config_refused_before_anything_starts(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        run_mission(MissionConfig(strategy="aerpaw", **kw), link_factory=free_space)


def test_unknown_strategy_is_refused():
    with pytest.raises(StrategyError, match="unknown strategy 'nope'"):
        run_mission(MissionConfig(strategy="nope"), link_factory=free_space)
    with pytest.raises(StrategyError, match="cannot import"):
        run_mission(MissionConfig(strategy="no_such_module:X"), link_factory=free_space)
    with pytest.raises(StrategyError, match="not a subclass"):
        run_mission(MissionConfig(strategy="search.geo:Coordinate"), link_factory=free_space)


def test_strategy_by_module_path_and_options():
    result = run_mission(MissionConfig(strategy="search.strategies.aerpaw:AerpawStrategy", rover="spot1",
                                       fidelity="measurement", options={"alt_m": "40", "leg_m": "30"}),
                         link_factory=free_space)
    assert result.strategy.alt_m == 40.0 and result.strategy.leg_m == 30.0
    assert result.record["strategy_class"] == "search.strategies.aerpaw:AerpawStrategy"
    for opts, msg in [({"alt_m": "15"}, "alt_m=15.0 outside 20-110"), ({"alt_m": "120"}, "outside"),
                      ({"speed_mps": "12"}, "over the 10 m/s"), ({"bogus": "1"}, "unknown option")]:
        with pytest.raises(ConfigError, match=msg):
            run_mission(MissionConfig(strategy="aerpaw", fidelity="measurement", options=opts), link_factory=free_space)


# ---- the real channel ----------------------------------------------------------------------

def test_real_channel_measurement_mission_is_deterministic():
    cfg = MissionConfig(strategy="aerpaw", rover="spot1", profile="twin2023", seed=3, fidelity="measurement")
    a, b = run_mission(cfg), run_mission(cfg)
    assert a.record == b.record
    assert a.record["measurements"] > 18000 and a.record["violations"] == 0
    assert not a.record["final"]["missing"]


def test_real_iq_chain_short_mission():
    cfg = MissionConfig(strategy="aerpaw", rover="spot1", profile="twin2023", seed=3, fidelity="iq",
                        receiver_mode="aerpaw", fast_deadline_s=4.0, final_deadline_s=8.0)
    a = run_mission(cfg)
    rec = a.record
    assert rec["fidelity"] == "iq" and rec["receiver_mode"] == "aerpaw"
    assert rec["measurements"] >= rec["periods"] - 2        # one per period, the receiver may lag one
    assert rec["locked_fraction"] > 0.5
    assert {"chain_tx", "chain_channel", "chain_rx"} <= set(a.timing_s)
    assert run_mission(cfg).record == rec


def test_a_non_async_run_or_a_failing_constructor_is_refused():
    class Sync(Strategy):
        name = "sync"

        def run(self, drone, mission):
            return None

    class Broken(Strategy):
        name = "broken"

        def __init__(self, field, rng, **options):
            raise KeyError("model file")

    with pytest.raises(StrategyError, match="must be an 'async def'"):
        fly(Sync)
    with pytest.raises(StrategyError, match="construction failed"):
        fly(Broken)
