"""The search targets of issue #6, measured (a benchmark script, not a test).

Run ``python bench/targets.py`` (add ``--quick`` for a short look, ``--json`` for machines).

Parts (``--parts``, default all):

``testbed``
    ``foxhunt`` on the ``testbed`` profile, measurement fidelity, >= 24 rovers drawn uniformly
    over the *whole* rover area (shapely, seeded by ``--rover-seed``). Targets: mean fast
    <= 25 m, mean final <= 10 m, 90th percentile final <= 25 m, zero violations.
``twin2023``
    The same on ``twin2023``. Targets: mean fast <= 10 m, mean final <= 1.5 m.
``replay``
    The shared real testbed flights, each replayed causally with a measurement model fitted
    on the other flights (leave one flight out). Targets: mean final <= 20 m, and <= 10 m on
    the flights whose path passed within 25 m of the rover before the deadline.

Every mission also reports its error against the Cramer-Rao bound for its own trajectory
(:mod:`search.estimators.crb`, the model the strategy used, at the true rover) and whether the
reported 90 % radius held the truth (the coverage). CPU seconds per mission are reported
(``time.process_time``), not wall time: the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from search.estimators.model import POINT_ESTIMATES  # noqa: E402
from search.estimators.crb import crb_rms_m  # noqa: E402
from search.field import Field  # noqa: E402
from search.errors import ConfigError  # noqa: E402
from search.mission import MissionConfig, run_mission  # noqa: E402
from search.mission_cli import parse_options  # noqa: E402

__all__ = ["main", "draw_rovers", "run_profile", "run_replay", "TARGETS"]

FLIGHTS = REPO.parent / "shared" / "data" / "afar2023" / "flights"
TARGETS = {
    "testbed": {"fast_mean_m": 25.0, "final_mean_m": 10.0, "final_p90_m": 25.0, "violations": 0},
    "twin2023": {"fast_mean_m": 10.0, "final_mean_m": 1.5, "violations": 0},
    "replay": {"final_mean_m": 20.0, "final_mean_near25_m": 10.0},
}


def draw_rovers(field: Field, n: int, rng: np.random.Generator) -> list[tuple[float, float]]:
    """*n* rover positions (ENU m) uniform over the rover area (rejection sampling on its box)."""
    x0, y0, x1, y1 = field.rover_area.bounds
    out: list[tuple[float, float]] = []
    while len(out) < n:
        e, nn = rng.uniform(x0, x1, 64), rng.uniform(y0, y1, 64)
        inside = shapely.contains_xy(field.rover_area, e, nn)
        out.extend((float(a), float(b)) for a, b in zip(e[inside], nn[inside]))
    return out[:n]


MAX_MISSIONS = 1000
MAX_WORKERS = 64


def _mission(field: Field, profile: str, e: float, n: float, seed: int, strategy: str,
             options: dict | None = None) -> dict:
    c = field.to_coordinate(e, n, 0.0)
    cfg = MissionConfig(strategy=strategy, rover=f"{c.lat:.9f},{c.lon:.9f}", profile=profile, seed=seed,
                        fidelity="measurement", options=dict(options or {}))
    cpu0 = time.process_time()
    res = run_mission(cfg)
    cpu = time.process_time() - cpu0
    rec = res.record
    row = {"rover_east_m": round(e, 2), "rover_north_m": round(n, 2), "seed": seed,
           "in_uav_area": bool(field.in_uav_area(e, n)), "violations": int(rec["violations"]),
           "cpu_s": round(cpu, 2)}
    est = getattr(res.strategy, "estimator", None)
    for key, dl in (("fast", cfg.fast_deadline_s), ("final", cfg.final_deadline_s)):
        d = rec[key]
        row[f"{key}_m"] = d["error_m"]
        if d.get("lat") is not None:  # where the estimate was (ENU m): the error's direction
            ee, en, _ = field.to_enu(d["lat"], d["lon"], 0.0)
            row[f"{key}_east_m"], row[f"{key}_north_m"] = round(float(ee), 2), round(float(en), 2)
        row[f"{key}_r90_m"] = d["radius90_m"]
        row[f"{key}_inside90"] = (None if d["error_m"] is None or d["radius90_m"] is None
                                  else bool(d["error_m"] <= d["radius90_m"]))
        if est is not None:
            bins = [b for b in est.bins if b.t_s <= dl]
            for suffix, tempered in (("crb_m", True), ("crb_indep_m", False)):
                crb = crb_rms_m(bins, est.model, e, n, tempered=tempered)
                row[f"{key}_{suffix}"] = crb if math.isfinite(crb) else None
    if est is not None:
        row["model"] = est.chosen
    return row


def _stats(rows: list[dict], key: str) -> dict:
    v = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
    if len(v) == 0:
        return {"n": 0}
    return {"n": int(len(v)), "mean": float(v.mean()), "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def _summary(rows: list[dict]) -> dict:
    out = {"missions": len(rows), "violations": int(sum(r["violations"] for r in rows)),
           "cpu_s_per_mission": float(np.mean([r["cpu_s"] for r in rows]))}
    for key in ("fast", "final"):
        out[key] = _stats(rows, f"{key}_m")
        cov = [r[f"{key}_inside90"] for r in rows if r.get(f"{key}_inside90") is not None]
        out[key]["coverage90"] = float(np.mean(cov)) if cov else None
        ratio = [r[f"{key}_m"] / r[f"{key}_crb_m"] for r in rows if r.get(f"{key}_crb_m")]
        crb = [r[f"{key}_crb_m"] for r in rows if r.get(f"{key}_crb_m")]
        out[key]["crb_median_m"] = float(np.median(crb)) if crb else None
        out[key]["error_over_crb_median"] = float(np.median(ratio)) if ratio else None
        ind = [r[f"{key}_crb_indep_m"] for r in rows if r.get(f"{key}_crb_indep_m")]
        out[key]["crb_indep_median_m"] = float(np.median(ind)) if ind else None
    return out


def _check(part: str, s: dict) -> dict:
    t = TARGETS[part]
    got = {"fast_mean_m": s.get("fast", {}).get("mean"), "final_mean_m": s.get("final", {}).get("mean"),
           "final_p90_m": s.get("final", {}).get("p90"), "violations": s.get("violations"),
           "final_mean_near25_m": s.get("final", {}).get("mean_near25")}
    return {k: {"target": v, "measured": got[k], "met": got[k] is not None and got[k] <= v} for k, v in t.items()}


def _mission_job(job: tuple) -> dict:
    """One mission in a worker process (loading the field takes under 1 ms)."""
    return _mission(Field.load(), *job)


def run_profile(profile: str, n: int, rover_seed: int, seed0: int, strategy: str = "foxhunt",
                log=print, workers: int = 1, options: dict | None = None) -> dict:
    """Fly *n* random-rover missions on *profile*; return rows, summary and target check.

    *options* are the strategy's options (``--option KEY=VALUE``).

    With *workers* > 1 the missions run on a process pool; each is seeded on its own, so the
    rows are the same as one process gives, in the same order.
    """
    field = Field.load()
    rovers = draw_rovers(field, n, np.random.default_rng(rover_seed))
    jobs = [(profile, e, nn, seed0 + k, strategy, options) for k, (e, nn) in enumerate(rovers)]
    rows = []
    with ProcessPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        done = pool.map(_mission_job, jobs) if pool else (_mission(field, *job) for job in jobs)
        for k, ((e, nn), row) in enumerate(zip(rovers, done)):
            rows.append(row)
            log(f"{profile} {k + 1}/{n}: rover ({e:.0f}, {nn:.0f}) fast {row['fast_m']:.1f} m final "
                f"{row['final_m']:.1f} m (r90 {row['final_r90_m']:.0f}, "
                f"crb {row.get('final_crb_m') or float('nan'):.1f}) viol {row['violations']} cpu {row['cpu_s']:.1f} s")
    s = _summary(rows)
    return {"rows": rows, "summary": s, "targets": _check(profile, s)}


def run_replay(log=print, point_estimate: str | None = None) -> dict:
    """Leave-one-flight-out replay of the shared testbed flights (*point_estimate*: see
    :func:`search.estimators.__main__.lofo`)."""
    from search.estimators.__main__ import lofo, summarise

    paths = sorted(FLIGHTS.glob("testbed_*.csv"))
    if not paths:
        return {"skipped": f"no flights under {FLIGHTS}"}
    cpu0 = time.process_time()
    recs = lofo(paths, Field.load(), point_estimate=point_estimate)
    rows = []
    for r in recs:
        f, g = r["estimates"][0], r["estimates"][-1]
        rows.append({"flight": r["flight"], "fast_m": f["error_m"], "fast_r90_m": f["radius90_m"],
                     "final_m": g["error_m"], "final_r90_m": g["radius90_m"], "final_inside90": g["inside90"],
                     "closest_before_final_m": g["closest_approach_m"],
                     "closest_before_fast_m": f["closest_approach_m"]})
        log(f"replay {r['flight']}: fast {f['error_m']:.1f} m, final {g['error_m']:.1f} m "
            f"(closest {g['closest_approach_m']:.0f} m)")
    s = summarise(recs)
    s["final"]["mean"] = s["final"]["mean_m"]
    s["final"]["mean_near25"] = s["final"]["mean_near25_m"]
    s["fast"]["mean"] = s["fast"]["mean_m"]
    s["cpu_s"] = time.process_time() - cpu0
    return {"rows": rows, "summary": s, "targets": _check("replay", s)}


def _markdown(results: dict) -> str:
    out = []
    for part in ("testbed", "twin2023"):
        if part not in results:
            continue
        s = results[part]["summary"]
        out.append(f"**{part}** ({s['missions']} random rovers, {s['violations']} violations, "
                   f"{s['cpu_s_per_mission']:.1f} CPU-s per mission)\n")
        out.append("| deadline | mean (m) | median (m) | p90 (m) | max (m) | 90% coverage | median CRB (m) | "
                   "median error/CRB | median CRB, independent bins (m) |")
        out.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for key in ("fast", "final"):
            x = s[key]
            crb = "-" if x["crb_median_m"] is None else f"{x['crb_median_m']:.2f}"
            ratio = "-" if x["error_over_crb_median"] is None else f"{x['error_over_crb_median']:.1f}"
            ind = "-" if x["crb_indep_median_m"] is None else f"{x['crb_indep_median_m']:.2f}"
            out.append(f"| {key} | {x['mean']:.1f} | {x['median']:.1f} | {x['p90']:.1f} | {x['max']:.1f} | "
                       f"{x['coverage90']:.2f} | {crb} | {ratio} | {ind} |")
        out.append("")
    if "replay" in results and "rows" in results["replay"]:
        out.append("| flight | fast (m) | final (m) | r90 final (m) | closest before final (m) |")
        out.append("| --- | --- | --- | --- | --- |")
        for r in results["replay"]["rows"]:
            out.append(f"| {r['flight']} | {r['fast_m']:.1f} | {r['final_m']:.1f} | {r['final_r90_m']:.0f} | "
                       f"{r['closest_before_final_m']:.0f} |")
        out.append("")
    for part, res in results.items():
        for k, v in res.get("targets", {}).items():
            m = "-" if v["measured"] is None else f"{v['measured']:.2f}"
            out.append(f"- {part} {k}: {m} (target <= {v['target']}) {'met' if v['met'] else 'MISSED'}")
    return "\n".join(out)


def main(argv=None) -> int:
    """Run the targets; print a Markdown report (or JSON with ``--json``)."""
    p = argparse.ArgumentParser(prog="python bench/targets.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default="testbed,twin2023,replay", help="comma-separated parts to run")
    p.add_argument("--testbed", type=int, default=24, help="random rovers on testbed (default 24)")
    p.add_argument("--twin", type=int, default=12, help="random rovers on twin2023 (default 12)")
    p.add_argument("--rover-seed", type=int, default=2023, help="seed of the rover draw")
    p.add_argument("--seed", type=int, default=100, help="first mission seed (one per mission)")
    p.add_argument("--strategy", default="foxhunt")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="strategy option for the missions (repeatable), e.g. --option point_estimate=median")
    p.add_argument("--point-estimate", choices=POINT_ESTIMATES, default=None,
                   help="the point the replay part's models report (default: the fit's, mean)")
    p.add_argument("--workers", type=int, default=1, help="processes for the missions (same rows as 1)")
    p.add_argument("--quick", action="store_true", help="4 + 3 missions, no replay")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = p.parse_args(argv)
    parts = [x.strip() for x in args.parts.split(",") if x.strip()]
    if args.quick:
        args.testbed, args.twin = 4, 3
        parts = [x for x in parts if x != "replay"]
    if not (0 <= args.testbed <= MAX_MISSIONS and 0 <= args.twin <= MAX_MISSIONS):
        p.error(f"--testbed and --twin must be within [0, {MAX_MISSIONS}] missions")
    if not 1 <= args.workers <= MAX_WORKERS:
        p.error(f"--workers must be within [1, {MAX_WORKERS}]")
    if args.seed < 0 or args.rover_seed < 0:
        p.error("--seed and --rover-seed must be >= 0 (numpy seeds)")
    if not parts:
        p.error("--parts names no part")
    if args.out is not None and (args.out.is_dir() or not args.out.parent.is_dir()):
        p.error(f"--out {args.out}: need a file path in an existing folder")
    try:
        options = parse_options(args.option)
    except ConfigError as exc:
        p.error(str(exc))
    unknown = set(parts) - set(TARGETS)
    if unknown:
        p.error(f"unknown parts {sorted(unknown)} (choose from {', '.join(TARGETS)})")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    results: dict = {}
    for part in parts:
        if part == "replay":
            results[part] = run_replay(log, args.point_estimate)
        else:
            n = args.testbed if part == "testbed" else args.twin
            results[part] = run_profile(part, n, args.rover_seed, args.seed, args.strategy, log, args.workers,
                                        options)
    doc = {"strategy": args.strategy, "options": options, "point_estimate": args.point_estimate,
           "rover_seed": args.rover_seed, "first_seed": args.seed, "results": results}
    if args.out:
        args.out.write_text(json.dumps(doc, indent=2))
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
    else:
        print(_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
