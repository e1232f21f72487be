"""How much the held-out replay figure depends on how the settings are chosen (issue #6).

``python -m search.estimators lofo`` chooses three settings (the excess loss's smoothness, the
level prior's floor, the lock logistic's widening) for each held-out flight by an inner
leave-one-flight-out on the other seven, with one criterion: the inner flights' mean final
error. This script runs that nested leave-one-flight-out once with every inner and outer table
recorded, then reports the held-out result that each of several selection criteria would give
(among them the held-out measurement likelihood with the rover at its true position), and
every fixed setting's. With eight flights the spread between reasonable criteria is the
selection noise of the held-out figure. It is a measurement, not a tuning loop: the shipped
criterion stays the inner mean final error whatever this prints.

Each fit on a 6-flight subset serves two outer folds, so the 168 inner fits of the plain loop
are 84 here (plus 24 outer fits), on ``--workers`` processes. The first criterion reproduces
``python -m search.estimators lofo`` exactly (same fits, same replays, same grids).

Run ``python bench/replay_criteria.py [--workers 2] [--json] [--out F.json]``; about 32
CPU-minutes (measured 2026-12-17: 16 minutes on 2 workers).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from search.estimators import __main__ as est_cli  # noqa: E402
from search.estimators._logsum import logsumexp  # noqa: E402
from search.estimators.model import load_model  # noqa: E402
from search.field import Field  # noqa: E402

__all__ = ["main", "CRITERIA", "HYBRID", "nested_tables", "held_out_by_criterion", "measurement_loglik_at_truth"]

FLIGHTS = REPO.parent / "shared" / "data" / "afar2023" / "flights"
DEADLINES_S = (180.0, 600.0)
OUTER_CELL_M = 4.0  # replay_flight's grid


def _mean_err(rs, dl="600"):
    return float(np.mean([x[dl]["err"] for x in rs]))


# each maps the inner held-out results of one setting (one dict per inner flight) to a score, lower better
CRITERIA = {
    "mean final error (shipped)": _mean_err,
    "median final error": lambda rs: float(np.median([x["600"]["err"] for x in rs])),
    "mean log final error": lambda rs: float(np.mean([np.log(x["600"]["err"]) for x in rs])),
    "mean fast + final error": lambda rs: _mean_err(rs, "180") + _mean_err(rs),
    "log score at the truth, final": lambda rs: -float(np.mean([x["600"]["logdens"] for x in rs])),
    "log score at the truth, fast + final": lambda rs: -float(np.mean([x["180"]["logdens"] + x["600"]["logdens"]
                                                                        for x in rs])),
}


def _meas_ll(rs):
    return -float(np.mean([x["600"]["meas_loglik"] for x in rs]))


CRITERIA["held-out measurement log-likelihood at the truth"] = _meas_ll
# a two-stage criterion (the whole grid at once, see held_out_by_criterion): the excess loss's
# smoothness, a setting of the measurement model, by the measurement likelihood at the truth;
# the estimator's settings then by the mean final error
HYBRID = "smoothness by measurement likelihood, the rest by mean final error"

_STATE: dict = {}


def _init(paths: list[str]) -> None:
    field = Field.load()
    _STATE.update(field=field, fbs=est_cli._prepare([Path(p) for p in paths], field),
                  tempering=load_model().tempering)


def _fit_task(job):
    subset, fit_kw = job
    return (subset, fit_kw["excess_smooth"]), est_cli._fit([_STATE["fbs"][j] for j in subset], **fit_kw)


def measurement_loglik_at_truth(fb, model, deadline_s: float) -> float:
    """Log-likelihood of a flight's bins up to *deadline_s* with the rover at its true position,
    the transmit level marginalised over the model's prior (tempering and novelty weights as in
    the posterior): how well the measurement model predicts the flight's readings."""
    half = 0.5
    cell = shapely.box(fb.rover_east_m - half, fb.rover_north_m - half, fb.rover_east_m + half, fb.rover_north_m + half)
    _, post = next(est_cli.posteriors_at(fb, model, cell, [deadline_s], 2 * half))
    return float(logsumexp(post.loglik[0] + post.log_prior_level))


def _eval_task(job):
    """Errors, 90 % radii and log posterior density at the truth (per m^2) at both deadlines,
    and the measurement log-likelihood at the truth (final deadline)."""
    key, model, k, cell_m = job
    fb, area = _STATE["fbs"][k], _STATE["field"].rover_area
    out = []
    for cand in est_cli.CANDIDATES:
        m = replace(model, tempering=_STATE["tempering"], **cand)
        res, at = {}, None
        for dl, post in est_cli.posteriors_at(fb, m, area, DEADLINES_S, cell_m):
            if at is None:
                at = int(np.argmin(np.hypot(post.cells[:, 0] - fb.rover_east_m, post.cells[:, 1] - fb.rover_north_m)))
            e = post.estimate()
            res[str(int(dl))] = {"err": float(np.hypot(e.east_m - fb.rover_east_m, e.north_m - fb.rover_north_m)),
                                 "r90": e.radius90_m,
                                 "logdens": float(post.cell_log_posterior()[at] - 2 * np.log(cell_m))}
        res["600"]["meas_loglik"] = measurement_loglik_at_truth(fb, m, max(DEADLINES_S))
        out.append(res)
    return key, k, out


def nested_tables(paths: list[Path], workers: int = 2, log=print) -> tuple[dict, dict]:
    """Inner tables ``{(subset, smooth, flight): [per candidate]}`` on 6-flight fits and outer ones on 7."""
    n = len(paths)
    fits = [(s, kw) for size in (n - 2, n - 1) for s in itertools.combinations(range(n), size)
            for kw in est_cli.FIT_CANDIDATES]
    t0 = time.time()
    with Pool(workers, initializer=_init, initargs=([str(p) for p in paths],)) as pool:
        models = dict(pool.imap_unordered(_fit_task, fits))
        log(f"{len(models)} fits in {time.time() - t0:.0f} s")
        jobs = []
        for (subset, smooth), model in models.items():
            left = [k for k in range(n) if k not in subset]
            cell = est_cli.INNER_CELL_M if len(subset) == n - 2 else OUTER_CELL_M
            jobs += [((subset, smooth), model, k, cell) for k in left]
        inner, outer = {}, {}
        for i, ((subset, smooth), k, res) in enumerate(pool.imap_unordered(_eval_task, jobs)):
            (inner if len(subset) == n - 2 else outer)[(frozenset(subset), smooth, k)] = res
            if (i + 1) % 24 == 0:
                log(f"{i + 1}/{len(jobs)} replays, {time.time() - t0:.0f} s")
    return inner, outer


def held_out_by_criterion(inner: dict, outer: dict, n: int) -> dict:
    """For each criterion and each fixed setting: the held-out result of every flight."""
    smooths = [kw["excess_smooth"] for kw in est_cli.FIT_CANDIDATES]
    n_cand = len(est_cli.CANDIDATES)
    grid = [(s, c) for s in smooths for c in range(n_cand)]  # settings_grid's order

    def outcome(i, s, c):
        r = outer[(frozenset(k for k in range(n) if k != i), s, i)][c]
        return {"fast_m": r["180"]["err"], "final_m": r["600"]["err"], "final_inside90": r["600"]["err"] <= r["600"]["r90"],
                "settings": {"excess_smooth": s, **est_cli.CANDIDATES[c]}}

    out: dict = {"criteria": {}, "fixed": {}}
    for name, score in CRITERIA.items():
        per = []
        for i in range(n):
            others = [k for k in range(n) if k != i]

            def inner_score(sc, others=others):
                s, c = sc
                return score([inner[(frozenset(o for o in others if o != k), s, k)][c] for k in others])

            s, c = min(grid, key=inner_score)  # ties: the first in the grid's order, as select_settings
            per.append(outcome(i, s, c))
        out["criteria"][name] = per
    per = []
    for i in range(n):
        others = [k for k in range(n) if k != i]

        def rows(s, c, others=others):
            return [inner[(frozenset(o for o in others if o != k), s, k)][c] for k in others]

        s_best = min(smooths, key=lambda s: min(_meas_ll(rows(s, c)) for c in range(n_cand)))
        c_best = min(range(n_cand), key=lambda c: _mean_err(rows(s_best, c)))
        per.append(outcome(i, s_best, c_best))
    out["criteria"][HYBRID] = per
    for s, c in grid:
        out["fixed"][json.dumps({"excess_smooth": s, **est_cli.CANDIDATES[c]})] = [outcome(i, s, c) for i in range(n)]
    return out


def _summary(per: list[dict]) -> dict:
    return {"final_mean_m": float(np.mean([p["final_m"] for p in per])),
            "fast_mean_m": float(np.mean([p["fast_m"] for p in per])),
            "final_coverage90": float(np.mean([p["final_inside90"] for p in per]))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/replay_criteria.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--flights", type=Path, default=FLIGHTS, help="folder of testbed_*.csv with sidecars")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    paths = sorted(args.flights.glob("testbed_*.csv"))
    if len(paths) < 3:
        print(f"error: fewer than 3 flights under {args.flights}", file=sys.stderr)
        return 2

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.time()
    inner, outer = nested_tables(paths, args.workers, log)
    res = held_out_by_criterion(inner, outer, len(paths))
    doc = {"flights": [q.stem for q in paths], "wall_s": time.time() - t0,
           "criteria": {k: {"summary": _summary(v), "flights": v} for k, v in res["criteria"].items()},
           "fixed": {k: {"summary": _summary(v), "flights": v} for k, v in res["fixed"].items()}}
    if args.out:
        args.out.write_text(json.dumps(doc, indent=2))
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
        return 0
    names = [q.stem.replace("testbed_", "") for q in paths]
    print("| selection | mean final (m) | mean fast (m) | final cov90 | " + " | ".join(names) + " |")
    print("| --- | ---: | ---: | ---: | " + " | ".join("---:" for _ in names) + " |")
    for title, table in (("criterion", doc["criteria"]), ("fixed", doc["fixed"])):
        for k, v in table.items():
            s = v["summary"]
            print(f"| {title}: {k} | {s['final_mean_m']:.2f} | {s['fast_mean_m']:.1f} | {s['final_coverage90']:.2f} | "
                  + " | ".join(f"{x['final_m']:.1f}" for x in v["flights"]) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
