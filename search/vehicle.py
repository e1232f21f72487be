"""Multicopter kinematics for the UAV emulator (what the flight controller does, not the API).

A point-mass model with the limits that shape a real multicopter's path, defaults close to an
ArduCopter in guided mode and to the 2023 AERPAW flights (median tilt 2-6 deg, accelerations
under ~2 m/s^2, climb ~1.5-2.5 m/s):

* horizontal speed <= ``max_speed_mps``, horizontal acceleration <= ``max_accel_mps2``;
* climb <= ``max_climb_mps``, descent <= ``max_descent_mps``, vertical acceleration <=
  ``max_vaccel_mps2``;
* yaw rate <= ``max_yaw_rate_dps``;
* attitude: the thrust vector tilts toward the horizontal acceleration plus a drag term along the
  velocity (``drag_per_s`` * v / g), low-passed with ``tilt_tau_s``; forward tilt is negative pitch
  (nose down), rightward tilt is positive roll.

Position control uses a square-root (constant-deceleration) approach so the vehicle stops on a
target without overshoot. The state lives in the field's local ENU frame (``up_m`` above home).
Plain floats and ``math``: one step costs a few microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from channel.geometry import Pose

from .errors import ConfigError

__all__ = ["VehicleLimits", "Vehicle"]

G_MPS2 = 9.80665


@dataclass(frozen=True)
class VehicleLimits:
    """Kinematic limits of the emulated multicopter (see the module docstring)."""

    max_speed_mps: float = 12.0          # airframe limit; the safety checker enforces the field's 10 m/s
    default_speed_mps: float = 5.0       # goto cruise speed until set_groundspeed (ArduCopter WPNAV_SPEED)
    max_accel_mps2: float = 2.0
    max_climb_mps: float = 2.5
    max_descent_mps: float = 1.5
    max_vaccel_mps2: float = 1.5
    max_yaw_rate_dps: float = 45.0
    drag_per_s: float = 0.15             # ~4.4 deg of tilt at 5 m/s, as in the 2023 flights
    tilt_tau_s: float = 0.25
    max_tilt_deg: float = 30.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"VehicleLimits.{name}={value!r}: must be a positive finite number")
        if self.default_speed_mps > self.max_speed_mps:
            raise ConfigError("VehicleLimits.default_speed_mps must not exceed max_speed_mps")


_APPROACH_GAIN_PER_S = 2.0    # linear region of the approach (ArduPilot's sqrt controller shape)
_APPROACH_MARGIN = 0.8        # plan the stop at 80 % of the deceleration limit so it can be tracked


def _approach_speed(dist_m: float, accel_mps2: float) -> float:
    """Speed toward a target *dist_m* away that stops on it without overshoot.

    Linear (``gain * d``) near the target, constant deceleration (square root) beyond, joined
    continuously; planned at a margin below the acceleration limit.
    """
    a = _APPROACH_MARGIN * accel_mps2
    p = _APPROACH_GAIN_PER_S
    d_lin = a / (p * p)
    if dist_m <= d_lin:
        return p * dist_m
    return math.sqrt(2.0 * a * (dist_m - 0.5 * d_lin))


def _wrap180(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


class Vehicle:
    """The emulated multicopter's state and flight controller.

    Modes: ``"ground"`` (disarmed on the ground), ``"goto"`` (fly to a target point and hold it),
    ``"velocity"`` (hold a commanded velocity), ``"land"`` (descend where it is, then ``"ground"``).
    Commands set targets; :meth:`step` advances the state by ``dt_s``.
    """

    def __init__(self, limits: VehicleLimits = VehicleLimits(), east_m: float = 0.0, north_m: float = 0.0,
                 yaw_deg: float = 0.0) -> None:
        self.limits = limits
        self.t_s = 0.0
        self.e, self.n, self.u = float(east_m), float(north_m), 0.0
        self.ve = self.vn = self.vu = 0.0
        self.yaw_deg = float(yaw_deg) % 360.0
        self.roll_deg = self.pitch_deg = 0.0
        self._tilt_e = self._tilt_n = 0.0    # tilt of the thrust vector (tan of the angle), world frame
        self.mode = "ground"
        self.target = (self.e, self.n, 0.0)
        self.cmd_velocity = (0.0, 0.0, 0.0)  # ve, vn, vu
        self.speed_mps = limits.default_speed_mps
        self.yaw_target_deg: float | None = None   # None: face the direction of travel (goto)
        self.path_m = 0.0

    # ---- commands -------------------------------------------------------------------------
    def takeoff(self, alt_m: float) -> None:
        """Arm and climb vertically to *alt_m* above the current ground point."""
        self.mode = "goto"
        self.target = (self.e, self.n, float(alt_m))
        self.yaw_target_deg = self.yaw_deg

    def goto(self, east_m: float, north_m: float, up_m: float, yaw_deg: float | None = None) -> None:
        """Fly to a point at the current ground speed; face the travel direction unless *yaw_deg*."""
        self.mode = "goto"
        self.target = (float(east_m), float(north_m), float(up_m))
        self.yaw_target_deg = None if yaw_deg is None else float(yaw_deg) % 360.0

    def hold(self) -> None:
        """Brake and hold the point where a constant-deceleration stop ends."""
        a = self.limits.max_accel_mps2
        speed = math.hypot(self.ve, self.vn)
        stop = speed * speed / (2 * a) if speed > 0 else 0.0
        ue, un = (self.ve / speed, self.vn / speed) if speed > 0 else (0.0, 0.0)
        self.mode = "goto"
        self.target = (self.e + ue * stop, self.n + un * stop, self.u)
        self.yaw_target_deg = self.yaw_deg if self.yaw_target_deg is None else self.yaw_target_deg

    def set_velocity(self, ve_mps: float, vn_mps: float, vu_mps: float) -> None:
        """Hold a velocity (world frame) until the next command."""
        self.mode = "velocity"
        self.cmd_velocity = (float(ve_mps), float(vn_mps), float(vu_mps))

    def set_heading(self, yaw_deg: float) -> None:
        """Turn to *yaw_deg* (clockwise from north) at the yaw-rate limit and keep it."""
        self.yaw_target_deg = float(yaw_deg) % 360.0

    def land(self) -> None:
        """Descend where it is and disarm on the ground."""
        self.mode = "land"

    # ---- queries --------------------------------------------------------------------------
    @property
    def airborne(self) -> bool:
        return self.mode != "ground"

    @property
    def ground_speed_mps(self) -> float:
        return math.hypot(self.ve, self.vn)

    def distance_to_target_m(self) -> float:
        """3-D distance to the current goto target."""
        te, tn, tu = self.target
        return math.sqrt((te - self.e) ** 2 + (tn - self.n) ** 2 + (tu - self.u) ** 2)

    def stopping_point(self) -> tuple[float, float, float]:
        """Where a maximum-deceleration stop from the current velocity ends."""
        lim = self.limits
        speed = self.ground_speed_mps
        stop = speed * speed / (2 * lim.max_accel_mps2)
        ue, un = (self.ve / speed, self.vn / speed) if speed > 0 else (0.0, 0.0)
        vstop = self.vu * abs(self.vu) / (2 * lim.max_vaccel_mps2)
        return self.e + ue * stop, self.n + un * stop, self.u + vstop

    def pose(self) -> Pose:
        """The channel's view of the vehicle (ENU, attitude, velocity) at ``t_s``."""
        return Pose(self.t_s, self.e, self.n, self.u, self.roll_deg, self.pitch_deg, self.yaw_deg,
                    self.ve, self.vn, self.vu)

    # ---- dynamics -------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        """Advance the state by *dt_s* seconds."""
        lim = self.limits
        self.t_s += dt_s
        if self.mode == "ground":
            self.ve = self.vn = self.vu = 0.0
            self._attitude(0.0, 0.0, dt_s)
            return
        if self.mode == "goto":
            want_e, want_n, want_u = self._goto_velocity(dt_s)
        elif self.mode == "velocity":
            want_e, want_n, want_u = self.cmd_velocity
        else:  # land
            want_e = want_n = 0.0
            want_u = -min(lim.max_descent_mps, math.sqrt(2 * lim.max_vaccel_mps2 * max(self.u, 0.0)),
                          max(self.u, 0.0) / dt_s)
        # horizontal: limit speed, then acceleration
        speed = math.hypot(want_e, want_n)
        vmax = min(lim.max_speed_mps, self.speed_mps if self.mode == "goto" else lim.max_speed_mps)
        if speed > vmax:
            want_e, want_n = want_e * vmax / speed, want_n * vmax / speed
        de, dn = want_e - self.ve, want_n - self.vn
        dv = math.hypot(de, dn)
        dv_max = lim.max_accel_mps2 * dt_s
        if dv > dv_max:
            de, dn = de * dv_max / dv, dn * dv_max / dv
        ae, an = de / dt_s, dn / dt_s
        ve0, vn0 = self.ve, self.vn
        self.ve, self.vn = ve0 + de, vn0 + dn
        # vertical
        want_u = max(-lim.max_descent_mps, min(lim.max_climb_mps, want_u))
        du = max(-lim.max_vaccel_mps2 * dt_s, min(lim.max_vaccel_mps2 * dt_s, want_u - self.vu))
        vu0 = self.vu
        self.vu = vu0 + du
        # trapezoidal position update
        step_e, step_n = 0.5 * (ve0 + self.ve) * dt_s, 0.5 * (vn0 + self.vn) * dt_s
        self.e += step_e
        self.n += step_n
        self.u += 0.5 * (vu0 + self.vu) * dt_s
        self.path_m += math.hypot(step_e, step_n)
        if self.mode == "land" and self.u <= 0.01:
            self.u = 0.0
            self.ve = self.vn = self.vu = 0.0
            self.mode = "ground"
        self._yaw(dt_s)
        self._attitude(ae, an, dt_s)

    def _goto_velocity(self, dt_s: float) -> tuple[float, float, float]:
        lim = self.limits
        te, tn, tu = self.target
        dx, dy, dz = te - self.e, tn - self.n, tu - self.u
        dist = math.hypot(dx, dy)
        if dist > 1e-9:
            v = min(self.speed_mps, _approach_speed(dist, lim.max_accel_mps2), dist / dt_s)
            want_e, want_n = dx / dist * v, dy / dist * v
        else:
            want_e = want_n = 0.0
        adz = abs(dz)
        vz = min(lim.max_climb_mps if dz > 0 else lim.max_descent_mps,
                 _approach_speed(adz, lim.max_vaccel_mps2), adz / dt_s)
        return want_e, want_n, math.copysign(vz, dz)

    def _yaw(self, dt_s: float) -> None:
        target = self.yaw_target_deg
        if target is None and self.mode == "goto":
            te, tn, _ = self.target
            if math.hypot(te - self.e, tn - self.n) > 2.0:
                target = math.degrees(math.atan2(te - self.e, tn - self.n)) % 360.0
        if target is None:
            return
        err = _wrap180(target - self.yaw_deg)
        max_step = self.limits.max_yaw_rate_dps * dt_s
        self.yaw_deg = (self.yaw_deg + max(-max_step, min(max_step, err))) % 360.0

    def _attitude(self, ae: float, an: float, dt_s: float) -> None:
        lim = self.limits
        k = lim.drag_per_s
        want_e = (ae + k * self.ve) / G_MPS2
        want_n = (an + k * self.vn) / G_MPS2
        alpha = dt_s / (lim.tilt_tau_s + dt_s)
        self._tilt_e += alpha * (want_e - self._tilt_e)
        self._tilt_n += alpha * (want_n - self._tilt_n)
        # world tilt -> body axes (forward along yaw, right = yaw + 90)
        y = math.radians(self.yaw_deg)
        fwd = self._tilt_e * math.sin(y) + self._tilt_n * math.cos(y)
        right = self._tilt_e * math.cos(y) - self._tilt_n * math.sin(y)
        cap = lim.max_tilt_deg
        self.pitch_deg = max(-cap, min(cap, -math.degrees(math.atan(fwd))))
        self.roll_deg = max(-cap, min(cap, math.degrees(math.atan(right))))
