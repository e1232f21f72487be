"""Channel profiles: typed, validated parameter sets loaded from TOML.

A profile is a TOML file with one table per model (``[link]``, ``[noise]``, ``[antenna]``,
``[ground]``, ``[shadowing]``, ``[fading]``, ``[dropout]``, ``[impairments]``, ``[receiver]``).
Missing keys take the defaults below (an empty file is a noiseless free-space link); unknown
tables or keys, wrong types and out-of-range values raise :class:`ConfigError` naming the file
and the field, on load and in :meth:`Profile.replace` alike. ``[fit]``, the fit's bookkeeping,
may hold strings, booleans, finite numbers (64-bit integers) and lists and tables of those, so it
always writes back as TOML and as strict JSON. The shipped profiles live in ``channel/profiles/``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

__all__ = [
    "Profile",
    "LinkBudget",
    "NoiseModel",
    "AntennaModel",
    "GroundModel",
    "ShadowingModel",
    "FadingModel",
    "DropoutModel",
    "Impairments",
    "ReceiverModel",
    "load_profile",
    "list_profiles",
    "profile_to_toml",
    "PROFILE_DIR",
]

PROFILE_DIR = Path(__file__).resolve().parent / "profiles"


# Ranges of the list fields' entries, dB. The fit produces airframe gains within [-30, 20] dB and
# excess losses within [0, 40] dB; a passive installation gives no more than a few dB of gain, an
# airframe null or clutter a few tens of dB of loss. Beyond these a table entry is a typo (1e308
# overflowed to inf and wrote nan rows; an excess loss of -500 dB was a 500 dB gain).
AIRFRAME_GAIN_RANGE_DB = (-60.0, 30.0)
EXCESS_LOSS_MAX_DB = 200.0


def _p(default, lo=None, hi=None, doc=""):
    """A profile field with an inclusive range check (of each entry, for a list field)."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "doc": doc})


@dataclass(frozen=True)
class LinkBudget:
    """Transmit level and the scale from antenna-port power to receiver IQ."""

    carrier_hz: float = _p(3.4e9, 1e6, 1e12, "carrier frequency")
    tx_power_dbm: float = _p(0.0, -100.0, 60.0, "transmit power at the antenna port")
    iq_scale_db: float = _p(0.0, -200.0, 200.0, "IQ power (dBFS) per dBm at the RX antenna port; 0 with tx 0 dBm = unit-gain link at 0 dB path")
    tx_level_sigma_db: float = _p(0.0, 0.0, 20.0, "per-realisation spread of the transmit level (flight to flight)")
    free_space: bool = _p(True, doc="apply free-space loss (False: path gain 0 dB, for loopback tests)")
    distance_exponent: float = _p(2.0, 1.0, 6.0, "path-loss exponent (2 = free space)")
    excess_distance_m: tuple = _p((), 0.0, 1e6, "nodes of the excess (clutter) loss against 3-D distance")
    excess_loss_db: tuple = _p((), 0.0, EXCESS_LOSS_MAX_DB, "excess loss at the nodes, dB (held constant beyond the ends)")


@dataclass(frozen=True)
class NoiseModel:
    """Receiver thermal noise: k T B plus the noise figure, scaled like the signal."""

    enabled: bool = _p(False)
    temperature_k: float = _p(290.0, 1.0, 10000.0)
    noise_figure_db: float = _p(5.0, 0.0, 80.0)
    bandwidth_hz: float = _p(0.0, 0.0, 1e10, "noise bandwidth; 0 = the sample rate")
    level_sigma_db: float = _p(0.0, 0.0, 30.0, "per-realisation spread of the noise level (flight to flight)")
    jitter_db: float = _p(0.0, 0.0, 30.0, "per-period log-normal jitter of the noise level (gain, interference)")


@dataclass(frozen=True)
class AntennaModel:
    """Antenna patterns of both ends and the installation correction."""

    tx_pattern: str = _p("isotropic", doc="isotropic | dipole | sa1400 | rmwb1")
    tx_axis: str = _p("up", doc="world direction of the TX antenna's polar axis (theta=0): up | down")
    rx_pattern: str = _p("isotropic")
    rx_axis: str = _p("up", doc="body direction of the RX antenna's polar axis: up | down")
    attitude: bool = _p(True, doc="rotate the RX antenna with the vehicle's roll/pitch/yaw")
    airframe_elevation_deg: tuple = _p((), -90.0, 90.0, "nodes of the installation gain vs elevation")
    airframe_gain_db: tuple = _p((), *AIRFRAME_GAIN_RANGE_DB, "installation (airframe) gain at the nodes, dB")
    airframe_azimuth_deg: tuple = _p((), 0.0, 360.0, "body azimuth nodes (0 = the rover ahead of the UAV's nose, cw), [0, 360)")
    airframe_azimuth_low_db: tuple = _p((), *AIRFRAME_GAIN_RANGE_DB, "airframe gain vs body azimuth at low elevation")
    airframe_azimuth_high_db: tuple = _p((), *AIRFRAME_GAIN_RANGE_DB, "airframe gain vs body azimuth at high elevation")
    airframe_blend_deg: tuple = _p((10.0, 40.0), -90.0, 90.0, "elevations where the low table ends and the high one is whole")


@dataclass(frozen=True)
class GroundModel:
    """Flat-earth ground reflection (two-ray) with a Fresnel coefficient."""

    enabled: bool = _p(False)
    rel_permittivity: float = _p(15.0, 1.0, 100.0)
    conductivity_s_m: float = _p(0.005, 0.0, 100.0)
    polarization: str = _p("vertical", doc="vertical | horizontal")
    roughness_m: float = _p(0.0, 0.0, 10.0, "rms height of the ground (Rayleigh roughness factor)")
    ground_up_m: float = _p(0.0, -1000.0, 1000.0, "ENU height of the (flat) ground plane")


@dataclass(frozen=True)
class ShadowingModel:
    """Spatially correlated log-normal shadowing over the field (frozen per realisation)."""

    sigma_db: float = _p(0.0, 0.0, 30.0)
    correlation_m: float = _p(20.0, 0.1, 10000.0, "distance where the correlation falls to 1/e")
    n_components: int = _p(256, 8, 4096, "random Fourier features of the field")
    kernel: str = _p("gaussian", doc="covariance shape: gaussian (smooth) | exponential (rough)")


@dataclass(frozen=True)
class FadingModel:
    """Rician small-scale fading with Doppler from the relative motion."""

    enabled: bool = _p(False)
    k_factor_db: float = _p(10.0, -30.0, 60.0)
    n_sinusoids: int = _p(16, 1, 256)
    min_doppler_hz: float = _p(0.5, 0.0, 1e4, "Doppler floor (wind, rotors) when hovering")


@dataclass(frozen=True)
class DropoutModel:
    """Receiver dropouts: an on/off process whose start rate grows with speed and turning."""

    rate_hz: float = _p(0.0, 0.0, 100.0, "dropout starts per second at rest")
    rate_per_mps: float = _p(0.0, 0.0, 100.0, "added start rate per m/s of horizontal speed")
    rate_per_dps: float = _p(0.0, 0.0, 100.0, "added start rate per deg/s of yaw rate")
    mean_duration_s: float = _p(0.5, 0.001, 100.0)
    depth_db: float = _p(40.0, 0.0, 200.0, "signal attenuation during a dropout")


@dataclass(frozen=True)
class Impairments:
    """Radio impairments applied at IQ level (and their effect at measurement level)."""

    cfo_hz: float = _p(0.0, -1e6, 1e6, "fixed carrier offset")
    cfo_sigma_hz: float = _p(0.0, 0.0, 1e6, "per-realisation random carrier offset (std)")
    clock_ppm: float = _p(0.0, -1000.0, 1000.0, "sample-clock offset")
    clip_level: float = _p(0.0, 0.0, 1e6, "front-end clipping amplitude per I/Q rail; 0 = off")


@dataclass(frozen=True)
class ReceiverModel:
    """What the sounder reports: its gain setting and the lock decision."""

    gain_rx_db: float = _p(30.0, -100.0, 200.0)
    lock_quality_db: float = _p(55.0, 0.0, 200.0, "quality above which a period counts as locked")
    track_level_db: float = _p(-200.0, -200.0, 200.0, "signal level (power_db scale) where the receiver's loops keep lock half the time; -200 = an ideal receiver")
    track_width_db: float = _p(3.0, 0.1, 50.0, "logistic width of the tracking-loss probability")
    track_hold_s: float = _p(0.3, 0.0, 100.0, "mean time the receiver stays in one tracking state")
    track_depth_db: float = _p(40.0, 0.0, 200.0, "largest loss of the correlation peak while the loops are off lock (uniform up to it)")
    overhead_elevation_deg: tuple = _p((), -90.0, 90.0, "elevation nodes (rising) of the extra loss of lock near overhead")
    overhead_unlock: tuple = _p((), 0.0, 1.0, doc="probability (0..1) that a period is off lock at the nodes whatever the level (0 below the first node, the last value above the last)")
    off_lock: str = _p("attenuate", doc="attenuate | decorrelate: what an off-lock period's lost peak becomes; attenuate: it is gone; decorrelate: its energy stays in the period, spread over every delay bin like noise (the energy-conserving reading of a receiver whose loops lost the carrier: a strong signal off lock reads ~39 dB under its peak, as the real flights' lost rows do)")
    track_iq: bool = _p(True, doc="apply the modelled loss of lock to the IQ as well, so a receiver without the testbed's loop behaviour reads what the testbed receiver reported; false when the IQ feeds a receiver that loses lock by itself")


_SECTIONS: dict[str, type] = {
    "link": LinkBudget,
    "noise": NoiseModel,
    "antenna": AntennaModel,
    "ground": GroundModel,
    "shadowing": ShadowingModel,
    "fading": FadingModel,
    "dropout": DropoutModel,
    "impairments": Impairments,
    "receiver": ReceiverModel,
}

_CHOICES = {
    ("antenna", "tx_pattern"): ("isotropic", "dipole", "sa1400", "rmwb1"),
    ("antenna", "rx_pattern"): ("isotropic", "dipole", "sa1400", "rmwb1"),
    ("antenna", "tx_axis"): ("up", "down"),
    ("antenna", "rx_axis"): ("up", "down"),
    ("ground", "polarization"): ("vertical", "horizontal"),
    ("receiver", "off_lock"): ("attenuate", "decorrelate"),
    ("shadowing", "kernel"): ("gaussian", "exponential"),
}


@dataclass(frozen=True)
class Profile:
    """A complete channel description (immutable); build with :func:`load_profile`."""

    name: str = "custom"
    description: str = ""
    source: str = ""
    link: LinkBudget = field(default_factory=LinkBudget)
    noise: NoiseModel = field(default_factory=NoiseModel)
    antenna: AntennaModel = field(default_factory=AntennaModel)
    ground: GroundModel = field(default_factory=GroundModel)
    shadowing: ShadowingModel = field(default_factory=ShadowingModel)
    fading: FadingModel = field(default_factory=FadingModel)
    dropout: DropoutModel = field(default_factory=DropoutModel)
    impairments: Impairments = field(default_factory=Impairments)
    receiver: ReceiverModel = field(default_factory=ReceiverModel)
    fit: dict = field(default_factory=dict)

    def replace(self, **sections: Any) -> "Profile":
        """A copy with some fields changed, validated as a loaded profile is.

        Parameters
        ----------
        **sections
            A model table's changes as a dict (``noise={"enabled": False}``: the other keys keep
            their values), ``fit=`` a whole new fit record, or ``name=`` / ``description=`` /
            ``source=`` strings. Tuples, numpy scalars and arrays stand for TOML lists and numbers.

        Returns
        -------
        Profile
            The changed copy (``p.replace(noise={"enabled": False})``).

        Raises
        ------
        ConfigError
            An unknown table or key, a wrong type or an out-of-range value (named as
            ``Profile.replace: [table] key``), exactly as :func:`load_profile` would refuse it.
        """
        data = self.to_dict()
        for sec, values in sections.items():
            if sec in _SECTIONS:
                if not isinstance(values, dict):
                    raise ConfigError(f"Profile.replace: [{sec}] must be a dict of changes, "
                                      f"got {type(values).__name__}")
                data[sec] = {**data[sec], **{k: _plain(v) for k, v in values.items()}}
            elif sec == "fit":
                data["fit"] = _plain(values)
            elif sec in ("name", "description", "source"):
                data["profile"][sec] = values
            else:
                raise ConfigError(f"Profile.replace: {sec}: unknown table or field (known: name, description, "
                                  f"source, {', '.join(_SECTIONS)}, fit)")
        # dataclasses.replace skipped every check (a NaN power or an unlock probability of 7 reached
        # the kernels): the copy goes through the loader's validation instead
        return profile_from_dict(data, where="Profile.replace")

    def to_dict(self) -> dict:
        """Plain nested dict (the TOML layout)."""
        out: dict[str, Any] = {"profile": {"name": self.name, "description": self.description,
                                           "source": self.source}}
        for sec in _SECTIONS:
            out[sec] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in dataclasses.asdict(getattr(self, sec)).items()}
        if self.fit:
            out["fit"] = dict(self.fit)
        return out

    def digest(self) -> str:
        """A short SHA-256 of the channel this profile describes (every section but the name,
        description, source and fit record), so a model fitted on it can say which channel it saw."""
        body = {k: v for k, v in self.to_dict().items() if k not in ("profile", "fit")}
        text = json.dumps(body, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _is_finite_number(v: Any) -> bool:
    """A real number (not a bool) with a finite value; a huge TOML integer is not finite as a float."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)  # int beyond float range: OverflowError, not a traceback
    except OverflowError:
        return False


def _check_value(where: str, sec: str, key: str, f: dataclasses.Field, value: Any) -> Any:
    default = f.default
    name = f"{where}: [{sec}] {key}"
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    if isinstance(default, tuple):  # lists of numbers, each entry within [lo, hi]
        if not isinstance(value, list) or not all(_is_finite_number(v) for v in value):
            raise ConfigError(f"{name} = {_short(value)}: must be a list of finite numbers")
        for i, v in enumerate(value):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ConfigError(f"{name}[{i}] = {_short(v)}: must be in [{lo:g}, {hi:g}]")
        return tuple(float(v) for v in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {_short(value)}: must be true or false")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} = {_short(value)}: must be a string")
        choices = _CHOICES.get((sec, key))
        if choices and value not in choices:
            raise ConfigError(f"{name} = {value!r}: must be one of {', '.join(choices)}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} = {_short(value)}: must be an integer")
    elif not _is_finite_number(value):
        raise ConfigError(f"{name} = {_short(value)}: must be a finite number")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{name} = {_short(value)}: must be in [{lo}, {hi}]")
    return type(default)(value)


def _short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters (a 300-digit integer would drown the message)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


_INT64 = (-2 ** 63, 2 ** 63 - 1)  # TOML integers are 64-bit


def _plain(value: Any) -> Any:
    """Tuples, numpy arrays and numpy scalars as the lists and numbers a TOML file gives."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _check_fit(where: str, key: str, value: Any) -> Any:
    """A [fit] record value as plain data: strings, booleans, finite numbers (64-bit integers),
    and lists and tables of those; anything else (a TOML date, NaN, inf) is refused, so the
    record always writes back as TOML and as strict JSON.

    Raises
    ------
    ConfigError
        Naming ``[fit] key`` (dotted for nested tables, ``[i]`` for list entries).
    """
    name = f"{where}: [fit] {key}"
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if not _INT64[0] <= value <= _INT64[1]:
            raise ConfigError(f"{name} = {_short(value)}: integer out of the 64-bit range of TOML")
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"{name} = {value!r}: must be a finite number")
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_check_fit(where, f"{key}[{i}]", v) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(f"{name}: key {k!r} must be a string")
            out[k] = _check_fit(where, f"{key}.{k}", v)
        return out
    raise ConfigError(f"{name} = {_short(value)}: a fit record holds strings, booleans, finite numbers "
                      f"and lists or tables of those, not {type(value).__name__}")



def _check_increasing(where: str, section: str, name: str, nodes, lo: float, hi: float) -> None:
    """Refuse interpolation nodes that do not strictly increase within [lo, hi] (naming the field)."""
    if any(b <= a for a, b in zip(nodes, nodes[1:])) or any(not lo <= x <= hi for x in nodes):
        raise ConfigError(f"{where}: [{section}] {name} must increase within [{lo}, {hi}]")

def profile_from_dict(data: dict, where: str = "<dict>") -> Profile:
    """Validate a nested dict (the TOML layout) into a :class:`Profile`; errors name ``where``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: a profile must be a table")
    head = data.get("profile", {})
    if not isinstance(head, dict):
        raise ConfigError(f"{where}: [profile] must be a table")
    for key in head:
        if key not in ("name", "description", "source"):
            raise ConfigError(f"{where}: [profile] {key}: unknown key (known: name, description, source)")
        if not isinstance(head[key], str):
            raise ConfigError(f"{where}: [profile] {key} = {head[key]!r}: must be a string")
    kwargs: dict[str, Any] = {k: head[k] for k in head}
    for sec, value in data.items():
        if sec in ("profile", "fit"):
            continue
        if sec not in _SECTIONS:
            raise ConfigError(f"{where}: [{sec}]: unknown table (known: profile, {', '.join(_SECTIONS)}, fit)")
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: [{sec}] must be a table")
    for sec, cls in _SECTIONS.items():
        table = data.get(sec, {})
        known = {f.name: f for f in fields(cls)}
        values: dict[str, Any] = {}
        for key, value in table.items():
            if key not in known:
                raise ConfigError(f"{where}: [{sec}] {key}: unknown key (known: {', '.join(known)})")
            values[key] = _check_value(where, sec, key, known[key], value)
        kwargs[sec] = cls(**values)
    fit = _plain(data.get("fit", {}))
    if not isinstance(fit, dict):
        raise ConfigError(f"{where}: [fit] must be a table")
    for key in fit:
        if not isinstance(key, str):
            raise ConfigError(f"{where}: [fit] key {key!r} must be a string")
    # unchecked, a TOML date came back as datetime.date(...) (not TOML) and broke show --json
    kwargs["fit"] = {k: _check_fit(where, k, v) for k, v in fit.items()}
    prof = Profile(**kwargs)
    ant = prof.antenna
    if len(ant.airframe_elevation_deg) != len(ant.airframe_gain_db):
        raise ConfigError(f"{where}: [antenna] airframe_gain_db has {len(ant.airframe_gain_db)} values but "
                          f"airframe_elevation_deg has {len(ant.airframe_elevation_deg)}")
    _check_increasing(where, "antenna", "airframe_elevation_deg", ant.airframe_elevation_deg, -90, 90)
    az = ant.airframe_azimuth_deg
    if not (len(az) == len(ant.airframe_azimuth_low_db) == len(ant.airframe_azimuth_high_db)):
        raise ConfigError(f"{where}: [antenna] airframe_azimuth_deg, airframe_azimuth_low_db and "
                          "airframe_azimuth_high_db must have the same length")
    if any(b <= a for a, b in zip(az, az[1:])) or any(not 0 <= x < 360 for x in az):
        raise ConfigError(f"{where}: [antenna] airframe_azimuth_deg must increase within [0, 360)")
    bl = ant.airframe_blend_deg
    if len(bl) != 2 or not bl[0] < bl[1]:
        raise ConfigError(f"{where}: [antenna] airframe_blend_deg must be two increasing elevations")
    rx = prof.receiver
    if len(rx.overhead_elevation_deg) != len(rx.overhead_unlock):
        raise ConfigError(f"{where}: [receiver] overhead_unlock has {len(rx.overhead_unlock)} values but "
                          f"overhead_elevation_deg has {len(rx.overhead_elevation_deg)}")
    _check_increasing(where, "receiver", "overhead_elevation_deg", rx.overhead_elevation_deg, -90, 90)
    if any(not 0.0 <= v <= 1.0 for v in rx.overhead_unlock):
        raise ConfigError(f"{where}: [receiver] overhead_unlock values must be within [0, 1]")
    lk = prof.link
    if len(lk.excess_distance_m) != len(lk.excess_loss_db):
        raise ConfigError(f"{where}: [link] excess_loss_db has {len(lk.excess_loss_db)} values but "
                          f"excess_distance_m has {len(lk.excess_distance_m)}")
    nodes = lk.excess_distance_m
    if any(b <= a for a, b in zip(nodes, nodes[1:])) or any(x < 0 for x in nodes):
        raise ConfigError(f"{where}: [link] excess_distance_m must increase from >= 0")
    return prof


def list_profiles() -> list[str]:
    """Names of the shipped profiles (``channel/profiles/*.toml``), sorted."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def load_profile(name_or_path) -> Profile:
    """Load a shipped profile by name (``"free"``, ``"twin2023"``, ``"testbed"``) or a TOML path.

    Text ending in ``.toml`` or holding a ``/`` (or ``\\``) is a path. Other text is a shipped name,
    unless an existing file of that name is in the working folder: that file is read, and when the
    text names a shipped profile too (``./testbed`` beside the shipped ``testbed``) it is refused as
    ambiguous rather than silently reading one of the two.

    Raises
    ------
    ConfigError
        The name is unknown or ambiguous, the file is missing or not valid TOML, or a field is
        wrong (the message names the file and the field).
    """
    if isinstance(name_or_path, Profile):
        return name_or_path
    text = str(name_or_path)
    path = Path(text)
    if path.suffix != ".toml" and "/" not in text and "\\" not in text:
        shipped = PROFILE_DIR / f"{text}.toml"
        local = path.is_file()
        if local and shipped.is_file():
            raise ConfigError(f"profile {text!r} is ambiguous: it names the shipped profile and the file ./{text} "
                              f"in the working folder; write ./{text} for the file, or {shipped} for the "
                              "shipped profile (or rename the file)")
        if not local:
            path = shipped
            if not path.exists():
                raise ConfigError(f"unknown channel profile {text!r} (shipped: {', '.join(list_profiles())}; "
                                  "or give a path to a .toml file)")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read profile: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    prof = profile_from_dict(data, where=str(path))
    if prof.name == "custom" and "name" not in data.get("profile", {}):
        prof = dataclasses.replace(prof, name=path.stem)
    return prof


# TOML basic strings: backslash, quote and every control character escaped (a raw newline or
# tab in a description made `show`/`fit` write a file that does not load back)
_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string (quoted, escaped the TOML way)."""
    return '"' + "".join(_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04X}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
                         for c in text) + '"'


def _toml_key(key: str) -> str:
    """A TOML key: bare when it can be, else quoted (a [fit] key may be any string)."""
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _toml_value(v: Any, key: str = "value") -> str:
    """``v`` as a TOML value (``key`` names it in the error).

    Raises
    ------
    ConfigError
        ``v`` is a non-finite number or has no TOML form (a profile built without validation).
    """
    if isinstance(v, np.generic):  # numpy's repr (np.float64(...)) is not TOML
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, int):
        return str(int(v))
    if isinstance(v, float):
        if not math.isfinite(v):
            # writing "nan" turned a number into a string that reads back as something else
            raise ConfigError(f"{key} = {v!r}: not finite, has no TOML form")
        # repr of the Python float: the shortest text that reads back to the same value (rounding
        # would turn small rates off and change the digest; numpy's repr is not TOML)
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, f"{key}[{i}]") for i, x in enumerate(v)) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(str(k))} = {_toml_value(x, f'{key}.{k}')}" for k, x in v.items()) + " }"
    raise ConfigError(f"{key} = {_short(v)}: {type(v).__name__} has no TOML form")


def _toml_comment(line: str) -> str:
    """A header line as a TOML comment: control characters but tab are not allowed there."""
    return "".join(c if c == "\t" or (ord(c) >= 0x20 and ord(c) != 0x7F) else f"\\u{ord(c):04X}" for c in line)


def profile_to_toml(prof: Profile, header: str = "") -> str:
    """Serialise a profile to TOML text that :func:`load_profile` reads back to an equal profile.

    Parameters
    ----------
    prof : Profile
        The profile.
    header : str
        Comment lines put first (each prefixed with ``#``).

    Returns
    -------
    str
        The TOML text.

    Raises
    ------
    ConfigError
        A value has no TOML form (only a profile built without validation has one).
    """
    lines = [f"# {_toml_comment(line)}" if line else "#" for line in header.splitlines()]
    for sec, table in prof.to_dict().items():
        if lines:
            lines.append("")
        lines.append(f"[{sec}]")
        for key, value in table.items():
            lines.append(f"{_toml_key(key)} = {_toml_value(value, f'[{sec}] {key}')}")
    return "\n".join(lines) + "\n"
