"""The strategy's drone: an aerpawlib-shaped async API over the emulated vehicle, in virtual time.

Strategies command the UAV exactly as an AERPAW experiment does::

    await drone.takeoff(30)
    await drone.set_heading(270)
    await drone.goto_coordinates(drone.position + VectorNED(0, -40), tolerance=2)
    await drone.set_velocity(VectorNED(3, 0, 0), duration=5)
    lat, lon, alt = drone.position.lat, drone.position.lon, drone.position.alt

but nothing runs on an asyncio event loop: the mission loop drives the strategy's coroutine step
by step (one step per sounder period, 32.76 ms), resuming it when the awaited condition holds
(arrived, heading reached, time elapsed). So a mission is deterministic and runs much faster
than real time. Only the awaitables of :class:`Drone` and :class:`~search.strategy.MissionContext`
may be awaited (plus the strategy's own ``async def`` helpers built from them); awaiting an
asyncio object raises :class:`~search.errors.VirtualTimeError`. There is one task: commands are
awaited one after the other (no ``asyncio.gather``).

Every command passes the :class:`~search.safety.SafetyChecker` first; a rejected command is not
executed and raises :class:`~search.errors.SafetyViolation` from the ``await`` (and counts).
Use :meth:`Drone.can_goto` to ask first without counting. Non-finite arguments (NaN, infinity)
are rejected the same way; a ``takeoff`` ``min_alt_tolerance`` outside (0, 1] raises
:class:`~search.errors.ConfigError` instead (a malformed argument, not a flight command).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError, SafetyViolation
from .field import Field
from .geo import Coordinate, VectorNED
from .safety import ALT_TOLERANCE_M, SafetyChecker
from .vehicle import Vehicle

__all__ = ["Attitude", "Wait", "Drone", "VehicleView", "HEADING_TOLERANCE_DEG", "CLIMB_DRIFT_M"]

HEADING_TOLERANCE_DEG = 2.0
# the take-off climb is exempt from the altitude floor only as a vertical climb: once the vehicle
# is farther than this (horizontally) from where it took off, still below the floor, the floor holds
CLIMB_DRIFT_M = 1.0


@dataclass(frozen=True)
class Attitude:
    """Vehicle attitude. Degrees in ``*_deg``; aerpawlib/dronekit-style radians in ``roll``, ``pitch``, ``yaw``.

    Roll positive right wing down, pitch positive nose up, yaw clockwise from north.
    """

    roll_deg: float
    pitch_deg: float
    yaw_deg: float

    @property
    def roll(self) -> float:
        return math.radians(self.roll_deg)

    @property
    def pitch(self) -> float:
        return math.radians(self.pitch_deg)

    @property
    def yaw(self) -> float:
        return math.radians(self.yaw_deg)


class VehicleView:
    """A frozen copy of the vehicle state the drone's properties read (see ``Drone._state``)."""

    __slots__ = ("e", "n", "u", "yaw_deg", "roll_deg", "pitch_deg", "ve", "vn", "vu")

    def __init__(self, pose) -> None:
        self.e, self.n, self.u = pose.east_m, pose.north_m, pose.up_m
        self.roll_deg, self.pitch_deg, self.yaw_deg = pose.roll_deg, pose.pitch_deg, pose.yaw_deg
        self.ve, self.vn, self.vu = pose.ve_mps, pose.vn_mps, pose.vu_mps


class Wait:
    """A virtual-time awaitable: the coroutine is resumed once ``ready()`` is true.

    The mission loop receives the object the coroutine yields, checks ``ready()`` after every
    sounder period and resumes the coroutine with ``send(None)`` when it holds. Strategies never
    build these themselves; they come from the drone's commands and ``mission.sleep``.
    """

    __slots__ = ("ready", "label")

    def __init__(self, ready: Callable[[], bool], label: str) -> None:
        self.ready = ready
        self.label = label

    def __await__(self) -> Generator[Wait, None, None]:
        yield self

    def __repr__(self) -> str:
        return f"Wait({self.label})"


class Drone:
    """The UAV as a strategy sees it (aerpawlib ``Drone`` names; see the module docstring).

    Created by the mission runner, not by strategies. ``clock`` returns the current search-clock
    time in seconds (0 until the take-off command), ``elapsed`` the virtual seconds since the
    mission started; ``on_takeoff`` is called when a take-off command is accepted.
    """

    def __init__(self, field: Field, vehicle: Vehicle, safety: SafetyChecker, clock: Callable[[], float],
                 on_takeoff: Callable[[], None] | None = None, elapsed: Callable[[], float] | None = None) -> None:
        self._field = field
        self._vehicle = vehicle
        self._safety = safety
        self._clock = clock
        self._elapsed = elapsed if elapsed is not None else clock
        self._on_takeoff = on_takeoff
        self._climb_end_m: float | None = None   # altitude that ends the take-off climb (None: not climbing)
        self._climb_origin: tuple[float, float] = (0.0, 0.0)   # (east, north) where the take-off climb began
        self._view = None   # set by the mission loop while it delivers a measurement (see _state)
        self.home_coords: Coordinate = field.home

    def _state(self):
        """The vehicle, or the vehicle as it was at the measurement being delivered.

        The mission delivers measurements in batches between resumptions of ``run``; while it
        calls ``on_measurement`` the drone's properties read the state at that measurement.
        """
        return self._view if self._view is not None else self._vehicle

    # ---- state (aerpawlib names) ----------------------------------------------------------
    @property
    def position(self) -> Coordinate:
        """Current position (WGS84, ``alt`` above home)."""
        v = self._state()
        return self._field.to_coordinate(v.e, v.n, v.u)

    @property
    def enu(self) -> tuple[float, float, float]:
        """Current east, north, up metres in the field's frame (cheaper than ``position``)."""
        v = self._state()
        return v.e, v.n, v.u

    @property
    def heading(self) -> float:
        """Yaw in degrees clockwise from north, in [0, 360)."""
        return self._state().yaw_deg

    @property
    def attitude(self) -> Attitude:
        """Roll, pitch, yaw (see :class:`Attitude`)."""
        v = self._state()
        return Attitude(v.roll_deg, v.pitch_deg, v.yaw_deg)

    @property
    def velocity(self) -> VectorNED:
        """Velocity in m/s (NED: ``down`` positive when descending)."""
        v = self._state()
        return VectorNED(v.vn, v.ve, -v.vu)

    @property
    def armed(self) -> bool:
        return self._vehicle.airborne

    @property
    def connected(self) -> bool:
        return True

    @property
    def groundspeed(self) -> float:
        """The cruise speed used by ``goto_coordinates`` (m/s)."""
        return self._vehicle.speed_mps

    def can_goto(self, coordinates: Coordinate) -> bool:
        """Whether the safety checker would accept ``goto_coordinates(coordinates)`` now (not counted)."""
        return self.goto_problem(coordinates) is None

    def goto_problem(self, coordinates: Coordinate) -> str | None:
        """Why ``goto_coordinates(coordinates)`` would be rejected now, or ``None`` (not counted)."""
        v = self._vehicle
        target = self._field.coordinate_to_enu(coordinates)
        return self._safety.goto_problem((v.e, v.n, v.u), target, v.speed_mps, alt_m=float(coordinates.alt))

    # ---- commands -------------------------------------------------------------------------
    def _reject(self, command: str, reason: str) -> None:
        self._safety.reject(self._clock(), command, reason)
        raise SafetyViolation(f"{command} rejected by the safety checker: {reason}")

    def _climb_end(self, target_u: float, threshold: float | None = None) -> float:
        """The altitude at which a climb to *target_u* stops being exempt from the floor.

        The first of: within the monitor's altitude margin of the target (at least the command
        round-off :data:`~search.safety.ALT_TOLERANCE_M`: the vehicle closes the last centimetres
        exponentially and never quite arrives), or ``max(threshold, floor)``.
        """
        margin = max(self._safety.alt_tolerance_m, ALT_TOLERANCE_M)
        floor = self._field.min_alt_m if threshold is None else max(threshold, self._field.min_alt_m)
        return min(target_u - margin, floor)

    @property
    def climbing(self) -> bool:
        """True during the take-off climb (the altitude floor is not yet enforced).

        The climb ends when the vehicle reaches the band floor (or the take-off threshold, if
        higher), or comes within the monitor's margin of its target altitude, not merely when
        ``takeoff`` returns: ``takeoff(20)`` returns at 19 m, below the 20 m floor. A goto issued
        below the floor to a legal altitude continues the climb; any other command ends it. The
        exemption covers the vertical climb only: it also ends once the vehicle, still below the
        floor, is more than :data:`CLIMB_DRIFT_M` horizontally from where it took off (horizontal
        travel below the floor is a violation).
        """
        if self._climb_end_m is not None:
            v = self._vehicle
            if v.u >= self._climb_end_m or math.hypot(v.e - self._climb_origin[0],
                                                       v.n - self._climb_origin[1]) > CLIMB_DRIFT_M:
                self._climb_end_m = None
        return self._climb_end_m is not None

    async def takeoff(self, target_alt: float, min_alt_tolerance: float = 0.95) -> None:
        """Arm, start the search clock and climb vertically from home to *target_alt* metres.

        Returns once the altitude reaches ``min_alt_tolerance * target_alt`` (aerpawlib's rule;
        at most 0.05 m short of the target, as ``goto_coordinates``: the vehicle closes the last
        centimetres exponentially, so ``min_alt_tolerance=1`` would never return); the floor
        stays exempt until the climb ends (see :attr:`climbing`).

        Raises
        ------
        search.errors.ConfigError
            *min_alt_tolerance* is not a number in (0, 1] (nothing is commanded, nothing counted).
        search.errors.SafetyViolation
            The safety checker refuses the take-off (counted).
        """
        v = self._vehicle
        try:
            tol = float(min_alt_tolerance)
        except (TypeError, ValueError):
            tol = math.nan
        if not 0.0 < tol <= 1.0:   # NaN fails too
            raise ConfigError(f"takeoff: min_alt_tolerance={min_alt_tolerance!r}: must be a fraction in (0, 1] "
                              "of the target altitude")
        target = float(target_alt)
        problem = self._safety.takeoff_problem(target, v.airborne)
        if problem:
            self._reject("takeoff", problem)
        if self._on_takeoff is not None:
            self._on_takeoff()
        v.takeoff(target)
        self._climb_origin = (v.e, v.n)
        threshold = min(tol * target, target - 0.05)
        self._climb_end_m = self._climb_end(target, threshold)
        await Wait(lambda: v.u >= threshold, f"takeoff to {target_alt} m")

    async def goto_coordinates(self, coordinates: Coordinate, tolerance: float = 2.0,
                               target_heading: float | None = None) -> None:
        """Fly straight to *coordinates* (its ``alt`` included) at the current ground speed.

        Faces the direction of travel unless *target_heading* (degrees) is given. Returns when
        the 3-D distance to the target is at most *tolerance* metres (at least 0.05 m: the
        vehicle closes the last centimetres exponentially).
        """
        v = self._vehicle
        if not v.airborne:
            self._reject("goto_coordinates", "not airborne (take off first)")
        target = self._field.coordinate_to_enu(coordinates)
        problem = self._safety.goto_problem((v.e, v.n, v.u), target, v.speed_mps, alt_m=float(coordinates.alt))
        if problem is None and target_heading is not None:
            problem = self._safety.heading_problem(float(target_heading))
        if problem is None and not math.isfinite(float(tolerance)):
            problem = f"tolerance {tolerance!r} m is not finite"   # the wait would never end
        if problem:
            self._reject("goto_coordinates", problem)
        if self.climbing and v.u < self._field.min_alt_m and target[2] > v.u:
            # still below the floor, now heading up to a legal altitude: the climb goes on
            self._climb_end_m = min(self._climb_end_m, self._climb_end(target[2]))
        else:
            self._climb_end_m = None
        v.goto(*target, yaw_deg=target_heading)
        tol = max(float(tolerance), 0.05)
        await Wait(lambda: v.distance_to_target_m() <= tol, f"goto within {tol} m")

    async def set_heading(self, heading: float, blocking: bool = True) -> None:
        """Turn to *heading* degrees (clockwise from north); wait for it unless ``blocking=False``."""
        v = self._vehicle
        if not v.airborne:
            self._reject("set_heading", "not airborne (take off first)")
        problem = self._safety.heading_problem(float(heading))
        if problem:
            self._reject("set_heading", problem)
        target = float(heading) % 360.0
        v.set_heading(target)
        if blocking:
            await Wait(lambda: abs((v.yaw_deg - target + 180.0) % 360.0 - 180.0) <= HEADING_TOLERANCE_DEG,
                       f"heading {target:.0f}")

    async def set_velocity(self, velocity_vector: VectorNED, global_relative: bool = True,
                           duration: float | None = None) -> None:
        """Hold a velocity (m/s, NED). ``global_relative=False`` reads it in the body frame
        (north = forward, east = right). With *duration*, wait that long and then brake and hold;
        without, return at once and keep the velocity until the next command.
        """
        v = self._vehicle
        if not v.airborne:
            self._reject("set_velocity", "not airborne (take off first)")
        vec = velocity_vector
        if not global_relative:
            vec = vec.rotate_by_angle(-v.yaw_deg)
        enu = (float(vec.east), float(vec.north), -float(vec.down))
        problem = self._safety.velocity_problem((v.e, v.n, v.u), enu, None if duration is None else float(duration))
        if problem:
            self._reject("set_velocity", problem)
        self._climb_end_m = None
        v.set_velocity(*enu)
        if duration is not None:
            end = self._elapsed() + float(duration)
            await Wait(lambda: self._elapsed() >= end - 1e-9, f"velocity for {duration} s")
            if v.mode == "velocity":
                v.hold()

    async def set_groundspeed(self, velocity: float) -> None:
        """Set the cruise speed of later ``goto_coordinates`` (m/s, at most the field's limit)."""
        speed = float(velocity)
        if not 0 < speed <= self._field.max_speed_mps:
            self._reject("set_groundspeed", f"speed {speed:.2f} m/s outside (0, {self._field.max_speed_mps:g}] m/s")
        self._vehicle.speed_mps = speed

    async def await_ready_to_move(self) -> None:
        """Return at once: every command above already waits for completion."""
        return None

    async def land(self) -> None:
        """Descend where the vehicle is and disarm on the ground (ends the flight)."""
        v = self._vehicle
        v.land()
        await Wait(lambda: not v.airborne, "land")


def _check_awaited(obj: Any) -> Wait:
    """What the mission loop accepts from a strategy's ``yield`` (raises on anything else)."""
    from .errors import VirtualTimeError

    if isinstance(obj, Wait):
        return obj
    raise VirtualTimeError(f"a strategy awaited {obj!r}: only the drone's and mission's awaitables run in "
                           "virtual time (no asyncio.sleep, tasks or futures)")
