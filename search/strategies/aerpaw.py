"""The AERPAW baseline: the 2023 sample strategy the teams started from.

Take off to 30 m, face west, then repeat: measure for 5 s (mean power of the period's
measurements), fly a 40 m leg along the current heading; after each leg, if the power dropped
since the previous step, turn right 90 degrees. When the safety checker would refuse the next
leg (geofence), turn right before flying it. The estimate is the point with the best mean power
seen so far, reported after every step (its radius is one leg).

Options (strings accepted): ``alt_m`` (30), ``leg_m`` (40), ``dwell_s`` (5), ``heading_deg``
(270, west), ``speed_mps`` (5).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..estimators.sampling import parse_options
from ..geo import VectorNED
from ..strategy import MeasurementRecord, Strategy

__all__ = ["AerpawStrategy"]

_DEFAULTS = {"alt_m": 30.0, "leg_m": 40.0, "dwell_s": 5.0, "heading_deg": 270.0, "speed_mps": 5.0}


class AerpawStrategy(Strategy):
    """The 2023 AERPAW sample strategy (see the module docstring)."""

    name = "aerpaw"

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        # shared parser: refuses unknown keys, non-numbers and nan/inf (nan would fly a nan heading)
        opts = parse_options("aerpaw", options, _DEFAULTS)
        if not (field.min_alt_m <= opts["alt_m"] <= field.max_alt_m):
            raise ConfigError(f"aerpaw strategy: alt_m={opts['alt_m']} outside {field.min_alt_m:g}-{field.max_alt_m:g} m")
        for key in ("leg_m", "dwell_s", "speed_mps"):
            if not opts[key] > 0:
                raise ConfigError(f"aerpaw strategy: {key} must be > 0")
        if opts["speed_mps"] > field.max_speed_mps:
            raise ConfigError(f"aerpaw strategy: speed_mps={opts['speed_mps']} over the {field.max_speed_mps:g} m/s limit")
        self.alt_m, self.leg_m, self.dwell_s = opts["alt_m"], opts["leg_m"], opts["dwell_s"]
        self.heading_deg, self.speed_mps = opts["heading_deg"] % 360.0, opts["speed_mps"]
        self._window: list[float] | None = None
        self.steps: list[tuple[float, float, float]] = []   # (east_m, north_m, mean power) per step

    def on_measurement(self, m: MeasurementRecord) -> None:
        if self._window is not None:
            self._window.append(m.power_db)

    async def _measure(self, mission) -> float:
        self._window = []
        await mission.sleep(self.dwell_s)
        window, self._window = self._window, None
        return float(np.mean(window)) if window else -math.inf

    async def run(self, drone, mission) -> None:
        await drone.takeoff(self.alt_m)
        await drone.set_groundspeed(self.speed_mps)
        heading = self.heading_deg
        await drone.set_heading(heading)
        best_power, best_pos = -math.inf, drone.position
        previous = None
        while mission.time_left_s > self.dwell_s:
            power = await self._measure(mission)
            e, n, _ = drone.enu
            self.steps.append((e, n, power))
            if power > best_power:
                best_power, best_pos = power, drone.position
            mission.report_estimate(best_pos.lat, best_pos.lon, self.leg_m)
            if previous is not None and power < previous:
                heading = (heading + 90.0) % 360.0
            previous = power
            for _ in range(4):   # the geofence blocks: keep turning right
                rad = math.radians(heading)
                target = drone.position + VectorNED(self.leg_m * math.cos(rad), self.leg_m * math.sin(rad))
                if drone.can_goto(target):
                    break
                heading = (heading + 90.0) % 360.0
            else:
                await mission.sleep(self.dwell_s)   # boxed in (a leg longer than the area): wait
                continue
            await drone.goto_coordinates(target, tolerance=1.0, target_heading=heading)
