"""Review 9 fixes (missions and replay).

1. ``foxhunt replay`` of a mission's own ``flight.csv`` counts the deadlines from the take-off
   (the sidecar's ``takeoff_t_s``, the mission's search clock), not from the first row.
2. The Cramer-Rao bound uses the two-piece Student-t's exact location information,
   ``(nu + 1) / ((nu + 3) s_lo s_hi)``, checked against numerical integration.
3. ``takeoff``'s ``min_alt_tolerance`` must lie in (0, 1], and the take-off exemption from the
   altitude floor covers the vertical climb only, not horizontal travel below the floor.
4. A binary ``--field`` file is an InputError naming it; infinite field limits are refused.
5. ``--plot NAME`` without an extension reports the file matplotlib writes (``NAME.png``).
6. ``--rover 2`` is recorded as ``spot2`` (and the sidecar's ``rover_spot`` as 2).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from search.drone import CLIMB_DRIFT_M
from search.errors import ConfigError, InputError
from search.estimators.binning import bin_samples
from search.estimators.crb import crb_rms_m, position_fisher
from search.estimators.model import load_model, two_piece_t_logpdf
from search.estimators.replay import replay_flight
from search.field import DEFAULT_FIELD_PATH, Field
from search.flightlog import FlightLog
from search.flightlogs import read_flight
from search.mission import MissionConfig, resolve_rover, run_mission
from search.outputs import write_outputs
from search.strategies.foxhunt import FoxhuntStrategy
from search.strategy import Strategy

from .test_search_mission import fly

__all__: list[str] = []

AFAR = Field.load()


# ---- 1. replay of a mission's own flight counts from the take-off -----------------------------
def _late_foxhunt(wait_s: float) -> type[FoxhuntStrategy]:
    class LateFoxhunt(FoxhuntStrategy):
        name = "latefox-r9"

        async def run(self, drone, mission):
            if wait_s:
                await mission.sleep(wait_s)   # a strategy may wait up to 30 s before taking off
            await super().run(drone, mission)

    return LateFoxhunt


def _distance_m(lat1, lon1, lat2, lon2) -> float:
    e1, n1, _ = AFAR.to_enu(lat1, lon1, 0.0)
    e2, n2, _ = AFAR.to_enu(lat2, lon2, 0.0)
    return math.hypot(e1 - e2, n1 - n2)


@pytest.mark.parametrize("wait_s", [0.0, 7.0])
def test_replay_of_the_missions_own_csv_reproduces_its_estimates(tmp_path, wait_s: float) -> None:
    """Replayed with the strategy's model and cell, a mission's flight.csv gives the mission's
    fast and final estimates (to the CSV's rounding, well under a centimetre). Before, the cuts
    counted from the first row: one reading late at take-off 0, 7 s early after a late take-off."""
    fast, final = 25.0, 45.0
    cfg = MissionConfig(strategy="latefox-r9", fidelity="measurement", seed=3, options={"model": "sim-testbed"},
                        fast_deadline_s=fast, final_deadline_s=final)
    res = run_mission(cfg, strategy_cls=_late_foxhunt(wait_s))
    rec = res.record
    assert rec["takeoff_at_s"] == pytest.approx(wait_s, abs=0.05)
    write_outputs(tmp_path, res, plots=False)
    side = json.loads((tmp_path / "flight.json").read_text())
    assert side["takeoff_t_s"] == pytest.approx(rec["takeoff_at_s"] - res.log.t_s[0])
    log = read_flight(tmp_path / "flight.csv", home=(AFAR.home.lat, AFAR.home.lon))
    r = replay_flight(log, AFAR, "bayes", load_model("sim-testbed"), (fast, final), 5.0)
    for key, est in zip(("fast", "final"), r["estimates"]):
        m = rec[key]
        assert not m["missing"]
        assert _distance_m(m["lat"], m["lon"], est["lat_deg"], est["lon_deg"]) < 0.01, (key, m, est)
        assert est["error_m"] == pytest.approx(m["error_m"], abs=0.01)
    assert r["time_zero"] == "takeoff"
    assert r["time_zero_t_s"] == pytest.approx(side["takeoff_t_s"])
    assert any("take-off" in n for n in r["notes"])


def _synthetic_log(meta: dict) -> FlightLog:
    t = 0.03276 * np.arange(1, 1501)
    ang = t / 10.0
    e, n = -200.0 + 60 * np.cos(ang), 150.0 + 60 * np.sin(ang)
    lat, lon, _ = AFAR.frame.to_geodetic(e, n, 0.0)
    z = np.zeros_like(t)
    rng = np.random.default_rng(5)
    return FlightLog(name="synthetic", t_s=t - t[0], lat_deg=np.asarray(lat), lon_deg=np.asarray(lon),
                     alt_m=np.full_like(t, 40.0), roll_deg=z, pitch_deg=z, yaw_deg=z,
                     power_db=rng.normal(-60, 3, t.size), quality_db=np.full_like(t, 70.0), meta=meta)


def test_without_a_takeoff_time_replay_counts_from_the_first_row() -> None:
    """The shared real flights' sidecars have no ``takeoff_t_s``: their replay is unchanged."""
    a = replay_flight(_synthetic_log({}), AFAR, "bayes", None, (20.0, 40.0), 8.0)
    b = replay_flight(_synthetic_log({"takeoff_t_s": None}), AFAR, "bayes", None, (20.0, 40.0), 8.0)
    assert a["time_zero"] == b["time_zero"] == "first_row" and a["time_zero_t_s"] == 0.0
    assert a["estimates"] == b["estimates"] and a["notes"] == []
    # a take-off 7 s after the first row moves the cuts 7 s later
    c = replay_flight(_synthetic_log({"takeoff_t_s": 7.0}), AFAR, "bayes", None, (20.0, 40.0), 8.0)
    assert c["time_zero"] == "takeoff" and c["estimates"] != a["estimates"]
    for bad in ("7", True, float("inf"), float("nan"), [1]):
        with pytest.raises(InputError, match="takeoff_t_s"):
            replay_flight(_synthetic_log({"takeoff_t_s": bad}), AFAR, "bayes", None, (20.0,), 8.0)


# ---- 2. the CRB of the two-piece Student-t -----------------------------------------------------
def _numeric_location_fisher(s_lo: float, s_hi: float, nu: float) -> float:
    """E[(d/dmu log p(x - mu))^2] by quadrature of the density the estimator uses."""
    def p(r):
        return float(np.exp(two_piece_t_logpdf(np.array([r]), s_lo, s_hi, nu))[0])

    def score(r):   # d/dmu of log p(x - mu) = (nu + 1) r / (nu s^2 + r^2), s the half's scale
        s = s_lo if r < 0 else s_hi
        return (nu + 1) * r / (nu * s * s + r * r)

    mass = quad(p, -np.inf, 0)[0] + quad(p, 0, np.inf)[0]
    assert mass == pytest.approx(1.0, abs=1e-8)
    f = lambda r: score(r) ** 2 * p(r)  # noqa: E731
    return quad(f, -np.inf, 0, epsabs=1e-13)[0] + quad(f, 0, np.inf, epsabs=1e-13)[0]


def _circle_bins(model):
    t = 0.03276 * np.arange(1, 901)
    ang = t / 6.0
    e, n = -200.0 + 70 * np.cos(ang), 150.0 + 70 * np.sin(ang)
    z = np.zeros_like(t)
    return bin_samples(t, e, n, np.full_like(t, 40.0), z, z, 30.0 * ang, np.full_like(t, -60.0),
                       np.full_like(t, 72.0), bin_s=model.bin_s, lock_quality_db=model.lock_quality_db)


@pytest.mark.parametrize("scales", [None, (2.0, 6.0, 3.5), (4.0, 1.0, 8.0)])
def test_crb_uses_the_two_piece_t_location_information(scales) -> None:
    """Each bin's information equals that of a symmetric t with the same (numerically integrated)
    location information; before, crb.py used the mean squared scale (1.38 x too large a bound
    for testbed2023)."""
    m = load_model("testbed2023")
    if scales is not None:
        m = replace(m, sigma_below_db=scales[0], sigma_above_db=scales[1], nu=scales[2])
    lo, hi, nu = m.sigma_below_db, m.sigma_above_db, m.nu
    assert abs(lo - hi) > 0.5   # the asymmetric case
    info = _numeric_location_fisher(lo, hi, nu)
    assert info == pytest.approx((nu + 1) / ((nu + 3) * lo * hi), rel=1e-6)
    s_eq = math.sqrt((nu + 1) / (nu + 3) / info)   # symmetric t (k_t / s^2) with the same information
    bins = _circle_bins(m)
    re_, rn = -200.0, 150.0
    prior = np.zeros((3, 3))
    prior[2, 2] = 1.0 / m.level_sd_db ** 2
    j = position_fisher(bins, m, re_, rn, tempered=False) - prior
    j_eq = position_fisher(bins, replace(m, sigma_below_db=s_eq, sigma_above_db=s_eq), re_, rn,
                           tempered=False) - prior
    assert np.abs(j).max() > 0
    np.testing.assert_allclose(j, j_eq, rtol=1e-6, atol=1e-12 * np.abs(j).max())


def test_crb_symmetric_case_is_unchanged() -> None:
    """Equal half-scales: the Student-t's k_t / s^2, the same bound as before."""
    m = load_model("sim-free")
    assert m.sigma_below_db == m.sigma_above_db
    bins = _circle_bins(m)
    j = position_fisher(bins, m, -200.0, 150.0, tempered=False)
    s2 = 0.5 * (m.sigma_below_db ** 2 + m.sigma_above_db ** 2)   # the old formula
    m2 = replace(m, sigma_below_db=math.sqrt(s2), sigma_above_db=math.sqrt(s2))
    np.testing.assert_allclose(j, position_fisher(bins, m2, -200.0, 150.0, tempered=False), rtol=1e-14)
    assert math.isfinite(crb_rms_m(bins, m, -200.0, 150.0))


# ---- 3. the altitude floor after take-off ------------------------------------------------------
class BadTolerance(Strategy):
    """Tries take-offs with tolerances outside (0, 1], then a normal one."""

    name = "bad-tolerance"

    async def run(self, drone, mission):
        self.errors = []
        for tol in (0.0, -5.0, 1.5, float("nan"), float("inf"), "x"):
            try:
                await drone.takeoff(30, min_alt_tolerance=tol)
                self.errors.append(None)
            except ConfigError as exc:
                self.errors.append(str(exc))
        self.airborne_after_bad = drone.armed
        await drone.takeoff(30, min_alt_tolerance=1.0)
        self.u = drone.enu[2]


def test_takeoff_tolerance_outside_0_1_is_a_config_error() -> None:
    res = fly(BadTolerance, final_deadline_s=40, fast_deadline_s=30)
    s = res.strategy
    assert res.record["strategy_error"] is None, res.record["strategy_error"]
    assert None not in s.errors and all("min_alt_tolerance" in e for e in s.errors), s.errors
    assert not s.airborne_after_bad                # nothing was commanded
    assert s.u >= 30.0 - 0.05                      # 1.0: returns at the target (within rounding)
    assert res.record["violations"] == 0, res.record["violation_log"]


class LowThenFar(Strategy):
    """Takes off with a small tolerance, then heads for a far point at a legal altitude."""

    name = "low-then-far"
    tol = 0.1
    alt = 30.0
    far = (-150.0, 150.0)

    async def run(self, drone, mission):
        await drone.takeoff(self.alt, min_alt_tolerance=self.tol)
        self.u_at_return = drone.enu[2]
        await drone.set_groundspeed(10)
        await drone.goto_coordinates(self.field.to_coordinate(*self.far, self.alt))
        await mission.sleep(2)


def test_horizontal_travel_below_the_floor_is_a_violation() -> None:
    """Before, the take-off exemption went on through the goto: 0 violations with the UAV tens
    of metres from home at a few metres' altitude."""
    res = fly(LowThenFar, final_deadline_s=60, fast_deadline_s=30)
    assert res.strategy.u_at_return < 5.0
    log = res.record["violation_log"]
    assert res.record["violations"] == 1 and log[0]["command"] == "monitor", log
    a = res.log.arrays()
    k = int(np.searchsorted(a["search_t_s"], log[0]["t_s"]))
    assert math.hypot(a["east_m"][k], a["north_m"][k]) <= CLIMB_DRIFT_M + 0.2   # flagged as it left the column


class VerticalThenFar(LowThenFar):
    """A goto straight up continues the climb (vertical); the far goto comes above the floor."""

    name = "vertical-then-far"

    async def run(self, drone, mission):
        await drone.takeoff(self.alt, min_alt_tolerance=self.tol)
        here = drone.position
        await drone.goto_coordinates(type(here)(here.lat, here.lon, self.alt), tolerance=0.5)
        await drone.set_groundspeed(10)
        await drone.goto_coordinates(self.field.to_coordinate(*self.far, self.alt))


class FloorThenFar(LowThenFar):
    """``takeoff(20)`` returns at 19 m; a far goto at the floor is still clean (climb ends at 19.5 m)."""

    name = "floor-then-far"
    tol = 0.95
    alt = 20.0


@pytest.mark.parametrize("cls", [VerticalThenFar, FloorThenFar])
def test_the_vertical_climb_stays_exempt(cls) -> None:
    res = fly(cls, final_deadline_s=60, fast_deadline_s=30)
    assert res.record["strategy_error"] is None
    assert res.record["violations"] == 0, res.record["violation_log"]
    assert res.record["path_m"] > 100.0


# ---- 4. the field loader -----------------------------------------------------------------------
def test_binary_field_file_is_an_input_error(tmp_path, capsys) -> None:
    from search.mission_cli import main

    p = tmp_path / "bin.geojson"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary")
    with pytest.raises(InputError, match=r"bin\.geojson.*UTF-8"):
        Field.load(p)
    assert main(["--field", str(p), "--fidelity", "measurement", "--max-seconds", "5", "--no-progress"]) == 2
    assert "bin.geojson" in capsys.readouterr().err


@pytest.mark.parametrize("key", ["max_speed_mps", "max_alt_m"])
@pytest.mark.parametrize("value", ["Infinity", "1e999", "1" + "0" * 400], ids=["Infinity", "1e999", "10**400"])
def test_field_limits_must_be_finite(tmp_path, key: str, value: str) -> None:
    """Before, ``Infinity`` (and ``1e999``) passed as a speed limit or ceiling; a huge integer
    raised OverflowError."""
    doc = json.loads(DEFAULT_FIELD_PATH.read_text(encoding="utf-8"))
    for feat in doc["features"]:
        if feat["properties"]["name"] == "uav_area":
            feat["properties"][key] = "@@"
    p = tmp_path / "f.geojson"
    p.write_text(json.dumps(doc).replace('"@@"', value), encoding="utf-8")
    with pytest.raises(InputError, match=rf"f\.geojson.*{key}.*not a finite number"):
        Field.load(p)


# ---- 5 and 6. the plot's reported path; the rover spot's label ----------------------------------
class Hover(Strategy):
    name = "hover-r9"

    async def run(self, drone, mission):
        await drone.takeoff(25)
        mission.report_estimate(self.field.home.lat, self.field.home.lon, 10.0)
        await mission.sleep(3)


@pytest.fixture(scope="module")
def short_mission():
    return fly(Hover, rover="2", final_deadline_s=8, fast_deadline_s=5)


def test_rover_given_by_number_is_recorded_by_its_key(short_mission, tmp_path) -> None:
    assert resolve_rover(AFAR, "2")[1] == "spot2"
    assert resolve_rover(AFAR, " Spot_2 ")[1] == "spot2"
    assert resolve_rover(AFAR, "spot2")[1] == "spot2"
    assert short_mission.record["rover"]["spot"] == "spot2"
    write_outputs(tmp_path, short_mission, plots=False)
    assert json.loads((tmp_path / "flight.json").read_text())["rover_spot"] == 2


@pytest.mark.parametrize("name, written", [("noext", "noext.png"), ("noext.", "noext.png"),
                                           ("adir", "adir.png"), ("map.png", "map.png"), ("map.svg", "map.svg")])
def test_plot_reports_the_file_it_wrote(short_mission, tmp_path, name: str, written: str) -> None:
    from search.plots import plot_error, plot_mission

    (tmp_path / "adir").mkdir()
    got = plot_mission(short_mission, tmp_path / name, with_error=False)
    assert got == tmp_path / written and got.is_file()
    got = plot_error(short_mission, tmp_path / ("e" + name))
    assert got == tmp_path / ("e" + written) and got.is_file()
    assert not (tmp_path / name).is_file() or name == written


def test_error_panel_marks_the_missions_own_deadlines(short_mission) -> None:
    """A shortened mission (fast 5 s, final 8 s) is drawn at its deadlines, not at 180 / 600 s."""
    import matplotlib.pyplot as plt

    from search.plots import _draw_error

    assert short_mission.record["deadlines_s"] == {"fast": 5.0, "final": 8.0}
    fig, ax = plt.subplots()
    try:
        _draw_error(ax, short_mission)
        vertical = [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"]
        assert vertical == [5.0]
        assert ax.get_xlim()[1] == pytest.approx(8.0 * 61 / 60)
    finally:
        plt.close(fig)
