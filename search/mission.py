"""One AFAR search mission in virtual time: the runner, the rules and clock, scoring, the record.

:func:`run_mission` builds the field, the rover-to-UAV ``channel.Link`` (seeded), the signal chain
(:mod:`search.chain`), the emulated vehicle (:mod:`search.vehicle`) behind the safety checker
(:mod:`search.safety`) and the strategy (:mod:`search.registry`), then steps everything one
sounder period (65520 samples at 2 MS/s = 32.76 ms) at a time:

1. the vehicle flies one period; the safety checker watches it;
2. the chain turns the period's poses into measurements; each goes to ``strategy.on_measurement``;
3. the strategy's ``run`` coroutine is resumed while the condition it awaits holds;
4. at the fast deadline (180 s on the search clock, which starts at the take-off command) and the
   final one (600 s, where the mission ends) the latest estimate reported by then is scored:
   horizontal error in metres from the true rover position; no estimate -> missing.

Lockstep (default) runs as fast as the CPU allows and is deterministic: the same
:class:`MissionConfig` (seed included) gives the same record, bit for bit. ``realtime=True``
paces each period at the wall clock instead.

Seeds: ``numpy.random.SeedSequence(seed).spawn(3)`` gives the link's, the strategy's and a spare
generator, so changing a strategy's draws does not change the channel's realisation.
"""

from __future__ import annotations

import inspect
import math
import time
from pathlib import Path
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from channel.geometry import Pose
from sounder import SounderConfig

from .chain import FIDELITIES, FRONT_ENDS, make_chain
from .drone import Drone, VehicleView, _check_awaited
from .errors import ConfigError, InputError, SearchError, StrategyError, VirtualTimeError
from .field import Field
from .geo import Coordinate
from .registry import default_strategy, load_strategy
from .safety import SafetyChecker
from .strategy import FAST_DEADLINE_S, FINAL_DEADLINE_S, Estimate, MeasurementRecord, MissionContext, Strategy
from .vehicle import Vehicle, VehicleLimits

__all__ = ["MissionConfig", "MissionResult", "TrajectoryLog", "channel_link", "run_mission", "resolve_rover", "score_estimate",
           "ROVER_ANTENNA_HEIGHT_M"]

ROVER_ANTENNA_HEIGHT_M = 1.5
_MAX_IMMEDIATE_RESUMES = 10_000   # per period: more means the strategy is not advancing time
_MAX_BATCH = 256                  # periods flown between two looks at the strategy (8.4 s)


@dataclass(frozen=True)
class MissionConfig:
    """Everything that defines a mission (and, with the seed, its outcome).

    Attributes
    ----------
    strategy : str or None
        Registered name or ``module:Class``; ``None`` -> :func:`~search.registry.default_strategy`.
    rover : str
        ``spot1``/``spot2``/``spot3`` (the field's spots) or ``"LAT,LON"`` inside the rover area.
    profile : str
        Channel profile name (``free``, ``twin2023``, ``testbed``) or a TOML path.
    seed : int
        Seeds the link, the strategy and the chain (>= 0).
    fidelity : {"iq", "measurement"}
        The signal chain (see :mod:`search.chain`).
    realtime : bool
        Pace at the wall clock instead of lockstep.
    field_path : str or None
        A GeoJSON field; ``None`` -> the shipped AFAR 2023 field.
    options : dict
        Strategy options (passed as ``**options``).
    receiver_mode : {"fast", "aerpaw"}
        The IQ chain's receiver.
    front_end : {"adc", "float", "none"}
        The IQ chain's UAV radio front end (see :mod:`search.chain`).
    fast_deadline_s, final_deadline_s : float
        The AFAR deadlines (180 s, 600 s).
    """

    strategy: str | None = None
    rover: str = "spot2"
    profile: str = "testbed"
    seed: int = 0
    fidelity: str = "iq"
    realtime: bool = False
    field_path: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    receiver_mode: str = "fast"
    front_end: str = "adc"
    fast_deadline_s: float = FAST_DEADLINE_S
    final_deadline_s: float = FINAL_DEADLINE_S
    processes: bool = False
    transport: str = "ipc"
    log_dir: str | None = None

    def validate(self) -> None:
        """Refuse out-of-range settings before anything starts (raises ConfigError)."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**63:
            # the channel emulator's bound: with --processes 1e23 had failed only inside its node
            raise ConfigError(f"seed={self.seed!r}: must be an integer in 0 .. 2**63 - 1")
        if self.fidelity not in FIDELITIES:
            raise ConfigError(f"fidelity={self.fidelity!r}: choose one of {', '.join(FIDELITIES)}")
        if self.receiver_mode not in ("fast", "aerpaw"):
            raise ConfigError(f"receiver_mode={self.receiver_mode!r}: choose 'fast' or 'aerpaw'")
        if self.front_end not in FRONT_ENDS:
            raise ConfigError(f"front_end={self.front_end!r}: choose one of {', '.join(FRONT_ENDS)}")
        if not (0 < self.fast_deadline_s <= self.final_deadline_s) or not math.isfinite(self.final_deadline_s):
            raise ConfigError(f"deadlines: need 0 < fast ({self.fast_deadline_s}) <= final ({self.final_deadline_s})")
        if self.processes and self.fidelity != "iq":
            raise ConfigError("processes=True runs the IQ chain as processes: it needs fidelity='iq'")
        if self.transport not in ("ipc", "tcp"):
            raise ConfigError(f"transport={self.transport!r}: choose 'ipc' or 'tcp'")


@dataclass
class TrajectoryLog:
    """One row per sounder measurement: mission time, vehicle state, the measurement."""

    t_s: list[float] = field(default_factory=list)          # elapsed virtual time since mission start
    search_t_s: list[float] = field(default_factory=list)   # search clock
    rows: list[tuple] = field(default_factory=list)         # (e, n, u, roll, pitch, yaw, ve, vn, vu, power, quality, locked)

    COLUMNS = ("east_m", "north_m", "up_m", "roll_deg", "pitch_deg", "yaw_deg", "ve_mps", "vn_mps", "vu_mps",
               "power_db", "quality_db", "locked")

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as named numpy arrays (plus ``t_s`` and ``search_t_s``)."""
        data = np.array(self.rows, dtype=np.float64).reshape(-1, len(self.COLUMNS))
        out = {name: data[:, i] for i, name in enumerate(self.COLUMNS)}
        out["locked"] = out["locked"].astype(bool)
        out["t_s"] = np.asarray(self.t_s, dtype=np.float64)
        out["search_t_s"] = np.asarray(self.search_t_s, dtype=np.float64)
        return out


@dataclass
class MissionResult:
    """What a mission leaves: the JSON-ready record, the log, the strategy, the field and timings.

    ``record`` is deterministic for a given config; ``timing_s`` (wall-clock seconds per stage) is not.
    """

    record: dict
    log: TrajectoryLog
    strategy: Strategy | None
    field: Field
    rover: Coordinate
    estimates: list[Estimate]
    timing_s: dict[str, float]


def resolve_rover(field_: Field, rover: str) -> tuple[Coordinate, str]:
    """The rover position for ``spotN`` or ``"LAT,LON"``; it must lie in the rover area.

    Returns the coordinate and a label (the spot's normalised name, ``spot2`` for ``2`` or
    ``Spot_2``, or ``"custom"``).
    """
    text = str(rover).strip()
    if "," in text:
        parts = text.split(",")
        try:
            lat, lon = (float(p) for p in parts)
        except ValueError as exc:
            raise ConfigError(f"rover={rover!r}: expected spot1|spot2|spot3 or LAT,LON in degrees") from exc
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise ConfigError(f"rover={rover!r}: latitude/longitude out of range")
        coord, label = Coordinate(lat, lon, 0.0), "custom"
    else:
        try:
            label = field_.spot_key(text)   # the field's key: "spot2" for "2", "Spot_2" or "spot2"
            coord = field_.spots[label]
        except InputError as exc:
            raise ConfigError(f"rover={rover!r}: {exc}") from exc
    e, n, _ = field_.coordinate_to_enu(coord)
    if not field_.in_rover_area(e, n):
        raise ConfigError(f"rover={rover!r} at ({coord.lat:.6f}, {coord.lon:.6f}) lies outside the rover area "
                          f"of field {field_.name}")
    return coord, label


def score_estimate(field_: Field, rover: Coordinate, est: Estimate | None) -> dict:
    """The deadline entry of the record: the estimate and its horizontal error (or missing)."""
    if est is None:
        return {"missing": True, "lat": None, "lon": None, "radius90_m": None, "t_s": None, "error_m": None}
    re_, rn, _ = field_.coordinate_to_enu(rover)
    ee, en, _ = field_.to_enu(est.lat_deg, est.lon_deg, 0.0)
    return {"missing": False, **est.to_dict(), "error_m": round(math.hypot(ee - re_, en - rn), 4)}


class _Clock:
    """The mission's two clocks: elapsed virtual time, and the search clock from the take-off command."""

    __slots__ = ("elapsed_s", "takeoff_at_s")

    def __init__(self) -> None:
        self.elapsed_s = 0.0
        self.takeoff_at_s: float | None = None

    def search(self) -> float:
        return 0.0 if self.takeoff_at_s is None else max(0.0, self.elapsed_s - self.takeoff_at_s)

    def elapsed(self) -> float:
        return self.elapsed_s

    def start_search(self) -> None:
        if self.takeoff_at_s is None:
            self.takeoff_at_s = self.elapsed_s


class _StrategyDriver:
    """Drives a strategy's ``run`` coroutine in virtual time and keeps its failure, if any.

    ``advance()`` resumes the coroutine while the :class:`~search.drone.Wait` it awaits is ready;
    a failure (an exception from the strategy, a foreign awaitable, a loop that never lets time
    pass) is recorded in ``error``, stops the strategy (``alive`` false) and brakes a vehicle
    left in velocity mode; the mission goes on.
    """

    def __init__(self, coro, vehicle: Vehicle, raise_errors: bool) -> None:
        self.coro = coro
        self.vehicle = vehicle
        self.raise_errors = raise_errors
        self.waiting = None
        self.alive = True
        self.error: str | None = None

    def fail(self, exc: BaseException) -> None:
        if self.raise_errors:
            raise exc
        self.error = f"{type(exc).__name__}: {exc}"
        self.alive = False
        self.close()
        if self.vehicle.airborne and self.vehicle.mode == "velocity":
            self.vehicle.hold()

    def close(self) -> None:
        if self.coro is not None:
            self.coro.close()
        self.coro, self.waiting = None, None

    def advance(self) -> None:
        resumes = 0
        while self.coro is not None and (self.waiting is None or self.waiting.ready()):
            resumes += 1
            if resumes > _MAX_IMMEDIATE_RESUMES:
                self.fail(VirtualTimeError(f"strategy resumed {resumes} times without virtual time passing"))
                return
            try:
                self.waiting = _check_awaited(self.coro.send(None))
            except StopIteration:
                self.coro, self.waiting = None, None
            except RuntimeError as exc:
                if "event loop" in str(exc):   # asyncio.sleep & co. look for a running loop
                    self.fail(VirtualTimeError(f"a strategy awaited an asyncio object ({exc}): only the drone's "
                                               "and mission's awaitables run in virtual time"))
                else:
                    self.fail(exc)
            except Exception as exc:  # the strategy's own failure: recorded, the mission goes on
                self.fail(exc)


def channel_link(profile_name: str, rover_pose: Pose, rng: np.random.Generator, sounder: SounderConfig):
    """The real rover-to-UAV link: ``channel.Link(load_profile(profile_name), rover_pose, rng)``.

    Returns the link and the receiver gain (dB) the profile asks for (``None``: the receiver's default).
    """
    from channel import Link, load_profile

    try:
        profile = load_profile(profile_name)
    except Exception as exc:  # channel's errors name the profile; re-raise as ours
        raise ConfigError(f"profile={profile_name!r}: {exc}") from exc
    receiver = getattr(profile, "receiver", None)
    gain = getattr(receiver, "gain_rx_db", None)
    return Link(profile, rover_pose, rng, sounder=sounder), (None if gain is None else float(gain))


def run_mission(config: MissionConfig, *, progress: Callable[[float, float], None] | None = None,
                strategy_cls: type[Strategy] | None = None, raise_strategy_errors: bool = False,
                link_factory: Callable[..., tuple[Any, float | None]] = channel_link) -> MissionResult:
    """Fly one mission (see the module docstring) and return its :class:`MissionResult`.

    Parameters
    ----------
    config : MissionConfig
        What to fly; validated first (nothing starts on a bad value).
    progress : callable, optional
        Called as ``progress(search_t_s, final_deadline_s)`` about once per virtual second.
    strategy_cls : type, optional
        Use this class instead of looking ``config.strategy`` up.
    raise_strategy_errors : bool
        Re-raise an exception from the strategy instead of recording it (for tests).
    link_factory : callable
        ``(profile_name, rover_pose, rng, sounder) -> (link, gain_rx_db)``; default
        :func:`channel_link` (the real ``channel.Link``).
    """
    wall0 = time.perf_counter()
    config.validate()
    field_ = Field.load(config.field_path)
    rover, rover_label = resolve_rover(field_, config.rover)
    strategy_name = config.strategy or default_strategy()
    cls = strategy_cls or load_strategy(strategy_name)
    ss_link, ss_strategy, _ss_spare = np.random.SeedSequence(int(config.seed)).spawn(3)
    sounder = SounderConfig()
    re_, rn, _ = field_.coordinate_to_enu(rover)
    rover_pose = Pose(0.0, re_, rn, ROVER_ANTENNA_HEIGHT_M)
    link, gain_rx_db = link_factory(config.profile, rover_pose, np.random.default_rng(ss_link), sounder)
    chain_kwargs: dict[str, Any] = {}
    if config.fidelity == "iq":
        chain_kwargs["receiver_mode"] = config.receiver_mode
        chain_kwargs["front_end"] = config.front_end
        if gain_rx_db is not None:
            chain_kwargs["gain_rx_db"] = gain_rx_db
    clock = _Clock()
    vehicle = Vehicle(VehicleLimits())
    if config.processes:
        from .process_chain import ProcessChain

        chain = ProcessChain(profile=config.profile, seed=int(config.seed), rover_pose=rover_pose,
                             uav_pose=vehicle.pose(), sounder=sounder, receiver_mode=config.receiver_mode,
                             gain_rx_db=30.0 if gain_rx_db is None else gain_rx_db, transport=config.transport,
                             seconds=MissionContext.max_pre_takeoff_s + config.final_deadline_s + 1.0,
                             log_dir=None if config.log_dir is None else Path(config.log_dir))
        vehicle = chain.vehicle   # the vehicle emulator runs in its own process
    else:
        chain = make_chain(config.fidelity, link, sounder, **chain_kwargs)
    # the rules forbid strategies the 2023 hiding spots: everything a strategy can reach (its
    # constructor, the drone, the mission context, each MeasurementRecord) gets a field without them
    strategy_field = replace(field_, spots={})
    try:   # the chain may hold processes (--processes): close it however the mission ends
        safety = SafetyChecker(field_)
        drone = Drone(strategy_field, vehicle, safety, clock.search, on_takeoff=clock.start_search,
                      elapsed=clock.elapsed)
        mission = MissionContext(strategy_field, clock.search, clock.elapsed, fast_deadline_s=config.fast_deadline_s,
                                 final_deadline_s=config.final_deadline_s)
        try:
            strategy = cls(strategy_field, np.random.default_rng(ss_strategy), **dict(config.options))
        except SearchError:
            raise
        except TypeError as exc:
            raise ConfigError(f"strategy {strategy_name!r}: bad options {config.options!r} ({exc})") from exc
        except Exception as exc:  # a strategy's constructor may fail in any way: name it
            raise StrategyError(f"strategy {strategy_name!r}: construction failed "
                                f"({type(exc).__name__}: {exc})") from exc

        dt = sounder.period_s
        log = TrajectoryLog()
        timing = {"vehicle": 0.0, "strategy": 0.0}
        coro = strategy.run(drone, mission)
        if not inspect.iscoroutine(coro):
            raise StrategyError(f"strategy {strategy_name!r}: run() must be an 'async def' coroutine function")
        driver = _StrategyDriver(coro, vehicle, raise_strategy_errors)
        ended_reason = "final deadline"

        t_strategy = time.perf_counter()
        driver.advance()
        timing["strategy"] += time.perf_counter() - t_strategy
        pose_prev = vehicle.pose()
        recent: dict[int, Pose] = {}        # period -> pose at its end (the IQ receiver may lag a period)
        period = 0
        wall_start = time.perf_counter()
        next_progress = 0.0
        perf = time.perf_counter
        max_batch = 1 if config.realtime else _MAX_BATCH
        finished = False
        while not finished:
            # 1. fly until what the strategy awaits is ready (the path cannot change before that)
            t0 = perf()
            batch: list[tuple[int, Pose, Pose]] = []
            while len(batch) < max_batch:
                vehicle.step(dt)
                period += 1
                clock.elapsed_s = period * dt
                safety.monitor(vehicle, clock.search(), climbing=drone.climbing)
                pose = vehicle.pose()
                batch.append((period - 1, pose_prev, pose))
                recent[period - 1] = pose
                pose_prev = pose
                if clock.takeoff_at_s is None:
                    if clock.elapsed_s >= MissionContext.max_pre_takeoff_s - 1e-9:
                        ended_reason, finished = "no take-off", True
                        break
                elif clock.search() >= config.final_deadline_s - 1e-9:
                    finished = True
                    break
                if driver.waiting is not None and driver.waiting.ready():
                    break
            t1 = perf()
            timing["vehicle"] += t1 - t0
            # 2. the signal chain over the batch
            measurements = chain.process(batch)
            t2 = perf()
            # 3. deliver each measurement with the clock and the drone's state as they were then
            batch_end_s = clock.elapsed_s
            for m in measurements:
                pose = recent.get(m.period)
                if pose is None:   # a receiver reporting an unknown period: keep the latest state
                    pose = pose_prev
                clock.elapsed_s = (m.period + 1) * dt
                search_t = clock.search()
                log.t_s.append(clock.elapsed_s)
                log.search_t_s.append(search_t)
                log.rows.append((pose.east_m, pose.north_m, pose.up_m, pose.roll_deg, pose.pitch_deg, pose.yaw_deg,
                                 pose.ve_mps, pose.vn_mps, pose.vu_mps, m.power_db, m.quality_db, m.locked))
                if driver.alive:
                    drone._view = VehicleView(pose)
                    try:
                        strategy.on_measurement(MeasurementRecord(
                            search_t, m.period, m.power_db, m.quality_db, m.snr_db, m.locked, pose.east_m, pose.north_m,
                            pose.up_m, pose.roll_deg, pose.pitch_deg, pose.yaw_deg, pose.ve_mps, pose.vn_mps,
                            pose.vu_mps, strategy_field))
                    except Exception as exc:  # recorded like a failure of run()
                        driver.fail(exc)
            drone._view = None
            clock.elapsed_s = batch_end_s
            for key in [k for k in recent if k < period - 64]:
                del recent[key]
            # 4. resume the strategy
            if not finished:
                driver.advance()
            timing["strategy"] += perf() - t2
            if progress is not None and clock.search() >= next_progress:
                progress(clock.search(), config.final_deadline_s)
                next_progress = math.floor(clock.search()) + 1.0
            if config.realtime:
                ahead = wall_start + clock.elapsed_s - perf()
                if ahead > 0:
                    time.sleep(ahead)
        driver.close()
        fast = score_estimate(field_, rover, mission.latest_estimate(config.fast_deadline_s)
                              if clock.takeoff_at_s is not None else None)
        final = score_estimate(field_, rover, mission.latest_estimate(config.final_deadline_s)
                               if clock.takeoff_at_s is not None else None)
        if progress is not None:
            progress(clock.search(), config.final_deadline_s)

        arrays_locked = sum(1 for r in log.rows if r[11])
        record = {
            "strategy": (strategy_name if strategy_cls is None
                         else (config.strategy or getattr(cls, "name", cls.__name__))),
            "strategy_class": f"{cls.__module__}:{cls.__qualname__}",
            "options": {str(k): v for k, v in config.options.items()},
            "profile": config.profile,
            "seed": int(config.seed),
            "fidelity": config.fidelity,
            "receiver_mode": config.receiver_mode if config.fidelity == "iq" else None,
            "front_end": config.front_end if config.fidelity == "iq" else None,
            "realtime": bool(config.realtime),
            "field": field_.name,
            "home": {"lat": field_.home.lat, "lon": field_.home.lon},
            "rover": {"lat": rover.lat, "lon": rover.lon, "spot": rover_label,
                      "in_uav_area": field_.in_uav_area(re_, rn)},
            "fast": fast,
            "final": final,
            "deadlines_s": {"fast": float(config.fast_deadline_s), "final": float(config.final_deadline_s)},
            "violations": safety.count,
            "violation_log": [v.to_dict() for v in safety.violations],
            "flagged": safety.count > 0,
            "measurements": len(log.rows),
            "locked_fraction": round(arrays_locked / len(log.rows), 6) if log.rows else 0.0,
            "path_m": round(vehicle.path_m, 3),
            "takeoff_at_s": None if clock.takeoff_at_s is None else round(clock.takeoff_at_s, 6),
            "duration_s": round(clock.elapsed_s, 6),
            "search_time_s": round(clock.search(), 6),
            "ended": ended_reason,
            "sounder_period_s": dt,
            "periods": period,
            "estimates": [e.to_dict() for e in mission.estimates],
            "strategy_error": driver.error,
            "processes": bool(config.processes),
            "lost_samples": int(getattr(chain, "lost_samples", 0)),
            # malformed receiver messages of a --processes chain, counted and skipped
            "bad_messages": int(getattr(chain, "bad_messages", 0)),
        }
        timing.update({f"chain_{k}": v for k, v in chain.timing_s.items()})
        timing["total"] = time.perf_counter() - wall0
        timing["realtime_factor"] = clock.elapsed_s / max(timing["total"], 1e-9)
        return MissionResult(record=record, log=log, strategy=strategy, field=field_, rover=rover,
                             estimates=list(mission.estimates), timing_s=timing)
    finally:
        close = getattr(chain, "close", None)
        if close is not None:
            close()
