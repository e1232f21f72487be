"""Calibrate a simulated profile's model on simulated missions, the conditions it is used in.

``fit --profile`` fits a model on survey flights (:mod:`.simfit`) and calibrates its tempering
for 90 % coverage on a few more of them. A mission's flight is unlike a survey: the UAV dwells
where the posterior is, at the altitudes the planner picks, so the same shadowing is seen again
and again, and many rovers lie beyond the fence. The survey-calibrated radius then held the
truth in 79 % of 168 measured missions (README, "Missions on random rovers"). With
``--missions N`` the tempering is calibrated once more, on the bins of N missions flown by the
``foxhunt`` strategy with the survey-calibrated model, at the mission's deadlines: the
posterior of each mission's bins is re-tempered after the fact (the paths are those flown with
the survey tempering: one step of a fixed-point iteration). The rovers are drawn uniformly over
the rover area from their own seed, so no benchmark draw is used.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from types import SimpleNamespace

from search.strategy import FAST_DEADLINE_S, FINAL_DEADLINE_S

from .fit import checkpoint_logliks
from .model import MeasurementModel

__all__ = ["MISSION_CHECKPOINTS_S", "mission_items"]

MISSION_CHECKPOINTS_S = (FAST_DEADLINE_S, FINAL_DEADLINE_S)  # the missions' deadlines (search clock)


def mission_items(profile: str, model: MeasurementModel, field, n_missions: int, seed: int,
                  strategy: str = "foxhunt", progress=None) -> list[tuple]:
    """Fly *n_missions* measurement-fidelity missions with *model*; their calibration items.

    Returns ``(post, logliks, (east_m, north_m))`` per mission, as
    :func:`~search.estimators.fit.calibrate_tempering` takes them: the untempered
    log-likelihoods of the mission's own bins at each of :data:`MISSION_CHECKPOINTS_S`, and the
    true rover. Mission ``i`` has rover ``i`` of ``random_rovers(field, n_missions, seed)`` and
    mission seed ``seed + i``.
    """
    from search.campaign import random_rovers
    from search.mission import MissionConfig, run_mission

    items = []
    with tempfile.TemporaryDirectory(prefix="foxhunt-missioncal-") as tmp:
        path = Path(tmp) / "model.toml"
        model.save(path)
        for i, rover in enumerate(random_rovers(field, n_missions, seed)):
            cfg = MissionConfig(strategy=strategy, rover=f"{rover.lat_deg:.9f},{rover.lon_deg:.9f}",
                                profile=profile, seed=seed + i, fidelity="measurement",
                                options={"model": str(path)})
            res = run_mission(cfg)
            bins = list(res.strategy.estimator.bins)
            east, north, _ = field.to_enu(rover.lat_deg, rover.lon_deg, 0.0)
            post, lls = checkpoint_logliks(SimpleNamespace(bins=bins), model, field.rover_area,
                                           checkpoints=MISSION_CHECKPOINTS_S)
            items.append((post, lls, (float(east), float(north))))
            if progress is not None:
                progress(i + 1, n_missions)
    return items
