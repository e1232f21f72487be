"""The signal chains behind a mission, on the real channel, sounder and vusrp front end."""

from __future__ import annotations

import numpy as np
import pytest

from channel import Link, load_profile
from channel.geometry import Pose
from search.chain import IqChain, MeasurementChain, make_chain
from search.errors import ConfigError
from sounder import SounderConfig

CFG = SounderConfig()


def periods(n, east=-200.0, north=150.0, up=30.0, first=0):
    dt = CFG.period_s
    return [(k, Pose(k * dt, east, north, up), Pose((k + 1) * dt, east, north, up)) for k in range(first, first + n)]


def link(seed=1):
    return Link(load_profile("twin2023"), Pose(0.0, -268.0, 194.0, 1.5), np.random.default_rng(seed))


def test_measurement_chain_gives_one_measurement_per_period():
    out = MeasurementChain(link()).process(periods(50))
    assert [m.period for m in out] == list(range(50))
    assert all(np.isfinite(m.power_db) and np.isfinite(m.quality_db) for m in out)
    assert MeasurementChain(link()).process([]) == []


@pytest.mark.parametrize("front_end", ["none", "adc"])
def test_iq_chain_measures_what_the_measurement_model_predicts(front_end):
    iq = IqChain(link(), CFG, receiver_mode="aerpaw", front_end=front_end)
    out = iq.process(periods(12))
    assert [m.period for m in out] == list(range(12))
    model = MeasurementChain(link()).process(periods(12))
    # same realisation: the receiver's locked power agrees with the model's within 1.5 dB
    p_iq = np.mean([m.power_db for m in out[4:]])
    p_model = np.mean([m.power_db for m in model[4:]])
    assert p_iq == pytest.approx(p_model, abs=1.5)
    assert all(m.locked for m in out[4:])
    assert set(iq.timing_s) == {"tx", "channel", "front_end", "rx"}


def test_adc_front_end_quantises_without_changing_the_reading():
    a = IqChain(link(), CFG, receiver_mode="aerpaw", front_end="none").process(periods(8))
    b = IqChain(link(), CFG, receiver_mode="aerpaw", front_end="adc").process(periods(8))
    pa, pb = np.array([m.power_db for m in a]), np.array([m.power_db for m in b])
    assert np.abs(pa - pb).max() < 0.2 and not np.array_equal(pa, pb)


def test_make_chain_refuses_unknown_settings():
    with pytest.raises(ConfigError, match="fidelity"):
        make_chain("rf", link())
    with pytest.raises(ConfigError, match="front_end"):
        IqChain(link(), CFG, receiver_mode="aerpaw", front_end="usb")
    with pytest.raises(ConfigError, match="receiver_mode"):
        IqChain(link(), CFG, receiver_mode="gnu")
