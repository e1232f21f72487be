"""The point a posterior reports: its mean or its spatial median (issue #6).

The spatial median is checked against a plain-numpy reference: a direct minimisation of the
expected distance (Nelder-Mead on ``sum(w * |x - p|)``) and, on grids, the best of every cell.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import minimize
from shapely.geometry import box

from search.errors import ConfigError
from search.estimators.bayes import GridPosterior, spatial_median
from search.estimators.model import POINT_ESTIMATES, MeasurementModel, load_model


def expected_distance(x, pts, w) -> float:
    """The numpy reference: the weighted mean distance from *x* to the points."""
    return float(np.sum(w * np.hypot(pts[:, 0] - x[0], pts[:, 1] - x[1])) / np.sum(w))


def reference_median(pts, w) -> np.ndarray:
    res = minimize(expected_distance, w @ pts / w.sum(), args=(pts, w), method="Nelder-Mead",
                   options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 20000})
    return res.x


@pytest.mark.parametrize("seed", range(6))
def test_spatial_median_minimises_the_expected_distance_on_random_inputs(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 400))
    pts = rng.uniform(-200, 300, (n, 2))
    w = rng.random(n) ** int(rng.integers(1, 9))   # from flat to a few dominant points
    m = spatial_median(pts, w)
    ref = reference_median(pts, w)
    # tolerance: the iteration stops at 1 mm steps; the objective is flat near the optimum
    assert expected_distance(m, pts, w) <= expected_distance(ref, pts, w) + 1e-6
    assert np.hypot(*(m - ref)) < 0.05


def test_spatial_median_edge_cases():
    # one point; a heavier point of two is the median (the mean lies between them)
    assert np.allclose(spatial_median(np.array([[3.0, 4.0]]), np.array([2.0])), [3.0, 4.0])
    two = np.array([[0.0, 0.0], [100.0, 0.0]])
    # Weiszfeld closes in on a point slowly and stops at a 1 mm step: within 1 cm
    assert np.allclose(spatial_median(two, np.array([0.6, 0.4])), [0.0, 0.0], atol=1e-2)
    # three collinear, equal weights: the middle one (the iterate lands on a point: Vardi-Zhang)
    line = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0]])
    assert np.allclose(spatial_median(line, np.ones(3)), [1.0, 0.0], atol=1e-3)
    # a symmetric cloud: its centre; zero weights are ignored
    sq = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [50.0, 50.0]])
    assert np.allclose(spatial_median(sq, np.array([1.0, 1.0, 1.0, 1.0, 0.0])), [0.0, 0.0], atol=1e-6)
    # a point at the mean of the others, heavy enough to be the median: returned exactly
    star = np.array([[0.0, 0.0], [10.0, 0.0], [-10.0, 0.0], [0.0, 10.0], [0.0, -10.0]])
    assert np.array_equal(spatial_median(star, np.array([3.0, 1.0, 1.0, 1.0, 1.0])), [0.0, 0.0])
    for pts, w in ((np.zeros((3, 3)), np.ones(3)), (np.zeros((3, 2)), np.ones(2)),
                   (np.zeros((2, 2)), np.array([1.0, -1.0])), (np.zeros((2, 2)), np.zeros(2)),
                   (np.zeros((2, 2)), np.array([1.0, np.nan]))):
        with pytest.raises(ConfigError, match="spatial_median"):
            spatial_median(pts, w)


def _bimodal_posterior(point_estimate: str) -> GridPosterior:
    """A posterior with 70 % of its mass near (20, 20) and 30 % near (180, 180)."""
    post = GridPosterior(replace(load_model(), point_estimate=point_estimate), box(0, 0, 200, 200), 10.0)
    c = post.cells
    lp = np.logaddexp(np.log(0.7) - np.sum((c - 20.0) ** 2, axis=1) / (2 * 15.0 ** 2),
                      np.log(0.3) - np.sum((c - 180.0) ** 2, axis=1) / (2 * 15.0 ** 2))
    post.loglik[:] = lp[:, None]
    return post


def test_the_median_estimate_is_the_cell_posteriors_spatial_median_and_beats_the_mean():
    med, mean = _bimodal_posterior("median"), _bimodal_posterior("mean")
    p = med.cell_posterior()
    a, b = med.estimate(), mean.estimate()
    ref = reference_median(med.cells, p)
    assert np.hypot(a.east_m - ref[0], a.north_m - ref[1]) < 0.05
    assert np.allclose([b.east_m, b.north_m], p @ med.cells)
    # the median stays with the heavy mode; the mean sits between the two
    assert a.east_m < 40 and 60 < b.east_m < 120
    d_med = expected_distance([a.east_m, a.north_m], med.cells, p)
    d_mean = expected_distance([b.east_m, b.north_m], med.cells, p)
    d_cells = min(expected_distance(x, med.cells, p) for x in med.cells)
    assert d_med < d_mean and d_med <= d_cells + 1e-9
    # the 90 % radius is taken around the reported point
    r = np.hypot(med.cells[:, 0] - a.east_m, med.cells[:, 1] - a.north_m)
    assert p[r <= a.radius90_m].sum() >= 0.9


def test_the_median_over_the_core_mass_uses_the_core_cells_only():
    post = _bimodal_posterior("median")
    post.model = replace(post.model, mean_mass=0.6)
    p = post.cell_posterior()
    keep, w = GridPosterior._core(p, 0.6)
    assert 0.6 <= w.sum() < 0.75 and len(keep) < len(p)
    est = post.estimate()
    ref = reference_median(post.cells[keep], w)
    assert np.hypot(est.east_m - ref[0], est.north_m - ref[1]) < 0.05


def test_point_estimate_is_checked_and_round_trips_through_toml(tmp_path):
    assert POINT_ESTIMATES == ("mean", "median")
    with pytest.raises(ConfigError, match="point_estimate"):
        MeasurementModel(point_estimate="mode")
    m = replace(load_model(), point_estimate="median")
    m.save(tmp_path / "m.toml")
    assert load_model(tmp_path / "m.toml") == m
    assert load_model().point_estimate == "mean"   # the shipped model, until a fit says otherwise


def test_the_strategy_option_sets_every_candidate_models_point():
    from search.field import Field
    from search.strategies.foxhunt import FoxhuntStrategy

    field = Field.load()
    s = FoxhuntStrategy(field, np.random.default_rng(0), point_estimate="median")
    assert [p.model.point_estimate for p in s.estimator.posteriors] == ["median"] * len(s.estimator.posteriors)
    s = FoxhuntStrategy(field, np.random.default_rng(0))
    assert all(p.model.point_estimate == "mean" for p in s.estimator.posteriors)
    with pytest.raises(ConfigError, match="point_estimate"):
        FoxhuntStrategy(field, np.random.default_rng(0), point_estimate="mode")


def test_lofo_gives_every_fold_and_inner_model_the_point_estimate(monkeypatch):
    from pathlib import Path

    import search.estimators.__main__ as est
    import search.estimators.replay as replay
    from search.field import Field

    flights = sorted(Path("../shared/data/afar2023/flights").glob("testbed_*.csv"))[:3]
    if not flights:
        pytest.skip("the shared flights are not here")
    seen_inner, seen_outer = [], []

    def fake_error(fb, model, area, deadline_s, cell_m):
        seen_inner.append(model.point_estimate)
        return 1.0

    def fake_replay(flight, field, estimator, model):
        seen_outer.append(model.point_estimate)
        return {"flight": "x", "estimates": []}

    monkeypatch.setattr(est, "_final_error_m", fake_error)
    monkeypatch.setattr(replay, "replay_flight", fake_replay)
    # The fits themselves do not carry the point (the fold's model gets it after): the shipped
    # model stands in for each, which spares the test seven fits (28 s).
    shipped = load_model()
    monkeypatch.setattr(est, "_fit", lambda fbs, source="", excess_smooth=est.EXCESS_SMOOTH: shipped)
    est.lofo(flights, Field.load(), folds=[0], point_estimate="median")
    assert seen_outer == ["median"] and seen_inner and set(seen_inner) == {"median"}
    seen_inner.clear(), seen_outer.clear()
    est.lofo(flights, Field.load(), folds=[0], settings="shipped")
    assert seen_outer == ["mean"] and not seen_inner


def test_foxhunt_replay_point_estimate_option(capsys):
    """``foxhunt replay --point-estimate median`` reports the spatial median, the default the mean."""
    import json
    from pathlib import Path

    from search.replay_cli import main

    flight = Path("../shared/data/afar2023/flights/testbed_team288_loc3.csv")
    if not flight.exists():
        pytest.skip("the shared flights are not here")
    out = {}
    for pe in ("mean", "median"):
        assert main(["--flight", str(flight), "--deadlines", "120", "--cell-m", "8", "--point-estimate", pe,
                     "--json"]) == 0
        out[pe] = json.loads(capsys.readouterr().out)["estimates"][0]
    assert main(["--flight", str(flight), "--deadlines", "120", "--cell-m", "8", "--json"]) == 0
    default = json.loads(capsys.readouterr().out)["estimates"][0]
    assert default["east_m"] == out["mean"]["east_m"] and default["north_m"] == out["mean"]["north_m"]
    assert (out["median"]["east_m"], out["median"]["north_m"]) != (out["mean"]["east_m"], out["mean"]["north_m"])
    with pytest.raises(SystemExit):
        main(["--flight", str(flight), "--point-estimate", "mode"])


def test_bench_targets_passes_strategy_options_to_every_mission(monkeypatch, capsys, bench_targets):
    targets = bench_targets
    seen = []

    class Stop(Exception):
        pass

    def fake_run_mission(cfg):
        seen.append(dict(cfg.options))
        raise Stop

    monkeypatch.setattr(targets, "run_mission", fake_run_mission)
    with pytest.raises(Stop):
        targets.main(["--parts", "testbed", "--testbed", "1", "--option", "point_estimate=median",
                      "--option", " alt_m = 50 "])
    assert seen == [{"point_estimate": "median", "alt_m": "50"}]
    for bad in ("point_estimate", "=median"):
        with pytest.raises(SystemExit):
            targets.main(["--parts", "testbed", "--option", bad])
        assert "expected KEY=VALUE" in capsys.readouterr().err
