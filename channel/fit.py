"""Fit a channel profile to recorded flights (``foxhunt channel fit``).

The model: free space (exponent fixed at 2: with 1-s bins of locked samples the exponent is not
identifiable against an elevation gain profile), the SA-1400 patterns of both antennas with the
UAV's attitude, a rough-ground two-ray reflection, an installation ("airframe") gain against
elevation, a per-flight transmit level, spatially correlated shadowing, Rician fading, receiver
dropouts and thermal noise read through the sounder's estimator. The steps:

1. **Noise**: the median ``power_db`` of clearly lost rows is the estimator's noise-only
   reading; inverting the estimator model gives the per-bin noise and so the IQ scale.
2. **Level and elevation gain**: on 1-s bins of locked rows, a robust (soft-L1) least-squares fit
   of ``measured - physical model = level_f + A(elevation)`` with ``A`` piecewise linear on
   5-degree nodes and a smoothness penalty; the spread of ``level_f`` is the flight-to-flight
   transmit-level sigma.
3. **Shadowing**: the robust spread of the step-2 residuals and their correlation distance
   along the trajectories.
4. **Dropouts**: lost rows where the model predicts a strong signal, their run lengths, and how
   the start rate grows with speed.
5. **Censoring correction**: locked-only bins overstate weak geometries, so ``A`` is corrected
   by replaying the flights and matching, per elevation bin, the quantile that sits in the
   signal part of the real distribution.
6. **Noise floor by replays**: the fitted profile reads off-lock periods as decorrelated
   (``[receiver] off_lock = "decorrelate"``: the energy the peak lost stays in the period as
   noise, as the real lost rows show, reading higher the stronger the signal around them), so
   step 1's floor, which took every clearly lost real row as pure noise, sits too high: the noise
   (not the signal) moves until the replayed median of the clearly lost rows equals the real one.
7. **Overhead loss of lock**: near overhead the real receiver loses lock with the signal well
   above its level (the antenna null and the airframe between the antennas); an extra off-lock
   probability against elevation, rising toward the axis (isotonic), makes the replayed lost
   fraction per 5-degree node equal the real one (solved on replays: an off-lock period with a
   strong signal is not always read as lost).
8. **Fading**: the Rician K factor that reproduces the real 1-s power fluctuation.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy.optimize import least_squares
from sklearn.isotonic import IsotonicRegression

from .errors import ConfigError, InputError
from .estimator import estimate, iq_noise_to_bin_db
from .flights import Flight, flight_keys
from .link import BOLTZMANN_DBM_HZ, Link
from .profile import Profile, profile_from_dict
from .replay import check_seed
from .validate import LOST_QUALITY_DB, MIN_ALT_M, fluctuation_1s_db

__all__ = ["fit_profile", "TEMPLATE", "NODES_DEG", "DISTANCE_NODES_M", "check_fit_flights", "check_fit_seed",
           "fit_steps", "SEED_MAX"]

NODES_DEG = tuple(float(x) for x in range(0, 95, 5))
AZIMUTH_NODES_DEG = tuple(float(x) for x in range(0, 360, 45))
BLEND_DEG = (10.0, 40.0)
DISTANCE_NODES_M = tuple(float(x) for x in range(0, 376, 25))
EXCESS_FREE_M = 75.0  # no clutter loss this close to the rover
FIT_SUBSAMPLE = 2
TRACK_WIDTHS_DB = (1.5, 3.0, 5.0)
LEVEL_MATCH = "quantile"  # or "lock": match lock fractions where the signal is often lost
LOCKED_QUALITY_DB = 62.0
CLEARLY_LOST_QUALITY_DB = 45.0
TRACK_LEVEL_ABOVE_NOISE_DB = (0.0, 60.0)  # where a level-driven loss of lock can sit, above the per-bin noise
TRACK_WIDTH_BOUNDS_DB = (0.5, 20.0)
OVERHEAD_NODES_DEG = (65.0, 70.0, 75.0, 80.0, 85.0, 90.0)  # the first node stays 0: the table starts there
OVERHEAD_MIN_ROWS = 40  # rows (subsampled) a node needs
OVERHEAD_REFINE = 2  # corrections of the overhead table on replays of it
NOISE_REPLAYS = 2  # fixed-point steps of the noise floor on replays
MIN_FLIGHTS_AZIMUTH = 4  # the airframe azimuth tables are fitted from this many flights on
GAIN_LIMIT_DB = 20.0  # no installation/airframe table entry beyond this (a fit on few flights is ill-posed)
MIN_LOST_ROWS = 50  # clearly lost airborne rows the noise-floor estimate needs
MIN_LOCKED_BINS = 20  # locked 1-s bins (of LOCKED_BIN_ROWS rows or more) the level fit needs
LOCKED_BIN_ROWS = 10
SEED_MAX = 2 ** 63 - 1  # the fit records its seed in [fit] seed, a TOML (64-bit) integer

TEMPLATE: dict = {
    "profile": {"name": "testbed", "description": "fitted to the 2023 AERPAW testbed flights"},
    "link": {"carrier_hz": 3.4e9, "tx_power_dbm": 10.0, "iq_scale_db": 60.0, "tx_level_sigma_db": 2.5},
    "noise": {"enabled": True, "noise_figure_db": 6.0, "temperature_k": 290.0},
    "antenna": {"tx_pattern": "sa1400", "tx_axis": "down", "rx_pattern": "sa1400", "rx_axis": "up",
                "attitude": True, "airframe_elevation_deg": list(NODES_DEG),
                "airframe_gain_db": [0.0] * len(NODES_DEG)},
    "ground": {"enabled": True, "rel_permittivity": 15.0, "conductivity_s_m": 0.005, "polarization": "vertical",
               "roughness_m": 0.05},
    "shadowing": {"sigma_db": 4.0, "correlation_m": 20.0},
    "fading": {"enabled": True, "k_factor_db": 10.0, "n_sinusoids": 16},
    "dropout": {"rate_hz": 0.0, "rate_per_mps": 0.0, "mean_duration_s": 0.5},
    "receiver": {"gain_rx_db": 30.0, "lock_quality_db": LOST_QUALITY_DB, "off_lock": "decorrelate"},
    # not identifiable from power/quality logs: typical values of two B205mini TCXOs and a full-scale ADC
    "impairments": {"cfo_sigma_hz": 1000.0, "clock_ppm": 0.5, "clip_level": 1.0},
}


def _update(data: dict, **sections) -> dict:
    out = {k: dict(v) for k, v in data.items()}
    for sec, values in sections.items():
        out.setdefault(sec, {}).update(values)
    return out


def _hat_basis(x: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation weights (rows sum to 1)."""
    eye = np.eye(nodes.size)
    return np.stack([np.interp(x, nodes, eye[j]) for j in range(nodes.size)], axis=1)


def _bins_1s(t: np.ndarray, mask: np.ndarray, *cols: np.ndarray, min_rows: int = 10):
    w = np.floor(t).astype(np.int64)
    keys = np.unique(w[mask])
    out = [[] for _ in cols]
    kept = []
    for k in keys:
        sel = mask & (w == k)
        if sel.sum() >= min_rows:
            kept.append(k)
            for o, c in zip(out, cols):
                o.append(np.median(c[sel]))
    return np.asarray(kept), [np.asarray(o) for o in out]


def _deterministic_signal(flight: Flight, prof_dict: dict) -> dict:
    """Physical-model signal_db without airframe, shadowing, fading, dropouts or level spread."""
    d = _update(prof_dict, shadowing={"sigma_db": 0.0}, fading={"enabled": False},
                dropout={"rate_hz": 0.0, "rate_per_mps": 0.0}, link={"tx_level_sigma_db": 0.0},
                antenna={"airframe_elevation_deg": [], "airframe_gain_db": [], "airframe_azimuth_deg": [],
                         "airframe_azimuth_low_db": [], "airframe_azimuth_high_db": []})
    link = Link(profile_from_dict(d, "<fit>"), flight.rover_pose, np.random.default_rng(0))
    return link._evaluate({"t_s": flight.t_s, **{f: getattr(flight.track, f) for f in flight.track.FIELDS}},
                          period_s=link.sounder.period_s)


def _replay(flights, prof_dict, seed):
    prof = profile_from_dict(prof_dict, "<fit>")
    out = []
    for i, f in enumerate(flights):
        link = Link(prof, f.rover_pose, np.random.default_rng(seed + i))
        out.append(link.measure_many(f.track))
    return out


def check_fit_seed(seed: int, name: str = "seed") -> int:
    """``seed`` as an ``int`` if a fit can use and record it (an integer in [0, 2**63 - 1]).

    Raises
    ------
    ConfigError
        It is negative, not an integer, or beyond the 64-bit range of the ``[fit] seed`` record
        (refused up front: the record is written after the whole fit).
    """
    seed = check_seed(seed, name)
    if seed > SEED_MAX:
        raise ConfigError(f"{name} = {seed}: must be at most 2**63 - 1 (the fit records it in [fit] seed, "
                          "a 64-bit TOML integer)")
    return seed


def check_fit_flights(flights: list[Flight]) -> list[str]:
    """Refuse flights that cannot be fitted, with the checks that need no model; their keys.

    Parameters
    ----------
    flights : list of Flight
        The training flights.

    Returns
    -------
    list of str
        :func:`channel.flights.flight_keys` of the flights (the file stem, with parent folders
        where stems repeat), as ``[fit] flights`` records them.

    Raises
    ------
    InputError
        No flight; a flight without ``power_db``/``quality_db``; the same file twice (it would
        weigh twice, and change the fit); fewer than ``MIN_LOST_ROWS`` clearly lost airborne rows
        (the noise floor) or ``MIN_LOCKED_BINS`` locked 1-s bins (the level fit) in all flights.
    """
    if not flights:
        raise InputError("fit_profile: no flights given")
    for f in flights:
        if f.power_db is None or f.quality_db is None:
            raise InputError(f"{f.path}: fitting needs power_db and quality_db columns")
    keys = flight_keys(flights)
    lost = bins = 0
    for f in flights:
        air = f.track.up_m >= MIN_ALT_M
        lost += _clearly_lost_power(f.power_db, f.quality_db, air).size
        lock = air & (f.quality_db >= LOCKED_QUALITY_DB)
        _, counts = np.unique(np.floor(f.t_s[lock]).astype(np.int64), return_counts=True)
        bins += int(np.sum(counts >= LOCKED_BIN_ROWS))
    if lost < MIN_LOST_ROWS:
        raise InputError(f"fit_profile: fewer than {MIN_LOST_ROWS} clearly lost rows ({lost}: quality < "
                         f"{CLEARLY_LOST_QUALITY_DB} dB at >= {MIN_ALT_M} m): cannot estimate the noise floor")
    if bins < MIN_LOCKED_BINS:
        raise InputError(f"fit_profile: only {bins} locked 1-s bins in the flights (need {MIN_LOCKED_BINS}: "
                         f"{LOCKED_BIN_ROWS} rows or more with quality >= {LOCKED_QUALITY_DB} dB at >= {MIN_ALT_M} m)")
    return keys


def fit_steps(iterations: int) -> int:
    """The number of steps :func:`fit_profile` reports through ``tick``: noise, level, shadowing,
    dropouts, tracking, each censoring iteration, tracking by replay, overhead, fading."""
    return 8 + int(iterations)


def fit_profile(flights: list[Flight], *, seed: int = 0, iterations: int = 3, name: str = "testbed",
                progress: Callable[[str], None] | None = None,
                tick: Callable[[int, int], None] | None = None) -> Profile:
    """Fit the testbed model to ``flights`` (each with power/quality columns); see the module doc.

    ``progress`` gets a line per stage; ``tick(done, total)`` is called after each of the
    :func:`fit_steps` steps (a progress bar). Everything :func:`check_fit_flights` and
    :func:`check_fit_seed` refuse is refused before any work.
    """
    check_fit_seed(seed)
    keys = check_fit_flights(flights)
    say = progress or (lambda msg: None)
    total_steps = fit_steps(iterations)
    done_steps = 0

    def step() -> None:
        nonlocal done_steps
        done_steps += 1
        if tick is not None:
            tick(done_steps, total_steps)
    prof = _update(TEMPLATE, profile={"name": name})
    air = [f.track.up_m >= MIN_ALT_M for f in flights]

    # 1. noise floor -> IQ scale
    lost_power = [_clearly_lost_power(f.power_db, f.quality_db, a) for f, a in zip(flights, air)]
    floor = np.concatenate(lost_power)
    if floor.size < 50:
        raise InputError("fit_profile: fewer than 50 clearly lost rows: cannot estimate the noise floor")
    noise_p, noise_q = estimate(np.full(200_000, -np.inf), 0.0, np.random.default_rng(seed))
    noise_p = noise_p[noise_q < CLEARLY_LOST_QUALITY_DB]  # the same selection as the real rows
    noise_bin_db = float(np.median(floor) - np.median(noise_p))
    per_flight = [np.median(p) for p in lost_power if p.size >= 50]
    noise_level_sigma = float(np.std(per_flight, ddof=1)) if len(per_flight) > 1 else 0.0
    spread_real = float(np.subtract(*np.percentile(floor, [75, 25])))
    spread_model = float(np.subtract(*np.percentile(noise_p, [75, 25])))
    jitter = math.sqrt(max(spread_real ** 2 - spread_model ** 2, 0.0)) / 1.349
    prof = _update(prof, noise={"level_sigma_db": round(noise_level_sigma, 3), "jitter_db": round(jitter, 3)})
    iq_noise_db = noise_bin_db - float(iq_noise_to_bin_db(0.0))
    nf = prof["noise"]["noise_figure_db"]
    ktb = BOLTZMANN_DBM_HZ + 10 * math.log10(290.0 * 2e6)
    prof = _update(prof, link={"iq_scale_db": iq_noise_db - (ktb + nf)})
    say(f"noise: floor median {np.median(floor):.1f} dB -> per-bin noise {noise_bin_db:.1f} dB")
    step()

    # 2. level + elevation gain + airframe azimuth gain on locked 1-s bins
    nodes = np.asarray(NODES_DEG)
    az_nodes = np.asarray(AZIMUTH_NODES_DEG)
    rows_el, rows_res, rows_f, rows_c, rows_s = [], [], [], [], []
    preds = []
    for k, (f, a) in enumerate(zip(flights, air)):
        det = _deterministic_signal(f, prof)
        preds.append(det)
        lock = a & (f.quality_db >= LOCKED_QUALITY_DB)
        geo = f.geometry()
        phi = np.radians(_body_azimuth(f))
        _, (p_med, s_med, el_med, c_med, s_phi) = _bins_1s(f.t_s, lock, f.power_db, det["signal_db"],
                                                           geo["elevation_deg"], np.cos(phi), np.sin(phi))
        rows_el.append(el_med)
        rows_res.append(p_med - s_med)
        rows_f.append(np.full(p_med.size, k))
        rows_c.append(c_med)
        rows_s.append(s_phi)
    el = np.concatenate(rows_el)
    res = np.concatenate(rows_res)
    if res.size < 20:
        raise InputError(f"fit_profile: only {res.size} locked 1-s bins in the flights (need 20: 10 rows or more "
                         f"with quality >= {LOCKED_QUALITY_DB} dB at >= {MIN_ALT_M} m)")
    fid = np.concatenate(rows_f)
    phi_deg = np.degrees(np.arctan2(np.concatenate(rows_s), np.concatenate(rows_c))) % 360.0
    basis = _hat_basis(el, nodes)
    w_high = np.clip((el - BLEND_DEG[0]) / (BLEND_DEG[1] - BLEND_DEG[0]), 0.0, 1.0)
    az_basis = _circular_hat_basis(phi_deg, az_nodes)
    b_low = az_basis * (1.0 - w_high)[:, None]
    b_high = az_basis * w_high[:, None]
    nf_ = len(flights)
    na = az_nodes.size
    counts = basis.sum(axis=0)
    c_low, c_high = b_low.sum(axis=0), b_high.sum(axis=0)
    smooth = 2.0
    # with few flights (one rover spot each) the azimuth tables trade against the per-flight
    # levels and the elevation table: leave them out
    ridge_w = 0.3 if nf_ >= MIN_FLIGHTS_AZIMUTH else 1e3

    def split(x):
        return x[:nf_], x[nf_:nf_ + nodes.size], x[nf_ + nodes.size:nf_ + nodes.size + na], x[nf_ + nodes.size + na:]

    def resid(x):
        lvl, gain, low, high = split(x)
        r = res - lvl[fid] - basis @ gain - b_low @ low - b_high @ high
        curv = smooth * np.diff(gain, 2)
        ridge = ridge_w * np.concatenate([low, high])
        anchor = 10.0 * np.array([np.sum(gain * counts) / max(counts.sum(), 1.0),  # tables have zero mean
                                  np.sum(low * c_low) / max(c_low.sum(), 1.0),
                                  np.sum(high * c_high) / max(c_high.sum(), 1.0)])
        return np.concatenate([r, curv, ridge, anchor])

    x0 = np.concatenate([np.full(nf_, np.median(res)), np.zeros(nodes.size + 2 * na)])
    sol = least_squares(resid, x0, loss="soft_l1", f_scale=5.0)
    level, gain, az_low, az_high = split(sol.x)
    gain, az_low, az_high = (np.clip(v, -GAIN_LIMIT_DB, GAIN_LIMIT_DB) for v in (gain, az_low, az_high))
    r = res - level[fid] - basis @ gain - b_low @ az_low - b_high @ az_high
    sigma_res = float(1.4826 * np.median(np.abs(r - np.median(r))))
    level_sigma = float(np.std(level, ddof=1)) if nf_ > 1 else 2.5
    prof = _update(prof, link={"tx_power_dbm": prof["link"]["tx_power_dbm"] + float(np.mean(level)),
                               "tx_level_sigma_db": round(min(level_sigma, 10.0), 3)},
                   antenna={"airframe_gain_db": [round(float(g), 3) for g in gain],
                            "airframe_azimuth_deg": list(AZIMUTH_NODES_DEG),
                            "airframe_azimuth_low_db": [round(float(v), 3) for v in az_low],
                            "airframe_azimuth_high_db": [round(float(v), 3) for v in az_high],
                            "airframe_blend_deg": list(BLEND_DEG)})
    say(f"level: per-flight sigma {level_sigma:.2f} dB; 1-s residual sigma {sigma_res:.2f} dB; "
        f"azimuth gain low {np.round(az_low, 1).tolist()} high {np.round(az_high, 1).tolist()}")
    step()

    # 3. shadowing: residual spread and correlation distance along the tracks
    corr_m = _correlation_distance(flights, air, preds, level, prof)
    prof = _update(prof, shadowing={"sigma_db": round(sigma_res, 3), "correlation_m": round(corr_m, 2)})
    say(f"shadowing: sigma {sigma_res:.2f} dB, correlation {corr_m:.1f} m")
    step()

    # 4. dropouts where the model predicts a strong signal
    prof = _update(prof, dropout=_fit_dropouts(flights, air, preds, level, gain, nodes, noise_bin_db))
    say(f"dropout: {prof['dropout']}")
    step()

    # 4b. the receiver's level-driven loss of lock (AERPAW's loops have no AGC)
    prof = _update(prof, receiver=_fit_tracking(flights, air, preds, level, prof, noise_bin_db, sigma_res))
    say(f"tracking: {prof['receiver']}")
    step()

    # 5. censoring correction: backfit the elevation gain and the distance excess loss on replays
    light = [f.subsample(FIT_SUBSAMPLE) for f in flights]
    light_air = [f.track.up_m >= MIN_ALT_M for f in light]
    dnodes = np.asarray(DISTANCE_NODES_M)
    prof = _update(prof, link={"excess_distance_m": list(DISTANCE_NODES_M), "excess_loss_db": [0.0] * dnodes.size})
    for it in range(iterations):
        sims = _replay(light, prof, seed + 100 * it)
        gain = _censoring_step(light, light_air, sims, "elevation_deg", nodes,
                               np.asarray(prof["antenna"]["airframe_gain_db"]), sign=+1.0)
        gain = np.clip(gain, -GAIN_LIMIT_DB - 10.0, GAIN_LIMIT_DB)  # a deep null is allowed at the horizon
        prof = _update(prof, antenna={"airframe_gain_db": [round(float(g), 3) for g in gain]})
        sims = _replay(light, prof, seed + 100 * it + 50)
        loss = _censoring_step(light, light_air, sims, "distance_m", dnodes,
                               np.asarray(prof["link"]["excess_loss_db"]), sign=-1.0)
        loss = np.maximum.accumulate(np.clip(loss, 0.0, 40.0))  # clutter loss grows with distance
        loss[dnodes <= EXCESS_FREE_M] = 0.0
        prof = _update(prof, link={"excess_loss_db": [round(float(v), 3) for v in loss]})
        say(f"censoring correction {it + 1}/{iterations}")
        step()
    # 5a. the noise floor by replays: off lock the signal's energy reads above the noise, so
    #     step 1 (the median of the real lost rows taken as pure noise) sits too high
    prof, noise_bin_db = _fit_noise_by_replay(light, light_air, prof, seed, say, noise_bin_db)
    # 5b. tracking level and width: the pooled lost fraction (secant on the level) and the 1-s
    #     fluctuation (a small grid on the width), by replays
    if prof["receiver"].get("track_level_db", -200.0) > -200.0:
        prof = _fit_tracking_by_replay(light, light_air, prof, seed, say, noise_bin_db)
    step()
    prof = _update(prof, receiver=_fit_overhead(light, light_air, prof, seed))
    say(f"overhead loss of lock: {prof['receiver']['overhead_unlock']} at {prof['receiver']['overhead_elevation_deg']} deg")
    step()
    prof = _update(prof, fading={"k_factor_db": _fit_k_factor(light, light_air, prof, seed)})
    say(f"fading: K = {prof['fading']['k_factor_db']} dB")
    step()
    prof["fit"] = {"flights": keys, "seed": seed, "iterations": iterations,
                   "noise_bin_db": round(noise_bin_db, 3), "residual_sigma_1s_db": round(sigma_res, 3),
                   "level_per_flight_db": [round(float(v - np.mean(level)), 3) for v in level]}
    return profile_from_dict(prof, "<fit>")


def _body_azimuth(flight: Flight) -> np.ndarray:
    """Body-frame azimuth (deg, 0 = ahead) of the rover seen from the UAV, per row."""
    from .geometry import ray_angles_in_body

    tr = flight.track
    ray = np.stack([flight.rover_pose.east_m - tr.east_m, flight.rover_pose.north_m - tr.north_m,
                    flight.rover_pose.up_m - tr.up_m], axis=1)
    return ray_angles_in_body(ray, tr.roll_deg, tr.pitch_deg, tr.yaw_deg)[1]


def _circular_hat_basis(phi_deg: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Periodic piecewise-linear interpolation weights over [0, 360)."""
    ext = np.r_[nodes, nodes[0] + 360.0]
    eye = np.eye(nodes.size)
    return np.stack([np.interp(phi_deg, ext, np.r_[eye[j], eye[j][0]], period=360.0) for j in range(nodes.size)], axis=1)


def _correlation_distance(flights, air, preds, level, prof) -> float:
    """Distance (m) at which the correlation of 1-s residuals falls to 1/e (5..200 m)."""
    nodes = np.asarray(prof["antenna"]["airframe_elevation_deg"])
    gain = np.asarray(prof["antenna"]["airframe_gain_db"])
    seps, prods, vars_ = [], [], []
    for k, (f, a, det) in enumerate(zip(flights, air, preds)):
        lock = a & (f.quality_db >= LOCKED_QUALITY_DB)
        geo = f.geometry()
        _, (p, s, el, e, n, u) = _bins_1s(f.t_s, lock, f.power_db, det["signal_db"], geo["elevation_deg"],
                                          f.track.east_m, f.track.north_m, f.track.up_m)
        if p.size < 10:
            continue
        r = p - s - level[k] - np.interp(el, nodes, gain)
        r = np.clip(r - np.median(r), -15, 15)
        pos = np.stack([e, n, u], axis=1)
        for lag in range(1, min(60, r.size)):
            d = np.linalg.norm(pos[lag:] - pos[:-lag], axis=1)
            seps.append(d)
            prods.append(r[lag:] * r[:-lag])
        vars_.append(r * r)
    if not seps:
        return 20.0
    d = np.concatenate(seps)
    pr = np.concatenate(prods)
    var = float(np.mean(np.concatenate(vars_)))
    edges = np.arange(0.0, 205.0, 5.0)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (d >= lo) & (d < hi)
        if sel.sum() > 50 and np.mean(pr[sel]) / var < math.exp(-1):
            return float(max(5.0, 0.5 * (lo + hi)))
    return 200.0


def _fit_tracking(flights, air, preds, level, prof, noise_bin_db, sigma_res) -> dict:
    """Logistic fit of the real lock fraction against the model's expected level (airframe tables
    included), widened by the shadowing, then deconvolved."""
    from scipy.optimize import minimize

    nodes = np.asarray(prof["antenna"]["airframe_elevation_deg"])
    gain = np.asarray(prof["antenna"]["airframe_gain_db"])
    xs, ys = [], []
    for k, (f, a, det) in enumerate(zip(flights, air, preds)):
        el = f.geometry()["elevation_deg"]
        expected = det["signal_db"] + level[k] + np.interp(el, nodes, gain)
        xs.append(expected[a])
        ys.append((f.quality_db >= LOST_QUALITY_DB)[a])
    x, y = np.concatenate(xs), np.concatenate(ys).astype(float)
    strong = noise_bin_db + 45.0  # above this the dropout process explains the losses
    sel = x < strong
    if sel.sum() < 200:
        return {"track_level_db": -200.0}
    x, y = x[sel], y[sel]

    def nll(theta):
        t, logw = theta
        p = 1.0 / (1.0 + np.exp(-(x - t) / np.exp(logw)))
        p = np.clip(p, 1e-6, 1 - 1e-6)
        return -np.mean(y * np.log(p) + (1 - y) * np.log(1 - p))

    # bounded: with few flights (or none lost at weak levels) the unbounded optimum runs away to a
    # level far below the noise, which means "no level-driven losses": an ideal receiver
    lo_t, hi_t = noise_bin_db + TRACK_LEVEL_ABOVE_NOISE_DB[0], noise_bin_db + TRACK_LEVEL_ABOVE_NOISE_DB[1]
    x0 = [float(np.clip(np.median(x), lo_t, hi_t)), math.log(5.0)]
    res = minimize(nll, x0=x0, method="L-BFGS-B",
                   bounds=[(lo_t, hi_t), (math.log(TRACK_WIDTH_BOUNDS_DB[0]), math.log(TRACK_WIDTH_BOUNDS_DB[1]))])
    t, w = float(res.x[0]), float(math.exp(res.x[1]))
    if t <= lo_t + 0.5:
        return {"track_level_db": -200.0}
    spread = (w * math.pi / math.sqrt(3.0)) ** 2 - sigma_res ** 2
    w_true = math.sqrt(max(spread, 1.0)) * math.sqrt(3.0) / math.pi
    return {"track_level_db": round(t, 3), "track_width_db": round(max(w_true, 0.5), 3), "track_hold_s": 0.3}


def _fluct(flights, air, quality_and_power) -> float:
    vals = [fluctuation_1s_db(f.t_s[a], p[a], q[a] >= LOST_QUALITY_DB, min_rows=8)
            for f, a, (q, p) in zip(flights, air, quality_and_power)]
    return float(np.nanmedian(vals))


def _fit_tracking_by_replay(light, light_air, prof, seed, say, noise_bin_db: float) -> dict:
    target_lost = float(np.mean(np.concatenate([(f.quality_db < LOST_QUALITY_DB)[a] for f, a in zip(light, light_air)])))
    lo_t, hi_t = noise_bin_db + TRACK_LEVEL_ABOVE_NOISE_DB[0], noise_bin_db + TRACK_LEVEL_ABOVE_NOISE_DB[1]
    target_fl = _fluct(light, light_air, [(f.quality_db, f.power_db) for f in light])
    best = None
    for width in TRACK_WIDTHS_DB:
        trial = _update(prof, receiver={"track_width_db": width})

        def run(t_db: float):
            sims = _replay(light, _update(trial, receiver={"track_level_db": t_db}), seed + 900)
            lost = float(np.mean(np.concatenate([(s["quality_db"] < LOST_QUALITY_DB)[a] for s, a in zip(sims, light_air)])))
            return lost, sims

        t0 = prof["receiver"]["track_level_db"]
        t1 = max(t0 - 3.0, lo_t)
        (l0, _), (l1, sims) = run(t0), run(t1)
        for _ in range(3):
            if abs(l1 - target_lost) < 0.005 or l1 == l0:
                break
            step = float(np.clip(t1 + (target_lost - l1) * (t1 - t0) / (l1 - l0), t1 - 10.0, t1 + 10.0))
            t0, t1 = t1, float(np.clip(step, lo_t, hi_t))
            l0, (l1, sims) = l1, run(t1)
        fl = _fluct(light, light_air, [(s["quality_db"], s["power_db"]) for s in sims])
        err = abs(fl - target_fl) + 20.0 * abs(l1 - target_lost)
        say(f"tracking width {width} dB: level {t1:.2f} dB, lost {l1:.3f} (real {target_lost:.3f}), "
            f"1-s fluctuation {fl:.2f} dB (real {target_fl:.2f})")
        if best is None or err < best[0]:
            best = (err, width, t1)
    return _update(prof, receiver={"track_width_db": best[1], "track_level_db": round(best[2], 3)})


def _clearly_lost_power(power_db: np.ndarray, quality_db: np.ndarray, air: np.ndarray) -> np.ndarray:
    """``power_db`` of the airborne rows read as clearly lost (``CLEARLY_LOST_QUALITY_DB``): the
    rows the noise floor is measured on, real (step 1) or replayed (step 5a)."""
    return power_db[air & (quality_db < CLEARLY_LOST_QUALITY_DB)]


def _fit_noise_by_replay(light, light_air, prof, seed, say, noise_bin_db: float) -> tuple[dict, float]:
    """Move the noise, not the signal (``iq_scale_db`` up, ``tx_power_dbm`` down by the same
    step), until the replayed median ``power_db`` of the clearly lost rows equals the real one
    (``NOISE_REPLAYS`` fixed-point steps)."""
    def floor(rows):
        return float(np.median(np.concatenate([_clearly_lost_power(p, q, a) for p, q, a in rows])))

    target = floor([(f.power_db, f.quality_db, a) for f, a in zip(light, light_air)])
    for _ in range(NOISE_REPLAYS):
        sims = _replay(light, prof, seed + 1100)
        step = float(np.clip(target - floor([(s["power_db"], s["quality_db"], a) for s, a in zip(sims, light_air)]),
                             -15.0, 15.0))
        prof = _update(prof, link={"iq_scale_db": prof["link"]["iq_scale_db"] + step,
                                   "tx_power_dbm": prof["link"]["tx_power_dbm"] - step})
        noise_bin_db += step
        say(f"noise floor by replay: step {step:+.2f} dB -> per-bin noise {noise_bin_db:.1f} dB")
    return prof, noise_bin_db


def _fit_overhead(light, light_air, prof, seed) -> dict:
    """The extra off-lock probability near overhead, per elevation node, by replays.

    Off lock a period loses ``track_depth_db`` times a uniform draw, so an unlocked period near
    overhead, where the signal is strong, is often still read as locked: the replayed lost
    fraction of a node grows from ``s0`` (no extra unlock) to ``s1`` (``p = 1``), about linearly
    in ``p``. Each node takes ``p = (r - s0) / (s1 - s0)`` for its real lost fraction ``r``,
    then ``OVERHEAD_REFINE`` corrections on replays of the fitted table (the nodes interpolate
    into each other); ``p`` stays in [0, 1], and a node where even ``p = 1`` loses less than the
    real flights keeps 1. The table rises toward the antennas' null on the axis (isotonic in
    elevation, nodes weighted by their rows: a single hover must not make it zig-zag). Nodes
    with too few rows take their lower neighbour's value.
    """
    nodes = np.asarray(OVERHEAD_NODES_DEG)
    width = nodes[1] - nodes[0]
    el = np.concatenate([f.geometry()["elevation_deg"][a] for f, a in zip(light, light_air)])
    lost_r = np.concatenate([(f.quality_db < LOST_QUALITY_DB)[a] for f, a in zip(light, light_air)])
    sel = [np.abs(el - c) <= width / 2 for c in nodes]
    rows = np.array([float(m.sum()) for m in sel])
    real = np.array([float(lost_r[m].mean()) if m.any() else 0.0 for m in sel])
    ok = (rows >= OVERHEAD_MIN_ROWS) & (nodes > nodes[0])

    def lost_per_node(values) -> np.ndarray:
        trial = _update(prof, receiver={"overhead_elevation_deg": list(OVERHEAD_NODES_DEG),
                                        "overhead_unlock": [float(v) for v in values]})
        sims = _replay(light, trial, seed + 1300)
        lost_s = np.concatenate([(s["quality_db"] < LOST_QUALITY_DB)[a] for s, a in zip(sims, light_air)])
        return np.array([float(lost_s[m].mean()) if m.any() else 0.0 for m in sel])

    def carried(values) -> list[float]:  # nodes with too few rows take their lower neighbour's value
        out, last = [], 0.0
        for v, good in zip(values, ok):
            last = float(v) if good else last
            out.append(round(last, 3))
        out[0] = 0.0  # the table starts at the first node
        return out

    def monotone(values) -> np.ndarray:  # rising toward the axis null, weighted by the nodes' rows
        out = np.clip(values, 0.0, 1.0)
        if ok.sum() > 1:
            out[ok] = IsotonicRegression(y_min=0.0, y_max=1.0).fit_transform(nodes[ok], out[ok], sample_weight=rows[ok])
        return out

    s0 = lost_per_node(np.zeros(nodes.size))
    s1 = lost_per_node(np.r_[0.0, np.ones(nodes.size - 1)])
    slope = np.maximum(s1 - s0, 1e-3)
    p = monotone((real - s0) / slope)
    for _ in range(OVERHEAD_REFINE):
        p = monotone(p + (real - lost_per_node(carried(p))) / slope)
    return {"overhead_elevation_deg": list(OVERHEAD_NODES_DEG), "overhead_unlock": carried(p)}


def _runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of runs of True."""
    m = np.r_[False, mask, False].astype(np.int8)
    d = np.diff(m)
    return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)


def _fit_dropouts(flights, air, preds, level, gain, nodes, noise_bin_db) -> dict:
    lost_slow, n_slow, lost_fast, n_fast, speeds, run_s = 0, 0, 0, 0, [], []
    for k, (f, a, det) in enumerate(zip(flights, air, preds)):
        el = f.geometry()["elevation_deg"]
        expected = det["signal_db"] + level[k] + np.interp(el, nodes, gain)
        strong = a & (expected > noise_bin_db + 45.0)
        lost = strong & (f.quality_db < LOST_QUALITY_DB)
        dt = float(np.median(np.diff(f.t_s)))
        run_s.extend(_runs(lost) * dt)
        speed = np.hypot(f.track.ve_mps, f.track.vn_mps)
        fast = speed >= 2.0
        starts = np.flatnonzero(np.diff(lost.astype(np.int8)) == 1) + 1
        lost_slow += np.sum(~fast[starts])
        lost_fast += np.sum(fast[starts])
        n_slow += np.sum(strong & ~fast) * dt
        n_fast += np.sum(strong & fast) * dt
        speeds.extend(speed[strong & fast])
    if not run_s:
        return {"rate_hz": 0.0, "rate_per_mps": 0.0, "mean_duration_s": 0.5}
    duration = float(np.mean(run_s))
    r_slow = lost_slow / max(n_slow, 1e-9)
    r_fast = lost_fast / max(n_fast, 1e-9)
    slope = max(0.0, (r_fast - r_slow) / max(float(np.mean(speeds)) if speeds else 1.0, 1e-9))
    return {"rate_hz": round(float(r_slow), 5), "rate_per_mps": round(float(slope), 5),
            "mean_duration_s": round(max(duration, 0.01), 4)}


def _censoring_step(flights, air, sims, key, nodes, values, sign: float, damping: float = 0.8) -> np.ndarray:
    """Move each node by the damped real-minus-simulated level of its bin of ``key``.

    Where the real signal is nearly always locked the level is the median power; elsewhere it
    is the shift of the simulated (noiseless) signal distribution that makes the simulated lock
    fraction equal the real one (quantile mapping on the latent signal level), which still moves
    where most rows sit at the noise floor.
    """
    width = nodes[1] - nodes[0]
    rp, sp, rq, sq, ss, x = (np.concatenate(v) for v in zip(*[
        (f.power_db[a], s["power_db"][a], f.quality_db[a], s["quality_db"][a], s["signal_db"][a],
         f.geometry()[key][a]) for f, a, s in zip(flights, air, sims)]))
    delta = np.full(nodes.size, np.nan)
    for j, c in enumerate(nodes):
        sel = np.abs(x - c) <= width / 2
        if sel.sum() < 100:
            continue
        lock_r = np.mean(rq[sel] >= LOST_QUALITY_DB)
        lock_s = np.mean(sq[sel] >= LOST_QUALITY_DB)
        if LEVEL_MATCH == "quantile" or (lock_r >= 0.9 and lock_s >= 0.9):
            u = 100.0 * (1.0 - 0.5 * max(lock_r, 0.2))
            delta[j] = np.percentile(rp[sel], u) - np.percentile(sp[sel], u)
        else:
            lr, ls = np.clip([lock_r, lock_s], 0.02, 0.98)
            delta[j] = np.percentile(ss[sel], 100 * (1 - ls)) - np.percentile(ss[sel], 100 * (1 - lr))
        delta[j] = float(np.clip(delta[j], -15.0, 15.0))
    ok = np.isfinite(delta)
    if not ok.any():
        return values
    step = np.where(ok, delta, 0.0)
    return values + sign * damping * step


def _fit_k_factor(flights, air, prof, seed) -> float:
    real = []
    for f, a in zip(flights, air):
        real.append(fluctuation_1s_db(f.t_s[a], f.power_db[a], f.quality_db[a] >= LOST_QUALITY_DB, min_rows=8))
    target = float(np.nanmedian(real))
    best, best_err = prof["fading"]["k_factor_db"], math.inf
    for k_db in (6.0, 10.0, 15.0, 20.0, 30.0):
        sims = _replay(flights, _update(prof, fading={"k_factor_db": k_db}), seed + 7)
        vals = [fluctuation_1s_db(f.t_s[a], s["power_db"][a], s["quality_db"][a] >= LOST_QUALITY_DB, min_rows=8)
                for f, a, s in zip(flights, air, sims)]
        err = abs(float(np.nanmedian(vals)) - target)
        if err < best_err:
            best, best_err = k_db, err
    return float(best)
