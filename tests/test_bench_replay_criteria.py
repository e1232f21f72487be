"""bench/replay_criteria.py: the measurement likelihood at the truth and the selection by criterion."""

from __future__ import annotations

import importlib.util
import itertools
import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from search.estimators import GridPosterior, load_model
from search.estimators import __main__ as est_cli
from search.estimators._logsum import logsumexp
from search.estimators.bayes import grid_cells
from search.estimators.binning import Bin
from search.estimators.model import antenna_elevation_deg
from search.field import Field

__all__: list[str] = []

_SPEC = importlib.util.spec_from_file_location(
    "replay_criteria", Path(__file__).resolve().parents[1] / "bench" / "replay_criteria.py")
rc = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(rc)


def _flight(rng, model, rover, level_db, n=120):
    """Locked 1-s bins on a circle around the UAV area's centre, drawn from the model."""
    field = Field.load()
    cx, cy = field.uav_area.centroid.x, field.uav_area.centroid.y
    bins = []
    for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        e, nn, u = cx + 80 * math.sin(a), cy + 80 * math.cos(a), 40.0
        de, dn, du = rover[0] - e, rover[1] - nn, model.rover_height_m - u
        d = math.sqrt(de * de + dn * dn + du * du)
        el = antenna_elevation_deg(np.array([de]), np.array([dn]), np.array([du]))[0]
        p = level_db + float(model.base_db(np.array([d]), np.array([el]))[0]) + rng.normal(0, 4.0)
        bins.append(Bin(float(k), e, nn, u, 0.0, 0.0, 0.0, 30, 30, p, 72.0))
    return SimpleNamespace(bins=bins, rover_east_m=rover[0], rover_north_m=rover[1]), field


def test_measurement_loglik_at_truth_is_the_grid_posteriors_evidence_at_that_cell(rng):
    """The one-cell likelihood equals the full grid's unnormalised log-evidence at the same cell
    (tempering and novelty weights on), and a level prior far from the truth lowers it."""
    model = replace(load_model(), tempering=0.5)
    field = Field.load()
    cells = grid_cells(field.rover_area, 8.0)
    rover = tuple(cells[len(cells) // 3])   # a cell centre, so both computations see the same point
    fb, _ = _flight(rng, model, rover, model.level_mean_db)
    got = rc.measurement_loglik_at_truth(fb, model, 600.0)
    post = GridPosterior(model, field.rover_area, 8.0)
    for b in fb.bins:
        post.update(b)
    k = int(np.argmin(np.hypot(post.cells[:, 0] - rover[0], post.cells[:, 1] - rover[1])))
    assert np.hypot(*(post.cells[k] - rover)) < 1e-9
    want = float(logsumexp(post.loglik[k] + post.log_prior_level))
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
    wrong = replace(model, level_mean_db=model.level_mean_db + 12.0, level_sd_db=1.0)
    assert rc.measurement_loglik_at_truth(fb, wrong, 600.0) < got - 5.0
    # only the bins up to the deadline count
    early = rc.measurement_loglik_at_truth(fb, model, 30.0)
    short = SimpleNamespace(bins=[b for b in fb.bins if b.t_s <= 30.0], rover_east_m=rover[0], rover_north_m=rover[1])
    assert early == pytest.approx(rc.measurement_loglik_at_truth(short, model, 600.0), rel=1e-12)


def _tables(n, inner_err, inner_ll, outer_err):
    """Synthetic nested tables: every result of a setting (s, c) takes the given functions' values."""
    smooths = [kw["excess_smooth"] for kw in est_cli.FIT_CANDIDATES]
    n_cand = len(est_cli.CANDIDATES)

    def res(err, ll):
        return {"180": {"err": 2 * err, "r90": 50.0, "logdens": -err},
                "600": {"err": err, "r90": 50.0, "logdens": -err, "meas_loglik": ll}}

    inner, outer = {}, {}
    for s in smooths:
        for sub in itertools.combinations(range(n), n - 2):
            for k in set(range(n)) - set(sub):
                inner[(frozenset(sub), s, k)] = [res(inner_err(s, c), inner_ll(s, c)) for c in range(n_cand)]
        for sub in itertools.combinations(range(n), n - 1):
            (i,) = set(range(n)) - set(sub)
            outer[(frozenset(sub), s, i)] = [res(outer_err(s, c), 0.0) for c in range(n_cand)]
    return inner, outer, smooths


def test_selection_by_criterion_on_synthetic_tables():
    """The shipped criterion takes the inner argmin of the final error; the likelihood criterion
    the argmax of the measurement likelihood; the two-stage one the smoothness by likelihood and
    then the estimator setting by error; fixed settings report their outer results."""
    n = 4
    smooths = [kw["excess_smooth"] for kw in est_cli.FIT_CANDIDATES]
    best_err = (smooths[1], 3)     # the smallest inner error
    best_ll = (smooths[2], 0)      # the largest inner likelihood
    err = lambda s, c: 5.0 if (s, c) == best_err else 10.0 + c + smooths.index(s)  # noqa: E731
    ll = lambda s, c: 0.0 if (s, c) == best_ll else -10.0 - c  # noqa: E731
    # with the smoothness fixed at best_ll's, the error prefers candidate 2
    err2 = lambda s, c: err(s, c) if s != best_ll[0] else (7.0 if c == 2 else 12.0)  # noqa: E731
    outer_err = lambda s, c: 100.0 * smooths.index(s) + c  # noqa: E731  (identifies the pick)
    inner, outer, _ = _tables(n, err2, ll, outer_err)
    out = rc.held_out_by_criterion(inner, outer, n)
    pick = lambda name: {(r["settings"]["excess_smooth"], r["final_m"]) for r in out["criteria"][name]}  # noqa: E731
    assert pick("mean final error (shipped)") == {(best_err[0], outer_err(*best_err))}
    assert pick("held-out measurement log-likelihood at the truth") == {(best_ll[0], outer_err(*best_ll))}
    assert pick(rc.HYBRID) == {(best_ll[0], outer_err(best_ll[0], 2))}
    assert len(out["fixed"]) == len(smooths) * len(est_cli.CANDIDATES)
    for key, rows in out["fixed"].items():
        assert len(rows) == n and len({r["final_m"] for r in rows}) == 1
