"""Review 9 of the 2023 baselines: the 0.2 s sampler, UNT on a rotated field, NYU/UGA on a non-convex fence.

Missions fly the real channel at measurement fidelity, shortened where the full 10 minutes is not
needed. Fields other than AFAR's are written to GeoJSON around the AFAR home point: the AFAR field
rotated about home, and an L-shaped UAV area (its notch is where a straight leg leaves the fence).
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from search.errors import SafetyViolation
from search.estimators.sampling import Sampler
from search.field import Field
from search.mission import MissionConfig, run_mission
from search.safety import SafetyChecker
from search.strategies.nyu import NyuStrategy
from search.strategies.uga import UgaStrategy
from search.strategies.unt import UntStrategy

SOUNDER_PERIOD_S = 65520 / 2e6   # 32.76 ms
L_UAV = [(0, 0), (-300, 0), (-300, 300), (-150, 300), (-150, 150), (0, 150)]   # notch: e > -150, n > 150
L_ROVER = [(-290, 10), (-10, 10), (-10, 290), (-290, 290)]


def _write_field(path, uav, rover) -> str:
    """A GeoJSON field with ENU polygons (metres) around the AFAR home point."""
    afar = Field.load()

    def ring(pts):
        out = []
        for e, n in pts:
            c = afar.to_coordinate(e, n, 0.0)
            out.append([c.lon, c.lat])
        return out + [out[0]]

    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "uav_area"}, "geometry": {"type": "Polygon", "coordinates": [ring(uav)]}},
        {"type": "Feature", "properties": {"name": "rover_area"},
         "geometry": {"type": "Polygon", "coordinates": [ring(rover)]}},
        {"type": "Feature", "properties": {"name": "home"},
         "geometry": {"type": "Point", "coordinates": [afar.home.lon, afar.home.lat]}}]}
    path.write_text(json.dumps(doc))
    return str(path)


def _rotated_afar(path, deg: float) -> str:
    afar = Field.load()
    a = math.radians(deg)

    def rot(poly):
        return [(x * math.cos(a) - y * math.sin(a), x * math.sin(a) + y * math.cos(a))
                for x, y in list(poly.exterior.coords)[:-1]]

    return _write_field(path, rot(afar.uav_area), rot(afar.rover_area))


@pytest.fixture(scope="module")
def lshape(tmp_path_factory) -> str:
    return _write_field(tmp_path_factory.mktemp("fields") / "lshape.geojson", L_UAV, L_ROVER)


@pytest.fixture(scope="module")
def rot30(tmp_path_factory) -> str:
    return _rotated_afar(tmp_path_factory.mktemp("fields") / "rot30.geojson", 30.0)


def _readings(times):
    return [SimpleNamespace(t_s=float(t), east_m=0.0, north_m=0.0, up_m=30.0, power_db=0.0, quality_db=0.0)
            for t in times]


def _kept(sampler: Sampler, times) -> np.ndarray:
    sampler.open()
    for m in _readings(times):
        sampler.add(m)
    return np.array([r[0] for r in sampler.close()])


# -- bug 1: "a sample every 0.2 s" -----------------------------------------------------------
def test_sampler_keeps_every_s_on_average_on_the_sounder_grid():
    t = _kept(Sampler(every_s=0.2), np.arange(3000) * SOUNDER_PERIOD_S)
    dt = np.diff(t)
    assert dt.mean() == pytest.approx(0.2, abs=1e-3)   # was 0.2293 s (always 7 periods)
    assert dt.min() >= 0.2 - SOUNDER_PERIOD_S and dt.max() <= 0.2 + SOUNDER_PERIOD_S
    assert 8 * dt.mean() == pytest.approx(1.6, abs=0.01)   # UNT's buffer of 8 spans 1.6 s


def test_sampler_restarts_its_schedule_after_a_pause_without_a_burst():
    grid = np.arange(3000) * SOUNDER_PERIOD_S
    times = np.concatenate([grid[grid < 10.0], grid[grid >= 13.0]])   # no readings for 3 s
    t = _kept(Sampler(every_s=0.2), times)
    dt = np.diff(t)
    assert dt.min() >= 0.2 - SOUNDER_PERIOD_S, "catch-up burst after the pause"
    assert t[t >= 13.0][0] == pytest.approx(times[times >= 13.0][0])   # the first reading after it is kept
    after = np.diff(t[t >= 13.0])
    assert after.mean() == pytest.approx(0.2, abs=2e-3)
    # without decimation every reading is kept
    assert len(_kept(Sampler(), times)) == len(times)


def test_unt_sweep_samples_every_0p2_s_in_a_mission():
    sides = []

    class Probe(UntStrategy):
        async def _sweep(self, drone, rect):
            close = self.sampler.close

            def spy():
                rows = close()
                sides.append(rows)
                return rows

            self.sampler.close = spy
            return await super()._sweep(drone, rect)

    run_mission(MissionConfig(strategy="unt", fidelity="measurement", seed=0, profile="twin2023",
                              final_deadline_s=100.0, fast_deadline_s=100.0), strategy_cls=Probe)
    side = max(sides, key=len)
    dt = np.diff([r[0] for r in side])
    assert len(side) > 100
    assert dt.mean() == pytest.approx(0.2, abs=2e-3)


# -- bug 2: UNT on a rotated field ------------------------------------------------------------
def test_unt_pulls_the_sweep_corners_of_a_rotated_field_into_the_fence(rot30):
    field = Field.load(rot30)
    s = UntStrategy(field, np.random.default_rng(0))
    corners = s.first_rect.corners
    assert not any(s._fence.covers(shapely.Point(*c)) for c in corners)   # the box's corners: all outside
    for c in corners:
        e, n = s._waypoint(*c)
        assert s._fence.covers(shapely.Point(e, n))
    # on the AFAR field the corners are flown as they are
    afar = UntStrategy(Field.load(), np.random.default_rng(0))
    assert [afar._waypoint(*c) for c in afar.first_rect.corners] == afar.first_rect.corners


def test_unt_fallback_reports_the_overlaps_centre_without_buffers(rot30):
    field = Field.load(rot30)
    s = UntStrategy(field, np.random.default_rng(0))
    s.sampler.open()
    reports = []
    s._fallback_report(SimpleNamespace(report_estimate=lambda lat, lon, r: reports.append((lat, lon, r))))
    assert len(reports) == 1
    e, n, _ = field.to_enu(reports[0][0], reports[0][1])
    assert field.uav_area.intersection(field.rover_area).covers(shapely.Point(e, n))


def test_unt_flies_and_finds_a_rover_on_a_rotated_field(rot30):
    rec = run_mission(MissionConfig(strategy="unt", fidelity="measurement", seed=0, profile="twin2023",
                                    rover="35.7278636,-78.6984801", field_path=rot30,
                                    final_deadline_s=360.0, fast_deadline_s=180.0),
                      raise_strategy_errors=True).record
    assert rec["violations"] == 0, rec["violation_log"]
    assert rec["path_m"] > 1000.0   # was 0: every sweep corner outside the fence, never flown
    for key in ("fast", "final"):
        assert not rec[key]["missing"], key
        assert rec[key]["error_m"] < 40.0, (key, rec[key])


# -- bug 3: NYU and UGA on a non-convex fence ----------------------------------------------
class _FenceDrone:
    """A drone that teleports to accepted gotos; rejected ones count, as the real checker does."""

    def __init__(self, field: Field, e: float, n: float, alt: float) -> None:
        self.field, self.safety, self.pos = field, SafetyChecker(field), (e, n, alt)
        self.legs: list[tuple[float, float]] = []

    @property
    def enu(self):
        return self.pos

    def _problem(self, c):
        return self.safety.goto_problem(self.pos, self.field.coordinate_to_enu(c), 8.0, alt_m=float(c.alt))

    def can_goto(self, c) -> bool:
        return self._problem(c) is None

    async def goto_coordinates(self, c, tolerance: float = 2.0, target_heading=None) -> None:
        problem = self._problem(c)
        if problem:
            self.safety.reject(0.0, "goto_coordinates", problem)
            raise SafetyViolation(problem)
        self.pos = self.field.coordinate_to_enu(c)
        self.legs.append(self.pos[:2])


def _drive(coro):
    try:
        while True:
            coro.send(None)
    except StopIteration as stop:
        return stop.value


_MISSION = SimpleNamespace(t_s=0.0, sleep=lambda s: _noop())


async def _noop():
    return None


@pytest.mark.parametrize("cls", [NyuStrategy, UgaStrategy])
def test_a_leg_across_the_notch_goes_around_it(cls, lshape):
    field = Field.load(lshape)
    s = cls(field, np.random.default_rng(0))
    drone = _FenceDrone(field, -20.0, 100.0, s.o["alt_m"])
    if cls is NyuStrategy:
        _drive(s._leg(drone, _MISSION, -200.0, 280.0))
    else:
        _drive(s._goto(drone, -200.0, 280.0))
    assert drone.safety.violations == []   # the straight leg crosses the notch
    assert drone.pos[:2] == pytest.approx((-200.0, 280.0), abs=1e-6)
    assert len(drone.legs) == 2   # via a dog-leg corner


def test_fence_route_is_straight_when_it_can_be_and_partial_when_boxed_in(lshape):
    from search.estimators.sampling import fence_route   # new in review 9 (the other tests run on older code)

    field = Field.load(lshape)
    drone = _FenceDrone(field, -20.0, 100.0, 40.0)
    assert fence_route(drone, field, -200.0, 100.0, 40.0) == [(-200.0, 100.0)]
    assert fence_route(drone, field, -200.0, 280.0, 40.0) == [(-200.0, 100.0), (-200.0, 280.0)]
    # a target in the notch (not clamped): no dog-leg reaches it, fly as far as the fence allows
    drone.pos = (-3.0, 3.0, 40.0)
    (e, n), = fence_route(drone, field, -100.0, 200.0, 40.0)
    assert 150.0 < n <= 151.0 + 1e-6   # the fence's notch edge, within the checker's 1 m slack
    assert drone.can_goto(field.to_coordinate(e, n, 40.0))
    drone.pos = (-149.5, 200.0, 40.0)   # on the notch's edge (inside the 1 m slack) facing into it
    assert fence_route(drone, field, -100.0, 200.0, 40.0) == []   # under a metre to go: stay
    assert drone.safety.violations == []


def test_nyu_keeps_inside_an_l_shaped_fence(lshape):
    field = Field.load(lshape)
    c = field.to_coordinate(-250.0, 250.0, 0.0)
    rec = run_mission(MissionConfig(strategy="nyu", fidelity="measurement", seed=0, profile="twin2023",
                                    rover=f"{c.lat},{c.lon}", field_path=lshape,
                                    final_deadline_s=240.0, fast_deadline_s=180.0),
                      raise_strategy_errors=True).record
    assert rec["violations"] == 0, rec["violation_log"][:3]   # was 3 by 240 s (39 by 600 s)
    assert not rec["final"]["missing"] and rec["final"]["error_m"] < 20.0
