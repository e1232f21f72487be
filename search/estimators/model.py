"""The measurement model: what power a sounder bin should read, and how wrong it may be.

``power_db = level_db - 20 log10(d_m) + gain(elevation in the antenna frame) + e``

* ``level_db`` is the unknown transmit level (per flight / per profile); the estimator
  marginalises it on a grid around ``level_mean_db`` with a ``level_sd_db`` prior.
* ``gain`` is a piecewise-linear profile of the elevation of the rover as seen from the UAV
  antenna, i.e. after rotating the line of sight into the body frame by roll, pitch and yaw
  (the antenna tilts with the airframe, so attitude moves the overhead null).
* optionally (``azimuth_cos_db``, ``azimuth_sin_db``, 0 by default) the gain has a first
  harmonic of the rover's bearing in the airframe (0 at the nose, 90 at the right wing), one
  pair per elevation knot: the airframe and the mounting make the vehicle antenna's pattern
  depend on direction, not only on elevation.
* optionally (``excess_knots_m``, ``excess_loss_db``; none by default) an excess loss
  piecewise-linear in the distance (flat beyond the end knots, 0 at the first) is subtracted,
  fitted jointly with the gain (the testbed channel's profile has one: foliage and ground
  clutter beyond ~150 m).
* ``e`` follows a two-piece Student-t: wide below the prediction (fades and blockage make deep
  drops weak evidence), narrow above it (a strong reading is strong evidence). Both scales
  are multiplied by ``exp(noise_log_scale(elevation))``, a piecewise-linear profile on the
  gain knots fitted with the gain: the low-elevation readings (ground, foliage, the gain
  curve known least there) scatter ~1.5x more than those at 30-45 deg, and are trusted less.
* a bin that did not lock carries only ``P(unlocked | predicted power)``, a logistic in the
  predicted power (``lock_mid_db``, ``lock_width_db``); the estimator widens it by
  ``lock_width_scale`` (unlocked bins come in long, correlated runs).
* optionally (``offlock_weight`` > 0; 0 by default, and wherever the fit found no signal) an
  unlocked bin also carries the median power of its readings that did not lock: on the real
  flights it rises with the signal (~0.6 dB per dB of predicted power, ~30 dB below it) above a
  noise floor. Its mean is the power sum ``floor + (intercept + slope * predicted)`` (dB) and
  its residual a Student-t of scale ``offlock_sigma_db``; on simulated channels, where such
  readings are pure noise, the fit leaves the weight at 0.
* the level prior is Gaussian plus a ``level_floor`` share of uniform mass.
* the estimate is the posterior mean over the most probable cells holding ``mean_mass`` of
  the mass (1: the plain posterior mean), or with ``point_estimate = "median"`` the posterior's
  spatial (geometric) median, the point of least expected distance to the rover: the Bayes
  estimate for the error a mission is scored by (the mean is the one for squared error).
* ``tempering`` scales every log-likelihood (bins are correlated in time; it is fitted so the
  90 % regions cover the truth ~90 % of the time).
"""

from __future__ import annotations

import json

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.special import gammaln

from search.errors import ConfigError, InputError

__all__ = [
    "MeasurementModel",
    "POINT_ESTIMATES",
    "DATA_DIR",
    "DEFAULT_MODEL",
    "load_model",
    "antenna_elevation_deg",
    "antenna_direction_deg",
    "two_piece_t_logpdf",
]

DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_MODEL = DATA_DIR / "testbed2023.toml"
#: what :meth:`GridPosterior.estimate` reports: the posterior mean (least expected squared
#: error) or its spatial median (least expected distance)
POINT_ESTIMATES = ("mean", "median")
#: the largest magnitude a model's number may have (dB, degrees, metres, counts: a fitted
#: model's are all far below; 1e300 had passed and made every radius 2 m)
MAX_MAGNITUDE = 1e6
_TEXT_FIELDS = ("source", "point_estimate")
MAX_TEMPERING = 100.0
MAX_LEVEL_STEPS = 500   # transmit levels on each side of the prior's mean (the shipped models: 15)
MIN_BIN_S, MAX_BIN_S = 0.1, 60.0


@dataclass
class MeasurementModel:
    """Parameters of the bin-level measurement model (see the module docstring)."""

    knots_deg: list[float] = field(default_factory=lambda: [-10.0, 0.0, 5.0, 10.0, 15.0, 20.0, 30.0,
                                                               40.0, 50.0, 60.0, 70.0, 80.0, 90.0])
    gain_db: list[float] = field(default_factory=lambda: [0.0] * 13)
    noise_log_scale: list[float] | None = None
    azimuth_cos_db: list[float] | None = None
    azimuth_sin_db: list[float] | None = None
    excess_knots_m: list[float] | None = None
    excess_loss_db: list[float] | None = None
    path_loss_exponent: float = 2.0
    level_mean_db: float = 60.0
    level_sd_db: float = 3.0
    level_span_db: float = 15.0
    level_step_db: float = 1.0
    sigma_below_db: float = 8.0
    sigma_above_db: float = 4.0
    nu: float = 4.0
    lock_mid_db: float = -20.0
    lock_width_db: float = 3.0
    lock_floor: float = 0.05
    lock_width_scale: float = 1.0
    level_floor: float = 0.02
    offlock_weight: float = 0.0
    offlock_floor_db: float = -50.0
    offlock_intercept_db: float = -30.0
    offlock_slope: float = 0.0
    offlock_sigma_db: float = 5.0
    mean_mass: float = 1.0
    point_estimate: str = "mean"
    tempering: float = 1.0
    bin_s: float = 1.0
    lock_quality_db: float = 60.0
    min_locked_fraction: float = 0.3
    full_weight_locked: int = 15
    min_alt_m: float = 5.0
    rover_height_m: float = 1.5
    use_attitude: bool = True
    novelty_radius_m: float = 0.0
    novelty_count: float = 3.0
    source: str = ""

    def __post_init__(self) -> None:
        self._check_finite()
        if len(self.knots_deg) != len(self.gain_db) or len(self.knots_deg) < 2:
            raise ConfigError("model: knots_deg and gain_db must have the same length (>= 2)")
        if self.noise_log_scale is None:
            self.noise_log_scale = [0.0] * len(self.knots_deg)
        if len(self.noise_log_scale) != len(self.knots_deg):
            raise ConfigError("model: noise_log_scale must have one value per knot")
        for name in ("azimuth_cos_db", "azimuth_sin_db"):
            if getattr(self, name) is None:
                setattr(self, name, [0.0] * len(self.knots_deg))
            if len(getattr(self, name)) != len(self.knots_deg):
                raise ConfigError(f"model: {name} must have one value per knot")
        if (self.excess_knots_m is None) != (self.excess_loss_db is None):
            raise ConfigError("model: excess_knots_m and excess_loss_db go together")
        if self.excess_knots_m is not None:
            if len(self.excess_knots_m) != len(self.excess_loss_db) or len(self.excess_knots_m) < 2:
                raise ConfigError("model: excess_knots_m and excess_loss_db must have the same length (>= 2)")
            if np.any(np.diff(self.excess_knots_m) <= 0):
                raise ConfigError("model: excess_knots_m must increase")
        if np.any(np.diff(self.knots_deg) <= 0):
            raise ConfigError("model: knots_deg must increase")
        for name in ("sigma_below_db", "sigma_above_db", "nu", "lock_width_db", "level_step_db",
                     "bin_s", "tempering", "lock_width_scale", "offlock_sigma_db"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"model: {name} must be > 0 (got {getattr(self, name)})")
        if not self.tempering <= MAX_TEMPERING:
            raise ConfigError(f"model: tempering must be at most {MAX_TEMPERING:g} (got {self.tempering}): it "
                              "scales every log-likelihood, and a calibrated one is under 1")
        if not 0 <= self.lock_floor < 0.5:
            raise ConfigError("model: lock_floor must be in [0, 0.5)")
        if not 0 <= self.level_floor < 1:
            raise ConfigError("model: level_floor must be in [0, 1)")
        if not self.offlock_weight >= 0:
            raise ConfigError("model: offlock_weight must be >= 0")
        if not 0 < self.mean_mass <= 1:
            raise ConfigError("model: mean_mass must be in (0, 1]")
        if self.point_estimate not in POINT_ESTIMATES:
            raise ConfigError(f"model: point_estimate must be one of {', '.join(POINT_ESTIMATES)} "
                              f"(got {self.point_estimate!r})")
        if not self.level_sd_db > 0:
            raise ConfigError(f"model: level_sd_db must be > 0 (got {self.level_sd_db})")
        if not self.level_span_db >= 0:
            raise ConfigError(f"model: level_span_db must be >= 0 (got {self.level_span_db})")
        # the posterior holds cells x levels numbers: level_step_db = 1e-9 had asked for 224 GiB
        if self.level_span_db / self.level_step_db > MAX_LEVEL_STEPS:
            raise ConfigError(f"model: level_span_db / level_step_db = {self.level_span_db / self.level_step_db:.6g} "
                              f"levels each side; at most {MAX_LEVEL_STEPS}")
        if not MIN_BIN_S <= self.bin_s <= MAX_BIN_S:
            raise ConfigError(f"model: bin_s must be within [{MIN_BIN_S:g}, {MAX_BIN_S:g}] s (got {self.bin_s}): "
                              "a bin holds several sounder periods (32.8 ms)")
        if not self.full_weight_locked >= 1:   # readings for full weight: min(1, n_locked / this)
            raise ConfigError(f"model: full_weight_locked must be >= 1 (got {self.full_weight_locked})")
        if not self.novelty_count > 0:
            raise ConfigError(f"model: novelty_count must be > 0 (got {self.novelty_count})")
        if not self.novelty_radius_m >= 0:
            raise ConfigError(f"model: novelty_radius_m must be >= 0 (got {self.novelty_radius_m})")

    def _check_finite(self) -> None:
        """Every number (and every list entry) must be a finite number of at most
        :data:`MAX_MAGNITUDE`: NaN slips through ``<=`` comparisons, an infinite scale or ``nu``
        makes the likelihood NaN, and a TOML string where a number belongs failed later in a
        comparison (a traceback). Text fields (``source``, ``point_estimate``) and the flag
        ``use_attitude`` must be text and a boolean."""
        for k, f in self.__dataclass_fields__.items():
            v = getattr(self, k)
            if k in _TEXT_FIELDS:
                if not isinstance(v, str):
                    raise ConfigError(f"model: {k} must be a string (got {v!r})")
                continue
            if isinstance(f.default, bool):
                if not isinstance(v, bool):
                    raise ConfigError(f"model: {k} must be true or false (got {v!r})")
                continue
            if v is None:
                continue
            is_list = "list" in str(f.type)
            if is_list != isinstance(v, (list, tuple)):
                raise ConfigError(f"model: {k} must be {'a list of numbers' if is_list else 'a number'} (got {v!r})")
            vals = v if is_list else [v]
            for x in vals:
                ok = isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
                if ok:
                    try:
                        ok = math.isfinite(float(x)) and abs(float(x)) <= MAX_MAGNITUDE
                    except OverflowError:   # an int beyond float's range
                        ok = False
                if not ok:
                    raise ConfigError(f"model: {k} must hold finite numbers of at most {MAX_MAGNITUDE:g} "
                                      f"in magnitude (got {x!r})")

    # -- predictions ---------------------------------------------------------------------
    def gain(self, elevation_deg: np.ndarray) -> np.ndarray:
        """Elevation gain profile (dB), flat beyond the end knots."""
        return np.interp(elevation_deg, self.knots_deg, self.gain_db)

    @property
    def has_azimuth(self) -> bool:
        """Whether the gain has an azimuth (body-frame bearing) term."""
        return bool(np.any(self.azimuth_cos_db) or np.any(self.azimuth_sin_db))

    def azimuth_gain(self, elevation_deg: np.ndarray, azimuth_deg: np.ndarray) -> np.ndarray:
        """Azimuth term of the gain (dB): first harmonic of the body-frame bearing, per elevation knot."""
        a = np.radians(azimuth_deg)
        return (np.interp(elevation_deg, self.knots_deg, self.azimuth_cos_db) * np.cos(a)
                + np.interp(elevation_deg, self.knots_deg, self.azimuth_sin_db) * np.sin(a))

    def noise_scale(self, elevation_deg: np.ndarray) -> np.ndarray:
        """Factor on both residual scales at an antenna elevation (1 at the profile's zeros)."""
        return np.exp(np.interp(elevation_deg, self.knots_deg, self.noise_log_scale))

    def base_db(self, distance_m: np.ndarray, elevation_deg: np.ndarray,
                azimuth_deg: np.ndarray | None = None) -> np.ndarray:
        """Predicted power without the transmit level: ``-10 n log10 d + gain(el) [+ azimuth term]``."""
        d = np.maximum(distance_m, 1.0)
        out = -10.0 * self.path_loss_exponent * np.log10(d) + self.gain(elevation_deg)
        if self.excess_knots_m is not None:
            out = out - np.interp(d, self.excess_knots_m, self.excess_loss_db)
        if azimuth_deg is not None and self.has_azimuth:
            out = out + self.azimuth_gain(elevation_deg, azimuth_deg)
        return out

    def level_grid(self, mean_db: float | None = None) -> np.ndarray:
        """Transmit levels the estimator marginalises over."""
        mu = self.level_mean_db if mean_db is None else mean_db
        k = int(round(self.level_span_db / self.level_step_db))
        return mu + self.level_step_db * np.arange(-k, k + 1)

    def level_log_prior(self, levels: np.ndarray) -> np.ndarray:
        """Gaussian prior on the level with a ``level_floor`` share of uniform mass."""
        z = (levels - self.level_mean_db) / self.level_sd_db
        g = np.exp(-0.5 * z * z)
        g /= g.sum()
        p = (1.0 - self.level_floor) * g + self.level_floor / len(levels)
        with np.errstate(divide="ignore"):   # no floor: far tails may underflow to -inf
            return np.log(p)

    def locked_loglik(self, residual_db: np.ndarray, elevation_deg: np.ndarray | None = None) -> np.ndarray:
        """Log-density of a locked bin's residual (observed - predicted).

        With *elevation_deg* (broadcastable against *residual_db*) the scales follow
        :meth:`noise_scale`; without it they are the base scales.
        """
        if elevation_deg is None:
            return two_piece_t_logpdf(residual_db, self.sigma_below_db, self.sigma_above_db, self.nu)
        k = self.noise_scale(elevation_deg)
        return two_piece_t_logpdf(residual_db, self.sigma_below_db * k, self.sigma_above_db * k, self.nu)

    def lock_logprob(self, predicted_db: np.ndarray, locked: bool) -> np.ndarray:
        """log P(locked or not | predicted power), the logistic widened by ``lock_width_scale``."""
        x = (np.asarray(predicted_db) - self.lock_mid_db) / (self.lock_width_db * self.lock_width_scale)
        if self.lock_floor == 0:
            # no floor: log-sigmoid, stable where 1 - p_lock rounds to 0 (x >~ 37 gave -inf)
            xc = np.clip(x, -50, 50)
            return -np.logaddexp(0.0, -xc) if locked else -np.logaddexp(0.0, xc)
        p_lock = 1.0 / (1.0 + np.exp(-np.clip(x, -50, 50)))
        p_lock = self.lock_floor + (1.0 - 2.0 * self.lock_floor) * p_lock
        return np.log(p_lock if locked else 1.0 - p_lock)

    @property
    def has_offlock(self) -> bool:
        """Whether unlocked bins' power counts (``offlock_weight`` > 0)."""
        return self.offlock_weight > 0

    def offlock_mean_db(self, predicted_db: np.ndarray) -> np.ndarray:
        """Expected median power of the unlocked readings: power sum of the floor and the signal term."""
        c = math.log(10.0) / 10.0
        sig = self.offlock_intercept_db + self.offlock_slope * np.asarray(predicted_db, dtype=np.float64)
        return np.logaddexp(c * self.offlock_floor_db, c * sig) / c

    def offlock_loglik(self, power_db: float, predicted_db: np.ndarray) -> np.ndarray:
        """Log-density of an unlocked bin's unlocked-reading median power (not weighted)."""
        s = self.offlock_sigma_db
        return two_piece_t_logpdf(power_db - self.offlock_mean_db(predicted_db), s, s, self.nu)

    # -- persistence ---------------------------------------------------------------------
    def to_toml(self) -> str:
        """Serialise as TOML (a flat ``[model]`` table)."""
        lines = ["# foxhunt measurement model (search.estimators); produced by", "#   " + (self.source or "hand-written"),
                 "[model]"]
        for k, v in asdict(self).items():
            if v is None:   # optional terms left out (TOML has no null)
                continue
            if isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, str):
                # a TOML basic string (JSON's escapes are TOML's): a quote in a flight's name must not end it
                lines.append(f"{k} = {json.dumps(v, ensure_ascii=False)}")
            elif isinstance(v, list):
                lines.append(f"{k} = [" + ", ".join(f"{float(x):.4f}" for x in v) + "]")
            elif isinstance(v, int):
                lines.append(f"{k} = {v}")
            else:
                lines.append(f"{k} = {float(v):.6g}")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        """Write the model as TOML."""
        Path(path).write_text(self.to_toml())

    @classmethod
    def from_dict(cls, d: dict) -> "MeasurementModel":
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"model: unknown keys {sorted(unknown)}")
        return cls(**d)


def load_model(path: str | Path | None = None) -> MeasurementModel:
    """Load a model TOML (default: the one fitted on the 2023 testbed flights)."""
    path = Path(path) if path is not None else DEFAULT_MODEL
    if not path.exists() and not path.suffix:
        path = DATA_DIR / f"{path}.toml"
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path}: cannot read model TOML ({exc})") from exc
    if "model" not in data:
        raise InputError(f"{path}: no [model] table")
    return MeasurementModel.from_dict(data["model"])


def two_piece_t_logpdf(r: np.ndarray, s_lo, s_hi, nu: float) -> np.ndarray:
    """Two-piece Student-t log-density: scale ``s_lo`` for r < 0, ``s_hi`` for r >= 0 (continuous at 0).

    The scales may be arrays broadcastable against *r* (one per reading).
    """
    r = np.asarray(r, dtype=np.float64)
    s = np.where(r < 0, s_lo, s_hi)
    c = (gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * math.log(nu * math.pi)
         + np.log(2.0 / (np.asarray(s_lo) + np.asarray(s_hi))))
    return c - (nu + 1) / 2 * np.log1p((r / s) ** 2 / nu)


def _body_frame_deg(d_east: np.ndarray, d_north: np.ndarray, d_up: np.ndarray, roll_deg: float,
                    pitch_deg: float, yaw_deg: float, azimuth: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Elevation and (with *azimuth*) body-frame azimuth of the line of sight, in degrees.

    Rotates the NED line of sight into the body frame: body = R1(roll) R2(pitch) R3(yaw) ned.
    Without *azimuth* only the body-z row is formed (the estimator's hot path needs no more).
    """
    n, e, d = d_north, d_east, -d_up
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    x1 = cy * n + sy * e
    y1 = -sy * n + cy * e
    z2 = sp * x1 + cp * d
    zb = -sr * y1 + cr * z2
    rng = np.sqrt(n * n + e * e + d * d)
    el = np.degrees(np.arcsin(np.clip(zb / np.maximum(rng, 1e-9), -1.0, 1.0)))
    if not azimuth:
        return el, None
    xb = cp * x1 - sp * d
    yb = cr * y1 + sr * z2
    return el, np.degrees(np.arctan2(yb, xb))


def antenna_direction_deg(d_east: np.ndarray, d_north: np.ndarray, d_up: np.ndarray,
                          roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Elevation (as :func:`antenna_elevation_deg`) and body-frame azimuth (deg) of the line of sight.

    The azimuth is the bearing in the airframe's horizontal plane, 0 at the nose, 90 at the
    right wing (the body x-y plane of aerospace yaw-pitch-roll, NED).
    """
    return _body_frame_deg(d_east, d_north, d_up, roll_deg, pitch_deg, yaw_deg, azimuth=True)


def antenna_elevation_deg(d_east: np.ndarray, d_north: np.ndarray, d_up: np.ndarray,
                          roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0
                          ) -> np.ndarray:
    """Elevation (deg) below the antenna's horizontal plane of the line of sight to the rover.

    ``d_*`` is the rover minus the UAV (ENU). The line of sight is rotated into the body frame
    (aerospace yaw-pitch-roll, NED); the antenna axis is the body z axis, so with level flight
    this is the geometric depression angle ``atan(h / r)``.
    """
    return _body_frame_deg(d_east, d_north, d_up, roll_deg, pitch_deg, yaw_deg, azimuth=False)[0]
