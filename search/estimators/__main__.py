"""``python -m search.estimators``: fit the measurement model, and measure it leave-one-flight-out.

Commands
--------
``fit --flights F.csv ... [--leave-out NAME] [--out PATH]``
    Fit the model on the flights (sidecars give the truth), calibrate the tempering on them
    (leave-one-flight-out posteriors) and write the TOML (default: the shipped
    ``search/estimators/data/testbed2023.toml``).
``fit --profile NAME [--n-flights 12] [--seed 1] [--out PATH]``
    Fit on synthetic survey flights flown through the mission engine on a simulated channel
    profile (the tempering calibrated on 6 further flights); default output
    ``search/estimators/data/sim-NAME.toml``.
``lofo --flights F.csv ... [--estimator NAME] [--json]``
    For each flight: fit on the others, replay causally on it; print the table of errors.
"""

from __future__ import annotations

import argparse
import glob
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from search.errors import SearchError

__all__ = ["main", "fit_flights", "fit_profile", "lofo"]

DEFAULT_FLIGHTS = "../shared/data/afar2023/flights/testbed_*.csv"
SMOOTH = 2.0
BASE = {"novelty_radius_m": 20.0, "novelty_count": 5.0}


def _expand(patterns: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in patterns:
        hits = sorted(glob.glob(p))
        out.extend(Path(h) for h in (hits or [p]))
    return out


def fit_flights(paths: list[Path], field, *, calibrate: bool = True, source: str = "", progress=None):
    """Fit a model on *paths*; with *calibrate*, choose the tempering leave-one-flight-out."""
    from search.estimators.fit import calibrate_tempering, checkpoint_logliks, fit_model, prepare_flight
    from search.estimators.model import MeasurementModel
    from search.flightlogs import read_flight

    base = MeasurementModel(**BASE)
    fbs = [prepare_flight(read_flight(p), field.frame, base) for p in paths]
    model = fit_model(fbs, base, smooth=SMOOTH, source=source)
    cov = {}
    if calibrate and len(fbs) >= 3:
        items = []
        for i, fb in enumerate(fbs):
            mi = fit_model([x for j, x in enumerate(fbs) if j != i], base, smooth=SMOOTH)
            post, lls = checkpoint_logliks(fb, mi, field.rover_area)
            items.append((post, lls, (fb.rover_east_m, fb.rover_north_m)))
            if progress:
                progress(i + 1, len(fbs))
        t, cov = calibrate_tempering(items)
        model = replace(model, tempering=t)
    return model, cov


def fit_profile(profile: str, field, n_flights: int = 12, seed: int = 1, *, calibrate: bool = True):
    """Fit a model on synthetic survey flights of a simulated *profile* (see :mod:`.simfit`)."""
    from search.estimators.fit import calibrate_tempering, checkpoint_logliks, fit_model
    from search.estimators.model import MeasurementModel
    from search.estimators.simfit import simulate_flights

    base = MeasurementModel(**BASE)
    cmd = f"python -m search.estimators fit --profile {profile} --n-flights {n_flights} --seed {seed}"
    model = fit_model(simulate_flights(profile, n_flights, seed, base), base, smooth=SMOOTH, source=cmd)
    cov = {}
    if calibrate:
        items = []
        for fb in simulate_flights(profile, 6, seed + 1000, base):
            post, lls = checkpoint_logliks(fb, model, field.rover_area)
            items.append((post, lls, (fb.rover_east_m, fb.rover_north_m)))
        t, cov = calibrate_tempering(items)
        model = replace(model, tempering=t)
    return model, cov


def lofo(paths: list[Path], field, estimator: str = "bayes", tempering: float | None = None) -> list[dict]:
    """Leave-one-flight-out replay: one record per flight (see :func:`replay_flight`).

    Each flight is replayed with a model fitted on the other flights. The tempering (one
    scalar) is taken from the shipped model unless given: re-calibrating it inside every fold
    costs 8x more and moves the errors little.
    """
    from search.estimators.model import load_model
    from search.estimators.replay import replay_flight
    from search.flightlogs import read_flight

    t = load_model().tempering if tempering is None else tempering
    out = []
    for i, p in enumerate(paths):
        others = [q for j, q in enumerate(paths) if j != i]
        model, _ = fit_flights(others, field, calibrate=False)
        model = replace(model, tempering=t)
        rec = replay_flight(read_flight(p), field, estimator, model)
        rec["model_tempering"] = model.tempering
        out.append(rec)
    return out


def summarise(records: list[dict]) -> dict:
    """Mean/median errors per deadline, overall and for flights that passed within 25 m."""
    out = {}
    for k, dl in enumerate(("fast", "final")):
        errs = [r["estimates"][k]["error_m"] for r in records if r["estimates"][k].get("error_m") is not None]
        near = [r["estimates"][k]["error_m"] for r in records
                if r["estimates"][k].get("closest_approach_m") is not None
                and r["estimates"][k]["closest_approach_m"] <= 25.0]
        cover = [r["estimates"][k]["inside90"] for r in records if r["estimates"][k].get("inside90") is not None]
        out[dl] = {"mean_m": float(np.mean(errs)) if errs else None,
                   "median_m": float(np.median(errs)) if errs else None,
                   "mean_near25_m": float(np.mean(near)) if near else None, "n_near25": len(near),
                   "coverage90": float(np.mean(cover)) if cover else None, "n": len(errs)}
    return out


def _table(records: list[dict]) -> str:
    lines = ["| flight | fast (m) | r90 | final (m) | r90 | closest before final (m) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for r in records:
        f, g = r["estimates"][0], r["estimates"][-1]
        r90 = lambda x: "-" if x.get("radius90_m") is None else f"{x['radius90_m']:.0f}"  # noqa: E731
        lines.append(f"| {r['flight']} | {f.get('error_m', float('nan')):.1f} | {r90(f)} | "
                     f"{g.get('error_m', float('nan')):.1f} | {r90(g)} | {g.get('closest_approach_m') or float('nan'):.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Entry point of ``python -m search.estimators``."""
    parser = argparse.ArgumentParser(prog="python -m search.estimators", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    pf = sub.add_parser("fit", help="fit the measurement model on flights with known rover")
    pf.add_argument("--flights", nargs="+", default=[DEFAULT_FLIGHTS], help="flight files or globs")
    pf.add_argument("--leave-out", action="append", default=[], help="flight stem to exclude (repeatable)")
    pf.add_argument("--out", type=Path, default=None, help="output TOML (default: the shipped model)")
    pf.add_argument("--no-calibrate", action="store_true", help="keep tempering = 1")
    pf.add_argument("--profile", default=None, help="fit on synthetic flights of this channel profile instead")
    pf.add_argument("--n-flights", type=int, default=12, help="synthetic training flights (with --profile)")
    pf.add_argument("--seed", type=int, default=1, help="seed of the synthetic flights (with --profile)")
    pl = sub.add_parser("lofo", help="leave-one-flight-out replay of the flights")
    pl.add_argument("--flights", nargs="+", default=[DEFAULT_FLIGHTS])
    pl.add_argument("--estimator", default="bayes")
    pl.add_argument("--tempering", type=float, default=None, help="override the shipped model's tempering")
    pl.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from search.field import Field

    try:
        field = Field.load()
        paths = [p for p in _expand(args.flights) if p.stem not in set(getattr(args, "leave_out", []))]
        if not paths:
            raise SearchError("no flight files matched")
        if args.cmd == "fit" and args.profile:
            from search.estimators.model import DATA_DIR

            model, cov = fit_profile(args.profile, field, args.n_flights, args.seed,
                                     calibrate=not args.no_calibrate)
            out = args.out or DATA_DIR / f"sim-{args.profile}.toml"
            model.save(out)
            print(f"wrote {out} (tempering {model.tempering}, coverage by tempering {cov})")
            return 0
        if args.cmd == "fit":
            from search.estimators.model import DEFAULT_MODEL

            cmd = "python -m search.estimators fit --flights " + " ".join(p.name for p in paths)
            model, cov = fit_flights(paths, field, calibrate=not args.no_calibrate, source=cmd)
            out = args.out or DEFAULT_MODEL
            out.parent.mkdir(parents=True, exist_ok=True)
            model.save(out)
            print(f"wrote {out} (tempering {model.tempering}, coverage by tempering {cov})")
            return 0
        records = lofo(paths, field, args.estimator, args.tempering)
        summary = summarise(records)
        if args.json:
            json.dump({"flights": records, "summary": summary}, sys.stdout, indent=2)
            print()
        else:
            print(_table(records))
            print(json.dumps(summary, indent=2))
        return 0
    except SearchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
