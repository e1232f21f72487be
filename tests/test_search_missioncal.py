"""Calibrating a simulated profile's model on simulated missions (search.estimators.missioncal)."""

from __future__ import annotations

import numpy as np
import pytest

from search.campaign import random_rovers
from search.estimators.__main__ import main
from search.estimators.bayes import GridPosterior
from search.estimators.fit import calibrate_tempering
from search.estimators.missioncal import MISSION_CHECKPOINTS_S, mission_items
from search.estimators.model import load_model
from search.field import Field


def test_one_mission_gives_its_bins_at_the_deadlines_and_its_rover():
    field = Field.load()
    model = load_model("sim-testbed")
    (post, lls, truth), = mission_items("testbed", model, field, 1, seed=5)
    rover = random_rovers(field, 1, 5)[0]
    east, north, _ = field.to_enu(rover.lat_deg, rover.lon_deg, 0.0)
    assert truth == pytest.approx((east, north))
    assert len(lls) == len(MISSION_CHECKPOINTS_S) == 2
    # the fast checkpoint has fewer bins in it than the final one: its evidence is a part of it
    assert not np.array_equal(lls[0], lls[1])
    # the final checkpoint is the untempered posterior of every bin the mission had by 600 s
    assert isinstance(post, GridPosterior) and post.model.tempering == 1.0
    np.testing.assert_allclose(lls[1], post.loglik)
    t, cov = calibrate_tempering([(post, lls, truth)])
    assert t in cov and 0.0 <= min(cov.values()) <= max(cov.values()) <= 1.0


@pytest.mark.parametrize("argv, message", [
    (["fit", "--missions", "4"], "--missions: only with --profile"),
    (["fit", "--profile", "testbed", "--missions", "-1"], "--missions -1: need 0-1000"),
])
def test_missions_option_is_checked_before_any_fit(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err
