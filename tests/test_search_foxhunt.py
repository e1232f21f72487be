"""foxhunt's own strategy: short measurement-fidelity missions, determinism, options, planning."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from search.errors import ConfigError
from search.field import Field
from search.mission import MissionConfig, run_mission
from search.strategies.foxhunt import FoxhuntStrategy

__all__: list[str] = []


def _fly(profile: str, rover: str, seed: int, seconds: float):
    cfg = MissionConfig(strategy="foxhunt", rover=rover, profile=profile, seed=seed, fidelity="measurement",
                        fast_deadline_s=min(180.0, seconds), final_deadline_s=seconds)
    return run_mission(cfg)


@pytest.fixture(scope="module")
def testbed_run():
    """150 s on the realistic profile, the rover at spot 2 (inside the UAV area)."""
    return _fly("testbed", "spot2", 3, 150.0)


def test_finds_the_rover_on_the_testbed_profile(testbed_run):
    rec = testbed_run.record
    # tolerance: 25 m after 150 s (full 10-minute missions average ~8 m, bench/targets.py)
    assert rec["final"]["error_m"] < 25.0
    assert rec["violations"] == 0 and not rec["flagged"] and rec["strategy_error"] is None
    assert rec["final"]["radius90_m"] > 0 and math.isfinite(rec["final"]["radius90_m"])


def test_every_estimate_carries_a_90_radius(testbed_run):
    ests = testbed_run.estimates
    assert len(ests) > 60          # one per closed 1-s bin once flying
    for e in ests:
        assert math.isfinite(e.radius90_m) and e.radius90_m > 0
    # the posterior tightens as evidence accumulates
    assert ests[-1].radius90_m < ests[5].radius90_m


def test_legs_stay_in_the_geofence_and_altitude_limits(testbed_run):
    s = testbed_run.strategy
    f = testbed_run.field
    assert len(s.legs) >= 3
    for _, e, n, alt in s.legs:
        assert f.uav_area.covers(shapely.Point(e, n))
        assert f.min_alt_m <= alt <= f.max_alt_m
    pm = s.posterior_map()
    assert np.nansum(pm.values) == pytest.approx(1.0, abs=1e-9)


def test_deterministic_with_a_seed():
    a = _fly("twin2023", "spot1", 5, 90.0)
    b = _fly("twin2023", "spot1", 5, 90.0)
    assert a.record["final"] == b.record["final"] and a.record["fast"] == b.record["fast"]
    assert a.record["path_m"] == b.record["path_m"]
    # the twin identifies itself: its model wins the evidence comparison
    assert a.strategy.estimator.chosen == "sim-twin2023"
    # tolerance: within 10 m after 90 s on the twin's clean channel (10-minute missions: ~1 m)
    assert a.record["final"]["error_m"] < 10.0 and a.record["violations"] == 0


def test_options_are_checked():
    field = Field.load()
    rng = np.random.default_rng(1)
    with pytest.raises(ConfigError, match="unknown option"):
        FoxhuntStrategy(field, rng, bogus=1)
    with pytest.raises(ConfigError, match="alt_m=15.0 outside"):
        FoxhuntStrategy(field, rng, alt_m=15)
    with pytest.raises(ConfigError, match="speed_mps"):
        FoxhuntStrategy(field, rng, speed_mps=12)
    with pytest.raises(ConfigError, match="altitudes"):
        FoxhuntStrategy(field, rng, altitudes="40,x")


def test_plan_leg_prefers_informative_legs():
    """With a flat posterior every candidate leg ends inside the geofence; a choice is made."""
    field = Field.load()
    s = FoxhuntStrategy(field, np.random.default_rng(2), model="sim-testbed", hypotheses=40)
    c = field.uav_area.centroid
    leg = s.plan_leg(float(c.x), float(c.y), 40.0)
    assert leg is not None
    assert s.inner.covers(shapely.Point(leg[0], leg[1]))
    assert leg[2] in s.altitudes


def test_outside_mode_flies_high_legs_for_a_posterior_beyond_the_fence():
    """Posterior mass beyond the fence switches the candidates to the outside altitudes."""
    field = Field.load()
    s = FoxhuntStrategy(field, np.random.default_rng(4), model="sim-testbed", hypotheses=40)
    # the uniform prior: the outside probability is the share of the rover area lying more
    # than outside_depth_m beyond the UAV area
    ra, ua = field.rover_area, field.uav_area
    share = ra.difference(ua.buffer(s.outside_depth_m)).area / ra.area
    # tolerance: the 5 m grid's edge cells shift the share by < 2 %
    assert s.outside_probability() == pytest.approx(share, abs=0.02)
    assert share < s.outside_mass and not s.outside_mode()
    post = s.estimator.posterior
    cells = post.cells
    beyond = cells[:, 1] > ua.bounds[3] + 40.0          # 40 m north of the fence
    post.loglik[:] = np.where(beyond, 0.0, -50.0)[:, None]
    assert s.outside_probability() > 0.99 and s.outside_mode()
    # altitude by depth: each leg ends where the outside mass is seen 40 degrees up
    te_, tn_ = s.outside_target()
    assert tn_ > ua.bounds[3] + 40.0
    for leg in [s.plan_leg(-150.0, 180.0, 40.0) for _ in range(3)]:
        assert leg is not None and s.inner_outside.covers(shapely.Point(leg[0], leg[1]))
        h = math.hypot(te_ - leg[0], tn_ - leg[1])
        assert leg[2] == pytest.approx(min(field.max_alt_m - 1.0, max(field.min_alt_m + 1.0, h * math.tan(math.radians(40.0)))))
    # the fixed altitudes with outside_elevation_deg=0
    fixed = FoxhuntStrategy(field, np.random.default_rng(4), model="sim-testbed", hypotheses=40,
                            outside_elevation_deg=0)
    fixed.estimator.posterior.loglik[:] = post.loglik
    for leg in [fixed.plan_leg(-150.0, 180.0, 40.0) for _ in range(3)]:
        assert leg is not None and leg[2] in fixed.outside_altitudes
        assert fixed.inner_outside.covers(shapely.Point(leg[0], leg[1]))
    # and back inside: the ordinary altitudes
    post.loglik[:] = np.where(beyond, -50.0, 0.0)[:, None]
    assert not s.outside_mode()
    assert s.plan_leg(-150.0, 180.0, 40.0)[2] in s.altitudes
    with pytest.raises(ConfigError, match="outside_altitudes"):
        FoxhuntStrategy(field, np.random.default_rng(1), outside_altitudes="")
    with pytest.raises(ConfigError, match="outside_mass=1.5"):
        FoxhuntStrategy(field, np.random.default_rng(1), outside_mass=1.5)
    with pytest.raises(ConfigError, match="outside_elevation_deg=95"):
        FoxhuntStrategy(field, np.random.default_rng(1), outside_elevation_deg=95)


def test_outside_mode_stays_off_on_a_clean_channel_model():
    """The twin's 0.5 dB model trusts low-elevation readings: no outside mode there."""
    field = Field.load()
    s = FoxhuntStrategy(field, np.random.default_rng(4), model="sim-twin2023", hypotheses=40)
    post = s.estimator.posterior
    beyond = post.cells[:, 1] > field.uav_area.bounds[3] + 40.0
    post.loglik[:] = np.where(beyond, 0.0, -50.0)[:, None]
    assert s.outside_probability() > 0.99 and not s.outside_mode()
    assert s.plan_leg(-150.0, 180.0, 40.0)[2] in s.altitudes
    # the same posterior under a fading-channel model does switch
    f = FoxhuntStrategy(field, np.random.default_rng(4), model="testbed2023", hypotheses=40)
    f.estimator.posterior.loglik[:] = np.where(beyond, 0.0, -50.0)[:, None]
    assert f.outside_mode()
