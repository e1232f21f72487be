"""foxhunt's legs near the fence: the turn into the next leg must not carry the UAV past it.

A leg ends 3 m short of its end point, still moving; the vehicle then curves into the next
leg. With leg ends 3-6 m inside the fence, one random-rover mission (rover seed 31, mission
seed 319) went 1 m past the north fence in such a turn. The scripted legs below fly north at
full speed to 3 m inside the north fence, then east along it.
"""

from __future__ import annotations

import numpy as np

from search.field import Field
from search.mission import MissionConfig, run_mission
from search.strategies.foxhunt import FoxhuntStrategy


class NorthThenEast(FoxhuntStrategy):
    """The real strategy's run loop with a scripted planner."""

    def plan_leg(self, e, n, u):
        top = self.field.uav_area.bounds[3]
        k = len(self.legs)
        if k == 0:
            return (-150.0, top - 3.0, 30.0)
        if k == 1:
            return (-60.0, top - 3.0, 30.0)
        return (-60.0, 100.0, 30.0) if k % 2 == 0 else (-150.0, 100.0, 30.0)


def test_a_turn_at_the_fence_stays_inside_it():
    res = run_mission(MissionConfig(strategy="foxhunt", rover="spot1", seed=0, fidelity="measurement",
                                    profile="twin2023", final_deadline_s=120.0, fast_deadline_s=60.0),
                      strategy_cls=NorthThenEast, raise_strategy_errors=True)
    a = res.log.arrays()
    field = Field.load()
    top = field.uav_area.bounds[3]
    assert len(res.strategy.legs) >= 3          # the turn was flown
    assert res.record["violations"] == 0, res.record["violation_log"]
    # home lies 0.09 m east of the fence's corner (the take-off climbs there): 0.5 m of tolerance
    assert all(field.in_uav_area(e, n, tolerance_m=0.5) for e, n in zip(a["east_m"], a["north_m"]))
    assert float(np.max(a["north_m"])) < top    # before: the turn went on past the fence
