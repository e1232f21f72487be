"""Leave-one-flight-out validation (``foxhunt channel validate --loo``).

For each flight: fit a profile on the other flights (:func:`channel.fit.fit_profile`), replay the
held-out flight with it, and compare with its real measurements (:func:`channel.validate.compare`).
Two summaries: the mean over held-out flights of the per-flight errors, and the *pooled* errors
(all held-out real rows against all held-out replays, binned together).

The same is done for a **free-space baseline** fitted on the same training flights: Friis' loss
at the carrier between isotropic antennas, the fitted receiver noise, no ground, pattern,
airframe, shadowing, fading, dropouts or loss of lock, and a transmit level set so the median of
``real - model`` over the training flights' locked rows is zero.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from .errors import InputError
from .flights import Flight
from .link import Link
from .profile import Profile
from .validate import (
    LOST_QUALITY_DB,
    MIN_ALT_M,
    _pooled,
    check_n_seeds,
    check_validation_flights,
    compare,
    simulate_rows,
)

__all__ = ["leave_one_out", "free_space_baseline", "summarize"]


def free_space_baseline(profile: Profile, train: list[Flight]) -> Profile:
    """Free space plus ``profile``'s receiver noise, its level fitted on ``train`` (see the module doc)."""
    base = profile.replace(
        link={"tx_power_dbm": 0.0, "tx_level_sigma_db": 0.0, "excess_distance_m": (), "excess_loss_db": (),
              "distance_exponent": 2.0, "free_space": True},
        antenna={"tx_pattern": "isotropic", "rx_pattern": "isotropic", "airframe_elevation_deg": (),
                 "airframe_gain_db": (), "airframe_azimuth_deg": (), "airframe_azimuth_low_db": (),
                 "airframe_azimuth_high_db": ()},
        ground={"enabled": False}, shadowing={"sigma_db": 0.0}, fading={"enabled": False},
        dropout={"rate_hz": 0.0, "rate_per_mps": 0.0, "rate_per_dps": 0.0},
        # no loss of lock at all: the fitted overhead table would otherwise still drop periods near 90 deg
        receiver={"track_level_db": -200.0, "overhead_elevation_deg": (), "overhead_unlock": ()},
        impairments={"cfo_sigma_hz": 0.0, "clock_ppm": 0.0, "clip_level": 0.0})
    offsets = []
    for f in train:
        link = Link(base, f.rover_pose, np.random.default_rng(0))
        sig = link._evaluate({"t_s": f.t_s, **{k: getattr(f.track, k) for k in f.track.FIELDS}},
                             period_s=link.sounder.period_s)["signal_db"]
        sel = (f.track.up_m >= MIN_ALT_M) & (f.quality_db >= LOST_QUALITY_DB)
        offsets.append(f.power_db[sel] - sig[sel])
    offsets = np.concatenate(offsets)
    if not offsets.size:  # the median would be NaN, refused by replace with a less telling message
        raise InputError("free-space baseline: the training flights have no locked airborne rows "
                         f"(alt_m >= {MIN_ALT_M:g}, quality_db >= {LOST_QUALITY_DB:g})")
    level = float(np.median(offsets))
    return base.replace(link={"tx_power_dbm": level}, name=f"{profile.name}-free-space",
                        description="free-space baseline (leave-one-out)")


def _real_rows(f: Flight) -> dict:
    geo = f.geometry()
    return {"t_s": f.t_s, "power_db": f.power_db, "quality_db": f.quality_db, "distance_m": geo["distance_m"],
            "elevation_deg": geo["elevation_deg"], "air": f.track.up_m >= MIN_ALT_M}


def summarize(per: dict) -> dict:
    """Means over flights of the per-flight errors (absolute where signed; NaN where no flight has one)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # nanmean of all-NaN: NaN is the answer
        return _summarize(per)


def _summarize(per: dict) -> dict:
    keys = ("rmse_elevation_db", "rmse_distance_db", "rmse_elevation_locked_db", "rmse_distance_locked_db")
    out = {f"mean_{k}": float(np.nanmean([m[k] for m in per.values()])) for k in keys}
    out["mean_abs_lost_fraction_error_pts"] = float(np.nanmean([abs(m["lost_fraction_error_pts"])
                                                                for m in per.values()]))
    out["mean_abs_fluctuation_1s_error_db"] = float(np.nanmean([abs(m["fluctuation_1s_error_db"])
                                                                for m in per.values()]))
    out["mean_quality_ks"] = float(np.nanmean([m["quality_ks"] for m in per.values()]))
    return out


def leave_one_out(flights: list[Flight], *, seed: int = 0, n_seeds: int = 3, iterations: int = 3,
                  progress: Callable[[str], None] | None = None,
                  tick: Callable[[int, int], None] | None = None) -> dict:
    """Fit on all flights but one, validate on that one, for every flight.

    Returns ``{"mode": "leave-one-out", "flights": {name: metrics}, "overall": pooled metrics,
    "summary": means over flights, "free_space": {"flights", "overall", "summary"}, "fits":
    {name: the held-out fold's fitted profile as a dict}}``; ``name`` is the file stem, or
    ``folder/stem`` where stems repeat (:func:`channel.validate.check_validation_flights`, which
    also refuses, before any fit, a flight without measurements or airborne rows and the same file
    twice). Every fold's training set is checked (:func:`channel.fit.check_fit_flights`: enough
    lost rows and locked bins) before the first fit; an error names the fold (``fold k/n, without
    NAME``). ``progress`` gets a line per stage; ``tick(done, total)`` counts the folds' fit steps
    and replays (a progress bar).
    """
    from .fit import (  # fit imports validate; keep the import graph one-way at load time
        check_fit_flights,
        check_fit_seed,
        fit_profile,
        fit_steps,
    )

    # refuse bad counts now, not after the first (minutes-long) fold fit; each fold's fit records
    # the seed in its [fit] table, a 64-bit integer
    check_fit_seed(seed)
    check_n_seeds(n_seeds)
    if len(flights) < 2:
        raise InputError("leave-one-out validation needs at least 2 flights")
    # keyed by stem alone, a second flight.csv replaced the first's fold; the same file twice
    # would be fitted on itself
    keys = check_validation_flights(flights)
    n = len(flights)
    folds = [[f for j, f in enumerate(flights) if j != i] for i in range(n)]
    for i, (train, key) in enumerate(zip(folds, keys)):
        try:
            check_fit_flights(train)
        except InputError as exc:
            raise InputError(f"fold {i + 1}/{n}, without {key}: {exc}") from exc
    say = progress or (lambda msg: None)
    per_fold = fit_steps(iterations) + 1  # the fit's steps and the held-out flight's replays
    total = n * per_fold

    def fold_tick(i: int):
        if tick is None:
            return None
        return lambda done, _total: tick(i * per_fold + done, total)

    per, per_fs, fits = {}, {}, {}
    real_all, sim_all, fs_all = [], [], []
    for i, (held, key) in enumerate(zip(flights, keys)):
        train = folds[i]
        say(f"fold {i + 1}/{n}: fit without {key}")
        try:
            prof = fit_profile(train, seed=seed, iterations=iterations, tick=fold_tick(i))
        except InputError as exc:
            raise InputError(f"fold {i + 1}/{n}, without {key}: {exc}") from exc
        free = free_space_baseline(prof, train)
        seeds = [seed + 1000 * i + 17 + k for k in range(n_seeds)]
        real = _real_rows(held)
        sims = simulate_rows(held, prof, seeds)
        fsims = simulate_rows(held, free, seeds)
        per[key] = compare(_pooled([real]), _pooled(sims))
        per_fs[key] = compare(_pooled([real]), _pooled(fsims))
        fits[key] = prof.to_dict()
        real_all.append(real)
        sim_all.extend(sims)
        fs_all.extend(fsims)
        if tick is not None:
            tick((i + 1) * per_fold, total)
        m = per[key]
        say(f"{key}: RMSE el {m['rmse_elevation_db']:.2f} dB (free space "
            f"{per_fs[key]['rmse_elevation_db']:.2f}), d {m['rmse_distance_db']:.2f} dB (free space "
            f"{per_fs[key]['rmse_distance_db']:.2f}), lost {100 * m['lost_fraction_real']:.1f}% real / "
            f"{100 * m['lost_fraction_sim']:.1f}% sim")
    real_p = _pooled(real_all)
    return {"mode": "leave-one-out", "flights": per, "overall": compare(real_p, _pooled(sim_all)),
            "summary": summarize(per),
            "free_space": {"flights": per_fs, "overall": compare(real_p, _pooled(fs_all)), "summary": summarize(per_fs)},
            "fits": fits}
