"""Fit the measurement model of a *simulated* channel profile from synthetic survey flights.

A team developing in the twin could fly it as often as it liked; this does the same: it flies
``n_flights`` random-waypoint surveys (random altitudes and speeds inside the UAV area) through
the mission engine at measurement fidelity, each with a rover drawn uniformly over the rover
area, and fits the same model as on the real flights. The rover positions are used only as the
truth of the training flights (to learn the sensor model), never as a prior.
"""

from __future__ import annotations

import numpy as np
import shapely

from search.estimators.fit import prepare_arrays
from search.estimators.model import MeasurementModel
from search.strategy import Strategy

__all__ = ["SurveyStrategy", "random_rovers", "simulate_flights"]


class SurveyStrategy(Strategy):
    """Random waypoints over the UAV area at random altitudes and speeds (training data only)."""

    name = "survey"

    async def run(self, drone, mission) -> None:
        f = self.field
        await drone.takeoff(float(self.rng.uniform(f.min_alt_m + 5, 60.0)))
        inner = f.uav_area.buffer(-5.0)
        x0, y0, x1, y1 = f.uav_area.bounds
        while mission.time_left_s > 5:
            for _ in range(50):
                e, n = self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)
                if inner.covers(shapely.Point(e, n)):
                    break
            alt = float(self.rng.uniform(f.min_alt_m + 2, min(f.max_alt_m - 2, 100.0)))
            await drone.set_groundspeed(float(self.rng.uniform(3.0, min(9.5, f.max_speed_mps))))
            target = f.to_coordinate(e, n, alt)
            if drone.can_goto(target):
                await drone.goto_coordinates(target, tolerance=2.0)
            else:
                await mission.sleep(1.0)


def random_rovers(field, n: int, rng: np.random.Generator) -> list[tuple[float, float]]:
    """*n* points drawn uniformly over the rover area (ENU metres)."""
    x0, y0, x1, y1 = field.rover_area.bounds
    out: list[tuple[float, float]] = []
    while len(out) < n:
        e, n_ = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if field.rover_area.covers(shapely.Point(e, n_)):
            out.append((float(e), float(n_)))
    return out


def simulate_flights(profile: str, n_flights: int, seed: int, model: MeasurementModel, duration_s: float = 600.0):
    """Fly *n_flights* surveys on *profile*; return their :class:`FlightBins`."""
    from search.field import Field
    from search.mission import MissionConfig, run_mission

    field = Field.load()
    rng = np.random.default_rng(seed)
    out = []
    for k, (e, n) in enumerate(random_rovers(field, n_flights, rng)):
        rover = field.to_coordinate(e, n, 0.0)
        cfg = MissionConfig(strategy="survey", rover=f"{rover.lat:.8f},{rover.lon:.8f}", profile=profile,
                            seed=int(rng.integers(2**31)), fidelity="measurement",
                            final_deadline_s=duration_s, fast_deadline_s=min(180.0, duration_s))
        res = run_mission(cfg, strategy_cls=SurveyStrategy)
        a = res.log.arrays()
        re_, rn_, _ = field.coordinate_to_enu(res.rover)
        keep = a["search_t_s"] > 0
        out.append(prepare_arrays(f"{profile}-survey-{k}", a["search_t_s"][keep], a["east_m"][keep],
                                  a["north_m"][keep], a["up_m"][keep], a["roll_deg"][keep], a["pitch_deg"][keep],
                                  a["yaw_deg"][keep], a["power_db"][keep], a["quality_db"][keep],
                                  float(re_), float(rn_), model))
    return out

