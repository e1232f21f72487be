"""A link moves forward in time only: times that go back are refused, not silently frozen."""

from __future__ import annotations

import numpy as np
import pytest

from channel import load_profile
from channel.errors import InputError
from channel.geometry import Pose
from channel.link import Link


def _link(seed: int = 3) -> Link:
    return Link(load_profile("testbed"), Pose(t_s=0.0, east_m=0.0, north_m=0.0, up_m=1.5),
                np.random.default_rng(seed))


def _track(t_s: np.ndarray) -> dict[str, np.ndarray]:
    return {"t_s": t_s, "east_m": 100.0 + 10.0 * t_s, "north_m": np.full(t_s.size, 50.0),
            "up_m": np.full(t_s.size, 40.0), "ve_mps": np.full(t_s.size, 10.0)}


def test_measure_many_refuses_times_that_go_back_within_a_call():
    t = np.array([0.0, 0.1, 0.2, 0.15, 0.3])
    with pytest.raises(InputError, match=r"times go back: t_s\[3\]"):
        _link().measure_many(_track(t))


def test_measure_many_refuses_a_call_before_the_last_evaluated_time():
    link = _link()
    link.measure_many(_track(np.arange(0.0, 2.0, 0.1)))
    with pytest.raises(InputError, match="before the link's last evaluated time"):
        link.measure_many(_track(np.arange(1.0, 3.0, 0.1)))


def test_state_refuses_a_pose_before_the_last_one():
    link = _link()
    link.state(Pose(t_s=5.0, east_m=100.0, north_m=50.0, up_m=40.0))
    with pytest.raises(InputError, match="Link.state"):
        link.state(Pose(t_s=4.0, east_m=100.0, north_m=50.0, up_m=40.0))


def test_equal_and_increasing_times_are_accepted_and_split_calls_equal_one_call():
    t = np.arange(0.0, 4.0, 0.05)
    one = _link().measure_many(_track(t))
    link = _link()
    # the second call starts at the first one's last time (allowed) and goes on
    first = link.measure_many(_track(t[:40]))
    rest = link.measure_many(_track(t[40:]))
    np.testing.assert_array_equal(np.concatenate([first["signal_db"], rest["signal_db"]]), one["signal_db"])
