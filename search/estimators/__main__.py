"""``python -m search.estimators``: fit the measurement model, and measure it leave-one-flight-out.

Commands
--------
``fit --flights F.csv ... [--leave-out NAME] [--out PATH]``
    Fit the model on the flights (sidecars give the truth), calibrate the tempering on them
    (leave-one-flight-out posteriors) and write the TOML (default: the shipped
    ``search/estimators/data/testbed2023.toml``).
``fit --profile NAME [--n-flights 12] [--seed 1] [--missions N] [--out PATH]``
    Fit on synthetic survey flights flown through the mission engine on a simulated channel
    profile, with the airframe's bearing term (``SIM_AZIMUTH_SMOOTH``; the tempering calibrated
    on 6 further flights; with ``--missions N`` again on N simulated ``foxhunt`` missions flown
    with it, :mod:`search.estimators.missioncal`); default output
    ``search/estimators/data/sim-NAME.toml``.
``lofo --flights F.csv ... [--estimator NAME] [--settings inner|shipped] [--tempering T|inner] [--folds I,J] [--json]``
    For each flight: fit on the others, choose the estimator settings by an inner
    leave-one-flight-out on those others (``--settings inner``, the default) or take the
    shipped model's, replay causally on it; print the table of errors. ``--tempering inner``
    also calibrates the tempering on the others (as ``fit`` does on all flights), so nothing
    of the held-out flight enters its model; ``--folds`` replays only those flights (to split
    the work over processes).

Settings chosen by cross-validation, jointly (:func:`settings_grid`): the smoothness of the
excess loss on distance knots (:data:`FIT_CANDIDATES`, ``excess_smooth``; a setting of the
fit, so one fit per inner fold and value), the level prior's uniform share (``level_floor``)
and the widening of the lock logistic (``lock_width_scale``) (:data:`CANDIDATES`). The
criterion is the mean final (600 s) error of the inner held-out flights, replayed on an
8 m grid; the held-out flight's own errors never enter it. The elevation profile of the
noise scale is fitted (maximum likelihood, ``NOISE_SMOOTH``), not chosen; so are the
excess-loss values on ``EXCESS_KNOTS_M``. ``--settings shipped`` takes the shipped model's
estimator settings and the default ``EXCESS_SMOOTH``. The off-lock power term (``OFFLOCK``)
is off: measured no better held out.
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
from search.estimators.model import POINT_ESTIMATES

__all__ = ["main", "fit_flights", "fit_profile", "lofo", "select_settings", "settings_grid", "posteriors_at",
           "CANDIDATES", "FIT_CANDIDATES"]

DEFAULT_FLIGHTS = "../shared/data/afar2023/flights/testbed_*.csv"
SMOOTH = 2.0
NOISE_SMOOTH = 5.0
EXCESS_KNOTS_M: list[float] | None = [125.0, 175.0, 225.0, 275.0, 325.0, 375.0]   # excess-loss knots (None: no term)
EXCESS_SMOOTH = 10.0  # the default of a plain fit; calibrated fits choose among FIT_CANDIDATES
OFFLOCK = False   # fit the unlocked bins' power model (measured no better held out: off)
BASE = {"novelty_radius_m": 20.0, "novelty_count": 5.0}
CANDIDATES: tuple[dict[str, float], ...] = (
    {"level_floor": 0.02, "lock_width_scale": 1.0},
    {"level_floor": 0.0, "lock_width_scale": 1.0},
    {"level_floor": 0.02, "lock_width_scale": 2.0},
    {"level_floor": 0.0, "lock_width_scale": 2.0},
)
# settings of the fit itself, chosen jointly with CANDIDATES by the inner cross-validation
FIT_CANDIDATES: tuple[dict[str, float], ...] = (
    {"excess_smooth": 1.0},
    {"excess_smooth": 10.0},
    {"excess_smooth": 30.0},
)
INNER_CELL_M = 8.0
# A simulated profile's model fits the airframe's bearing term (first harmonic per elevation knot): the
# survey flights see the rover from every bearing, and the channel's airframe tables vary 12 dB with it
# (measured on 96 testbed missions: fast 15.7 -> 12.3 m, final 11.45 -> 10.28 m). The real-flight fit
# leaves it out: there it did not carry over to a held-out flight (README, replay round 2).
SIM_AZIMUTH_SMOOTH = 5.0


def _split(chosen: dict) -> tuple[dict, dict]:
    """Chosen settings as (keyword arguments of the fit, fields of the model)."""
    fit_keys = {k for c in FIT_CANDIDATES for k in c}
    return ({k: v for k, v in chosen.items() if k in fit_keys},
            {k: v for k, v in chosen.items() if k not in fit_keys})


def _expand(patterns: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in patterns:
        hits = sorted(glob.glob(p))
        out.extend(Path(h) for h in (hits or [p]))
    return out


def _prepare(paths: list[Path], field) -> list:
    from search.estimators.fit import prepare_flight
    from search.estimators.model import MeasurementModel
    from search.flightlogs import read_flight

    base = MeasurementModel(**BASE)
    return [prepare_flight(read_flight(p), field.frame, base) for p in paths]


def _fit(fbs: list, source: str = "", excess_smooth: float = EXCESS_SMOOTH):
    from search.estimators.fit import fit_model
    from search.estimators.model import MeasurementModel

    return fit_model(fbs, MeasurementModel(**BASE), smooth=SMOOTH, noise_smooth=NOISE_SMOOTH, offlock=OFFLOCK,
                     excess_knots_m=EXCESS_KNOTS_M, excess_smooth=excess_smooth, source=source)


def posteriors_at(fb, model, area, deadlines_s, cell_m: float):
    """Yield ``(deadline, posterior)`` after the bins recorded by each deadline, in increasing order
    (a flight's t_s starts at 0); the one posterior is updated in place between yields."""
    from search.estimators.bayes import GridPosterior

    post = GridPosterior(model, area, cell_m)
    j = 0
    for dl in sorted(deadlines_s):
        while j < len(fb.bins) and fb.bins[j].t_s <= dl:
            post.update(fb.bins[j])
            j += 1
        yield dl, post


def _final_error_m(fb, model, area, deadline_s: float, cell_m: float) -> float:
    """Error of the posterior mean after the bins recorded by *deadline_s*."""
    _, post = next(posteriors_at(fb, model, area, [deadline_s], cell_m))
    est = post.estimate()
    return float(np.hypot(est.east_m - fb.rover_east_m, est.north_m - fb.rover_north_m))


def _with_point(model, point_estimate: str | None):
    """*model* with its ``point_estimate`` replaced by *point_estimate* (None: as it is)."""
    return model if point_estimate is None else replace(model, point_estimate=point_estimate)


def settings_grid(candidates=CANDIDATES, fit_candidates=FIT_CANDIDATES) -> list[dict[str, float]]:
    """Every combination of a fit setting and an estimator setting, fit settings outermost."""
    return [{**f, **c} for f in fit_candidates for c in candidates]


def select_settings(fbs: list, field, tempering: float, candidates=CANDIDATES, fit_candidates=FIT_CANDIDATES,
                    cell_m: float = INNER_CELL_M, point_estimate: str | None = None) -> tuple[dict[str, float], list[float]]:
    """The combination of :func:`settings_grid` with the smallest mean final error,
    leave-one-flight-out over *fbs* (one fit per fold and fit setting), the errors those of
    the *point_estimate* (None: the fitted model's, the mean).

    Returns the chosen settings and each combination's mean error (in the grid's order).
    """
    from search.estimators.replay import DEADLINES_S

    errs = np.zeros((len(fit_candidates), len(candidates), len(fbs)))
    for i, fb in enumerate(fbs):
        rest = [x for j, x in enumerate(fbs) if j != i]
        for f, fit_kw in enumerate(fit_candidates):
            mi = _fit(rest, **fit_kw)
            for c, cand in enumerate(candidates):
                m = _with_point(replace(mi, tempering=tempering, **cand), point_estimate)
                errs[f, c, i] = _final_error_m(fb, m, field.rover_area, max(DEADLINES_S), cell_m)
    score = errs.mean(axis=2).ravel()
    return settings_grid(candidates, fit_candidates)[int(np.argmin(score))], [float(x) for x in score]


def fit_flights(paths: list[Path], field, *, calibrate: bool = True, source: str = "", progress=None,
                fbs: list | None = None, selection_tempering: float | None = None,
                point_estimate: str | None = None):
    """Fit a model on *paths*; with *calibrate*, choose the settings and the tempering leave-one-flight-out.

    The settings (:func:`settings_grid`) are chosen first, at *selection_tempering* (default:
    the shipped model's); then the tempering is calibrated for coverage with them. With
    *point_estimate* the model (and every model of the selection) reports that point.
    """
    from search.estimators.fit import calibrate_tempering, checkpoint_logliks
    from search.estimators.model import load_model

    fbs = fbs if fbs is not None else _prepare(paths, field)
    if not (calibrate and len(fbs) >= 3):
        return _with_point(_fit(fbs, source=source), point_estimate), {}
    t_select = load_model().tempering if selection_tempering is None else selection_tempering
    chosen, scores = select_settings(fbs, field, t_select, point_estimate=point_estimate)
    fit_kw, model_kw = _split(chosen)
    model = _with_point(replace(_fit(fbs, source=source, **fit_kw), **model_kw), point_estimate)
    items = []
    for i, fb in enumerate(fbs):
        mi = _with_point(replace(_fit([x for j, x in enumerate(fbs) if j != i], **fit_kw), **model_kw),
                         point_estimate)
        post, lls = checkpoint_logliks(fb, mi, field.rover_area)
        items.append((post, lls, (fb.rover_east_m, fb.rover_north_m)))
        if progress:
            progress(i + 1, len(fbs))
    t, coverage = calibrate_tempering(items)
    model = replace(model, tempering=t)
    cov = {"tempering": coverage, "settings": chosen,
           "settings_mean_final_m": dict(zip(map(str, settings_grid()), scores))}
    return model, cov


MISSION_SEED_OFFSET = 2000  # the calibration missions' rover and mission seeds start at seed + this


def fit_profile(profile: str, field, n_flights: int = 12, seed: int = 1, *, calibrate: bool = True,
                missions: int = 0):
    """Fit a model on synthetic survey flights of a simulated *profile* (see :mod:`.simfit`).

    The tempering is calibrated for 90 % coverage on six more survey flights; with *missions*
    > 0, then once more on that many simulated ``foxhunt`` missions flown with it (rover seed
    ``seed + 2000``; :mod:`.missioncal`), and the coverage returned is ``{"survey": ...,
    "missions": ...}``.
    """
    from channel import load_profile
    from search.estimators.fit import calibrate_tempering, checkpoint_logliks, fit_model
    from search.estimators.model import MeasurementModel
    from search.estimators.simfit import simulate_flights

    base = MeasurementModel(**BASE)
    channel = load_profile(profile)
    # the digest lets tests/test_search_sim_models.py tell that the profile has changed since
    cmd = (f"python -m search.estimators fit --profile {profile} --n-flights {n_flights} --seed {seed}"
           + (f" --missions {missions}" if missions and calibrate else "")
           + f"; channel profile {channel.name} sha256 {channel.digest()}")
    # homoscedastic (their channels scatter alike at all elevations), with the bearing term
    model = fit_model(simulate_flights(profile, n_flights, seed, base), base, smooth=SMOOTH,
                      azimuth_smooth=SIM_AZIMUTH_SMOOTH, source=cmd)
    cov = {}
    if calibrate:
        items = []
        for fb in simulate_flights(profile, 6, seed + 1000, base):
            post, lls = checkpoint_logliks(fb, model, field.rover_area)
            items.append((post, lls, (fb.rover_east_m, fb.rover_north_m)))
        t, cov = calibrate_tempering(items)
        model = replace(model, tempering=t)
        if missions:
            from search.estimators.missioncal import mission_items

            flown = mission_items(profile, model, field, missions, seed + MISSION_SEED_OFFSET)
            t, cov_missions = calibrate_tempering(flown)
            model = replace(model, tempering=t)
            cov = {"survey": cov, "missions": cov_missions}
    return model, cov


def lofo(paths: list[Path], field, estimator: str = "bayes", tempering: float | str | None = None,
         settings: str = "inner", folds: list[int] | None = None,
         point_estimate: str | None = None) -> list[dict]:
    """Leave-one-flight-out replay: one record per flight (see :func:`replay_flight`).

    Each flight is replayed with a model fitted on the other flights only. With *settings*
    ``"inner"`` the :data:`CANDIDATES` setting is chosen by :func:`select_settings` on those
    other flights (nested cross-validation); with ``"shipped"`` the shipped model's settings
    are used. The tempering (one scalar) is the shipped model's unless given; ``"inner"``
    calibrates it on the other flights too, as ``fit`` does on all of them
    (:func:`fit_flights`: the settings are chosen at the shipped tempering, then the
    tempering for 90 % coverage of their inner held-out posteriors). *folds* replays only
    those flights (indices into *paths*; every flight still serves the others' fits).
    *point_estimate* (``"mean"`` or ``"median"``; None: the fitted model's, the mean) is the
    point every model of the fold reports, in the inner selection too.
    """
    from search.estimators.model import load_model
    from search.estimators.replay import replay_flight
    from search.flightlogs import read_flight

    if settings not in ("inner", "shipped"):
        raise SearchError(f"lofo: settings must be 'inner' or 'shipped' (got {settings!r})")
    inner_tempering = tempering == "inner"
    if inner_tempering and settings != "inner":
        raise SearchError("lofo: tempering 'inner' needs settings 'inner'")
    if isinstance(tempering, str) and not inner_tempering:
        raise SearchError(f"lofo: tempering must be a number or 'inner' (got {tempering!r})")
    shipped = load_model()
    t = shipped.tempering if tempering is None or inner_tempering else float(tempering)
    fbs = _prepare(paths, field)
    out = []
    for i, p in enumerate(paths):
        if folds is not None and i not in folds:
            continue
        others = [x for j, x in enumerate(fbs) if j != i]
        if inner_tempering:
            model, cov = fit_flights([q for j, q in enumerate(paths) if j != i], field, fbs=others,
                                     selection_tempering=t, point_estimate=point_estimate)
            chosen = cov["settings"]
            scores = list(cov["settings_mean_final_m"].values())
        else:
            if settings == "inner":
                chosen, scores = select_settings(others, field, t, point_estimate=point_estimate)
            else:
                chosen, scores = {k: getattr(shipped, k) for k in CANDIDATES[0]}, []
            fit_kw, model_kw = _split(chosen)
            model = _with_point(replace(_fit(others, **fit_kw), tempering=t, **model_kw), point_estimate)
        rec = replay_flight(read_flight(p), field, estimator, model)
        rec["model_tempering"] = model.tempering
        rec["settings"] = chosen
        rec["inner_scores_m"] = scores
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


def _tempering_arg(value: str) -> float | str:
    if value == "inner":
        return value
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'inner', got {value!r}") from None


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
    pf.add_argument("--missions", type=int, default=0,
                    help="with --profile: calibrate the tempering again on this many simulated missions")
    pl = sub.add_parser("lofo", help="leave-one-flight-out replay of the flights")
    pl.add_argument("--flights", nargs="+", default=[DEFAULT_FLIGHTS])
    pl.add_argument("--estimator", default="bayes")
    pl.add_argument("--tempering", type=_tempering_arg, default=None,
                    help="override the shipped model's tempering, or 'inner': calibrate it inside each fold")
    pl.add_argument("--folds", type=lambda v: [int(x) for x in v.split(",")], default=None,
                    help="replay only these flights (comma-separated indices into --flights)")
    pl.add_argument("--settings", choices=("inner", "shipped"), default="inner",
                    help="choose the settings by inner cross-validation (default) or take the shipped model's")
    pl.add_argument("--point-estimate", choices=POINT_ESTIMATES, default=None,
                    help="the point every model reports: posterior mean or spatial median (default: the fit's, mean)")
    pl.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    from search.field import Field

    from channel.errors import ChannelError

    try:
        field = Field.load()
        paths = [p for p in _expand(args.flights) if p.stem not in set(getattr(args, "leave_out", []))]
        if not paths:
            raise SearchError("no flight files matched")
        _check_args(args, paths)
        if args.cmd == "fit" and args.profile:
            from search.estimators.model import DATA_DIR

            model, cov = fit_profile(args.profile, field, args.n_flights, args.seed,
                                     calibrate=not args.no_calibrate, missions=args.missions)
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
        records = lofo(paths, field, args.estimator, args.tempering, args.settings, args.folds,
                       point_estimate=args.point_estimate)
        summary = summarise(records)
        if args.json:
            json.dump({"flights": records, "summary": summary}, sys.stdout, indent=2)
            print()
        else:
            print(_table(records))
            print(json.dumps(summary, indent=2))
        return 0
    except (SearchError, ChannelError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


MAX_SYNTHETIC_FLIGHTS = 1000
MAX_CALIBRATION_MISSIONS = 1000


def _check_args(args, paths: list[Path]) -> None:
    """Refuse, before any fit, what would otherwise end in a traceback after minutes of work."""
    if args.cmd == "fit":
        if args.profile and not 1 <= args.n_flights <= MAX_SYNTHETIC_FLIGHTS:
            raise SearchError(f"--n-flights {args.n_flights}: need 1-{MAX_SYNTHETIC_FLIGHTS}")
        if not 0 <= args.missions <= MAX_CALIBRATION_MISSIONS:
            raise SearchError(f"--missions {args.missions}: need 0-{MAX_CALIBRATION_MISSIONS}")
        if args.missions and not args.profile:
            raise SearchError("--missions: only with --profile (missions are flown on a simulated channel)")
        if args.profile and args.seed < 0:
            raise SearchError(f"--seed {args.seed}: need an integer >= 0 (a numpy seed)")
        if args.profile:
            from channel import load_profile

            load_profile(args.profile)   # an unknown profile is named now, not after the import of the fit
        if args.out is not None:
            if args.out.is_dir():
                raise SearchError(f"--out {args.out}: is a folder; give the model TOML's path")
            if not args.out.parent.is_dir():
                raise SearchError(f"--out {args.out}: folder {args.out.parent} does not exist")
    elif args.cmd == "lofo" and args.folds is not None:
        bad = [k for k in args.folds if not 0 <= k < len(paths)]
        if bad:
            raise SearchError(f"--folds {','.join(map(str, bad))}: out of range (there are {len(paths)} flights, "
                              f"indices 0-{len(paths) - 1})")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
