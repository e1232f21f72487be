"""The strategy contract: what a search strategy is given, what it may do, what it must report.

A strategy is a class::

    class MyStrategy(Strategy):
        name = "mine"

        def __init__(self, field, rng, **options):
            super().__init__(field, rng, **options)

        async def run(self, drone, mission):
            await drone.takeoff(30)                      # starts the search clock
            while mission.t_s < 590:
                await drone.goto_coordinates(...)
                mission.report_estimate(lat, lon, radius90_m=25.0)

        def on_measurement(self, m):                     # every sounder period, ~30.5 Hz
            ...

The mission runner

1. builds it with the :class:`~search.field.Field`, a seeded ``numpy.random.Generator`` (the only
   randomness it may use) and the ``--option KEY=VALUE`` options;
2. calls :meth:`Strategy.run` once and drives the coroutine in **virtual time** (see
   :mod:`search.drone`): only ``await drone.<command>(...)``, ``await mission.sleep(s)`` and the
   strategy's own coroutines made of those may be awaited;
3. calls :meth:`Strategy.on_measurement` synchronously with every sounder measurement, in
   order (a :class:`MeasurementRecord`: search-clock time, power, quality, lock and the vehicle
   state at that moment), always before ``run`` is resumed at a later time. Measurements are
   delivered in batches between two resumptions of ``run`` (the path cannot change in between);
   during the call ``mission.t_s`` and the drone's properties read as of that measurement, so
   the batching is invisible. ``on_measurement`` may call ``mission.report_estimate`` but
   cannot command the drone (commands are awaited, in ``run``);
4. takes the latest estimate reported at or before the fast deadline (180 s on the search clock)
   and the final deadline (600 s, where the mission ends). A deadline with no estimate scores as
   missing. Score = horizontal error in metres from the true rover position.

The search clock starts at the take-off command (``mission.t_s`` and ``MeasurementRecord.t_s``
read 0.0 until then); a strategy must take off within ``MissionContext.max_pre_takeoff_s`` (30 s of
virtual time) or the mission ends with both estimates missing. If ``run`` raises,
the error is recorded, the vehicle holds, and the estimates reported so far still count. A
command the safety checker rejects raises :class:`~search.errors.SafetyViolation` from its
``await`` (catch it to carry on); it counts as a violation and flags the mission.

A strategy may expose its belief for the plots with :meth:`Strategy.posterior_map`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from .drone import Wait
from .errors import ConfigError
from .field import Field
from .geo import Coordinate

if TYPE_CHECKING:
    from .drone import Drone

__all__ = ["Estimate", "MeasurementRecord", "MissionContext", "PosteriorMap", "Strategy", "check_flight_limits",
           "FAST_DEADLINE_S", "FINAL_DEADLINE_S"]

FAST_DEADLINE_S = 180.0
FINAL_DEADLINE_S = 600.0


@dataclass(frozen=True, slots=True)
class MeasurementRecord:
    """One sounder measurement with the vehicle state when it was delivered.

    Attributes
    ----------
    t_s : float
        Search-clock time in seconds (0 at the take-off command and before it).
    period : int
        Sounder period index since the mission started (0, 1, ...).
    power_db, quality_db, snr_db : float
        The receiver's AERPAW-scale power, peak-to-floor quality and SNR (``nan`` if unknown).
    locked : bool
        Whether the receiver was locked on the sequence.
    east_m, north_m, up_m : float
        Vehicle position in the field's ENU frame (``up_m`` above home).
    roll_deg, pitch_deg, yaw_deg : float
        Vehicle attitude (yaw clockwise from north).
    ve_mps, vn_mps, vu_mps : float
        Vehicle velocity, east/north/up.
    field : Field
        The field (used for ``lat_deg``/``lon_deg``; computed on access).
    """

    t_s: float
    period: int
    power_db: float
    quality_db: float
    snr_db: float
    locked: bool
    east_m: float
    north_m: float
    up_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    ve_mps: float
    vn_mps: float
    vu_mps: float
    field: Field = dataclass_field(repr=False, compare=False)

    @property
    def alt_m(self) -> float:
        """Altitude above home (same as ``up_m``)."""
        return self.up_m

    @property
    def speed_mps(self) -> float:
        """Horizontal speed."""
        return math.hypot(self.ve_mps, self.vn_mps)

    @property
    def vz_mps(self) -> float:
        """Vertical speed, positive up."""
        return self.vu_mps

    @property
    def position(self) -> Coordinate:
        """The vehicle position as a :class:`Coordinate` (computed on access, a few microseconds)."""
        return self.field.to_coordinate(self.east_m, self.north_m, self.up_m)

    @property
    def lat_deg(self) -> float:
        return self.position.lat

    @property
    def lon_deg(self) -> float:
        return self.position.lon


@dataclass(frozen=True)
class Estimate:
    """A reported rover position estimate: when (search clock), where, and its 90 % radius."""

    t_s: float
    lat_deg: float
    lon_deg: float
    radius90_m: float

    def to_dict(self) -> dict:
        return {"t_s": round(float(self.t_s), 4), "lat": float(self.lat_deg), "lon": float(self.lon_deg),
                "radius90_m": float(self.radius90_m)}


@dataclass(frozen=True)
class PosteriorMap:
    """A strategy's map for the plots: ``values[i, j]`` at (``east_m[j]``, ``north_m[i]``).

    ``label`` names the quantity (e.g. ``"posterior"``, ``"GP mean power (dB)"``).
    """

    east_m: np.ndarray
    north_m: np.ndarray
    values: np.ndarray
    label: str = "posterior"

    def __post_init__(self) -> None:
        e, n, v = np.asarray(self.east_m), np.asarray(self.north_m), np.asarray(self.values)
        if e.ndim != 1 or n.ndim != 1 or v.shape != (n.size, e.size):
            raise ConfigError(f"PosteriorMap: values must have shape (len(north_m), len(east_m)) = "
                              f"({n.size}, {e.size}), got {v.shape}")


class MissionContext:
    """What a strategy knows of the mission besides its drone: the clock, the field, the deadlines.

    Created by the mission runner. ``clock`` returns search-clock seconds (0 before take-off),
    ``elapsed`` the virtual seconds since the mission started.
    """

    max_pre_takeoff_s: ClassVar[float] = 30.0

    def __init__(self, field: Field, clock: Callable[[], float], elapsed: Callable[[], float] | None = None, *,
                 fast_deadline_s: float = FAST_DEADLINE_S, final_deadline_s: float = FINAL_DEADLINE_S) -> None:
        self.field = field
        self._clock = clock
        self._elapsed = elapsed if elapsed is not None else clock
        self.fast_deadline_s = float(fast_deadline_s)
        self.final_deadline_s = float(final_deadline_s)
        self.estimates: list[Estimate] = []

    @property
    def t_s(self) -> float:
        """Search-clock seconds: 0 at the take-off command (and before it)."""
        return self._clock()

    @property
    def time_left_s(self) -> float:
        """Seconds until the final deadline."""
        return self.final_deadline_s - self._clock()

    async def sleep(self, seconds: float) -> None:
        """Let *seconds* of virtual time pass (the vehicle keeps executing its last command)."""
        s = float(seconds)
        if not math.isfinite(s) or s < 0:
            raise ConfigError(f"mission.sleep({seconds!r}): seconds must be finite and >= 0")
        end = self._elapsed() + s
        await Wait(lambda: self._elapsed() >= end - 1e-9, f"sleep {s} s")

    def report_estimate(self, lat_deg: float, lon_deg: float, radius90_m: float) -> None:
        """Report the rover estimate now (may be called any number of times; the latest counts).

        Parameters
        ----------
        lat_deg, lon_deg : float
            Estimated rover position (WGS84 degrees).
        radius90_m : float
            Radius in metres of the strategy's 90 % confidence circle (>= 0).
        """
        vals = (float(lat_deg), float(lon_deg), float(radius90_m))
        if not all(math.isfinite(x) for x in vals) or not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
            raise ConfigError(f"report_estimate({lat_deg!r}, {lon_deg!r}, {radius90_m!r}): need finite lat/lon degrees")
        if vals[2] < 0:
            raise ConfigError(f"report_estimate: radius90_m={radius90_m!r} must be >= 0")
        self.estimates.append(Estimate(self._clock(), *vals))

    def latest_estimate(self, at_t_s: float | None = None) -> Estimate | None:
        """The last estimate reported at or before *at_t_s* (default: now)."""
        limit = self._clock() if at_t_s is None else at_t_s
        for est in reversed(self.estimates):
            if est.t_s <= limit + 1e-9:
                return est
        return None



def check_flight_limits(name: str, field: Field, alt_m: float, speed_mps: float) -> None:
    """Refuse a strategy's altitude or speed option outside the field's rules (before anything flies)."""
    if not field.min_alt_m <= alt_m <= field.max_alt_m:
        raise ConfigError(f"{name} strategy: alt_m={alt_m} outside {field.min_alt_m:g}-{field.max_alt_m:g} m")
    if not 0 < speed_mps <= field.max_speed_mps:
        raise ConfigError(f"{name} strategy: speed_mps={speed_mps} outside (0, {field.max_speed_mps:g}]")


class Strategy:
    """Base class of search strategies (see the module docstring for the contract).

    Parameters
    ----------
    field : Field
        The search field (areas, home, limits).
    rng : numpy.random.Generator
        The strategy's only source of randomness (seeded by the mission).
    **options
        Strategy-specific settings (strings from the command line's ``--option KEY=VALUE``;
        subclasses convert and validate them, raising ``ConfigError`` on unknown keys).
    """

    name: ClassVar[str] = "base"

    def __init__(self, field: Field, rng: np.random.Generator, **options) -> None:
        self.field = field
        self.rng = rng
        self.options = dict(options)

    async def run(self, drone: Drone, mission: MissionContext) -> None:
        """Fly the search; report estimates with ``mission.report_estimate``. Must be overridden."""
        raise NotImplementedError(f"{type(self).__name__}.run")

    def on_measurement(self, m: MeasurementRecord) -> None:
        """Receive one sounder measurement (~30.5 Hz). Default: ignore."""

    def posterior_map(self) -> PosteriorMap | None:
        """The strategy's current map/posterior for the plots, or ``None`` (the default)."""
        return None
