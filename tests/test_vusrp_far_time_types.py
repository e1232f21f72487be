"""Stream times far from 0 (UNIX/GPS time, ~1.7e9 s): exact ticks, mixer phase, SigMF TX and empty recordings."""

from __future__ import annotations

import hashlib
import json
import math
from fractions import Fraction

import numpy as np
import pytest
from sigmf import validate as sigmf_validate
from sigmf.sigmffile import SigMFFile

import vusrp
from vusrp import StreamArgs, TimeSpec, TXMetadata
from vusrp.errors import ConfigError
from vusrp.frontend import RxFrontEnd
from vusrp.sigmf_io import SigMFRecorder, SigMFSource, data_path, meta_path, record

__all__: list[str] = []

UNIX_S = 1_700_000_000
RATES_HZ = (61.44e6, 200e6 / 3, 56e6 / 3, 2e6)


def _exact_secs(ts: TimeSpec) -> Fraction:
    return Fraction(ts.get_full_secs()) + Fraction(ts.get_frac_secs())


def test_timespec_tick_round_trips_are_exact_near_zero_and_at_unix_time(rng):
    for rate_hz in RATES_HZ:
        rate = Fraction(rate_hz)
        for secs in (0, 10, UNIX_S):
            base = int(secs * rate)
            for ticks in [base, base + 1, base - 1] + [base + int(k) for k in rng.integers(0, int(rate_hz), 50)]:
                ts = TimeSpec.from_ticks(ticks, rate_hz)
                assert ts.to_ticks(rate_hz) == ticks, (rate_hz, secs, ticks)
                assert 0.0 <= ts.get_frac_secs() < 1.0
                # the time itself is exact to float rounding of the fraction, far below a sample
                assert abs(_exact_secs(ts) - ticks / rate) * rate < 1e-6, (rate_hz, secs, ticks)
            # a time between ticks rounds to the nearest tick, computed exactly
            for frac in rng.random(20):
                ts = TimeSpec(secs, float(frac))
                exact = (secs + Fraction(float(frac))) * rate
                assert ts.to_ticks(rate_hz) == round(exact), (rate_hz, secs, frac)
                if secs < 100:  # small times: the same as the float formula used before
                    assert ts.to_ticks(rate_hz) == round(ts.get_real_secs() * rate_hz)


@pytest.mark.parametrize("rate", [0.0, -2e6, math.nan, math.inf, -1.5])
def test_timespec_bad_tick_rate_raises_config_error_naming_it(rate):
    with pytest.raises(ConfigError, match="TimeSpec.from_ticks: tick_rate"):
        TimeSpec.from_ticks(1000, rate)
    if not float(rate).is_integer():  # an integer rate takes the unchanged fast path
        with pytest.raises(ConfigError, match="TimeSpec.to_ticks: tick_rate"):
            TimeSpec(1.0).to_ticks(rate)


@pytest.mark.parametrize("rate_hz", [2e6, 61.44e6, 200e6 / 3])
def test_mixer_phase_is_exact_and_chunking_free_at_unix_time(rate_hz):
    offset_hz = 123_457.0
    x = np.ones(4096, np.complex64)
    cycles = Fraction(offset_hz) / Fraction(rate_hz)
    step_rad = 2 * np.pi * float(cycles)
    for first in (12345, int(UNIX_S * Fraction(rate_hz)) + 12345):
        fe = RxFrontEnd(np.random.default_rng(1), rate_hz=rate_hz, center_freq_hz=3.4e9, noise_dbfs=None)
        whole = fe.process(x, first, 3.4e9 + offset_hz)
        parts = np.concatenate([fe.process(x[i:i + 512], first + i, 3.4e9 + offset_hz) for i in range(0, 4096, 512)])
        np.testing.assert_allclose(parts, whole, rtol=0, atol=4e-7)
        for k in (0, 511, 512, 4095):  # against the exact phase 2 pi frac((first + k) * offset / rate)
            exact = 2 * np.pi * float((first + k) * cycles % 1)
            assert abs(np.angle(whole[k] * np.exp(-1j * exact))) < 1e-6, (first, k)
        # continuous across every frame edge: each sample-to-sample step is the tone's step
        steps = np.angle(parts[1:] / parts[:-1]) - step_rad
        assert np.abs(np.angle(np.exp(1j * steps))).max() < 1e-6


def test_sigmf_tx_first_timed_burst_at_unix_time_is_anchored_there(tmp_path):
    rate_hz = 2e6
    dev = vusrp.open(f"type=file,path={tmp_path}/tx,rate={rate_hz}")
    try:
        dev.set_time_now(TimeSpec(UNIX_S))
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        first = TimeSpec(UNIX_S, 0.001)
        burst = np.full(1000, 0.5, np.complex64)
        assert ts.send(burst, TXMetadata(has_time_spec=True, time_spec=first, start_of_burst=True,
                                         end_of_burst=True)) == 1000
        # a later gap of 250 samples is still written as silence
        second = TimeSpec.from_ticks(first.to_ticks(rate_hz) + 1250, rate_hz)
        assert ts.send(burst * 2, TXMetadata(has_time_spec=True, time_spec=second, start_of_burst=True,
                                             end_of_burst=True)) == 1000
    finally:
        dev.close()
    data = np.fromfile(data_path(tmp_path / "tx"), "<c8")
    assert data.shape == (2250,)
    assert np.all(data[:1000] == 0.5) and np.all(data[1000:1250] == 0) and np.all(data[1250:] == 1.0)
    metadata = json.loads(meta_path(tmp_path / "tx").read_text())
    sigmf_validate.validate(metadata, SigMFFile().get_schema())
    (capture,) = metadata["captures"]
    assert capture["core:sample_start"] == 0
    assert capture["core:global_index"] == UNIX_S * 2_000_000 + 2000  # the first sample's tick
    source = SigMFSource(tmp_path / "tx")
    _, replayed = source.recv_frame()
    np.testing.assert_array_equal(replayed, data)


def test_empty_recording_closes_valid_and_reads_back_as_zero_samples(tmp_path):
    meta = SigMFRecorder(tmp_path / "empty", "sc16", 2e6, 3.4e9).close()
    metadata = json.loads(meta.read_text())
    sigmf_validate.validate(metadata, SigMFFile().get_schema())
    assert metadata["global"]["core:sha512"] == hashlib.sha512(b"").hexdigest()
    assert data_path(meta).stat().st_size == 0
    source = SigMFSource(meta)
    assert source.total == 0
    assert source.recv_frame(0.0) is None


def test_record_that_times_out_with_nothing_writes_an_empty_recording(tmp_path, free_port):
    dev = vusrp.open(f"type=zmq,addr=tcp://127.0.0.1:{free_port},rate=1e6,noise_dbfs=off")
    try:
        summary = record(dev, tmp_path / "none", 1000, timeout_s=0.2)
    finally:
        dev.close()
    assert summary == {"path": str(meta_path(tmp_path / "none")), "samples": 0, "overflows": 0, "lost_samples": 0}
    assert SigMFSource(tmp_path / "none").total == 0


def test_sigmf_tx_recording_takes_a_rate_set_before_its_first_sample_and_refuses_one_after(tmp_path):
    """A SigMF recording has one ``core:sample_rate``: before, a ``set_tx_rate`` mid-recording
    kept the old rate in the metadata and the later samples were read at it."""
    dev = vusrp.open(f"type=file,path={tmp_path}/tx,rate=1e6")
    try:
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        dev.set_tx_rate(2e6)
        assert ts.send(np.full(100, 0.5, np.complex64), TXMetadata(start_of_burst=True)) == 100
        dev.set_tx_rate(4e6)
        with pytest.raises(ConfigError, match=r"rate changed from 2e\+06 to 4e\+06 Hz after 100 samples"):
            ts.send(np.full(100, 0.5, np.complex64), TXMetadata(end_of_burst=True))
    finally:
        dev.close()
    assert json.loads(meta_path(tmp_path / "tx").read_text())["global"]["core:sample_rate"] == 2e6


def test_sigmf_tx_start_tick_follows_a_rate_set_after_an_empty_timed_start(tmp_path):
    """An empty timed SOB at 1 s, then set_tx_rate(2e6) before any sample: the first sample's
    core:global_index is 1 s at the new rate (it was 1e6, read as 0.5 s)."""
    dev = vusrp.open(f"type=file,path={tmp_path}/tx,rate=1e6")
    try:
        ts = dev.get_tx_stream(StreamArgs("fc32"))
        ts.send(np.zeros(0, np.complex64), TXMetadata(has_time_spec=True, time_spec=TimeSpec(1.0), start_of_burst=True))
        dev.set_tx_rate(2e6)
        ts.send(np.ones(1000, np.complex64), TXMetadata(end_of_burst=True))
    finally:
        dev.close()
    metadata = json.loads(meta_path(tmp_path / "tx").read_text())
    assert metadata["global"]["core:sample_rate"] == 2e6
    assert metadata["captures"][0]["core:global_index"] == 2_000_000
