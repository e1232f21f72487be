"""channel/_kernels_state.py (the dropout and loss-of-lock state machines) against plain-Python
references: the lazy processes they replace, drawing each random number when it is needed.
Random, edge and chunked inputs; the states must be equal, not close (they are discrete)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from channel import _kernels_state as KS
from channel.dropout import DropoutProcess


class RefDropout:
    """The lazy dropout process: candidates drawn when a time reaches them."""

    def __init__(self, rate_hz, rate_per_mps, rate_per_dps, mean_duration_s, rng):
        self.rate_hz, self.rate_per_mps, self.rate_per_dps = rate_hz, rate_per_mps, rate_per_dps
        self.mean_duration_s = mean_duration_s
        self.max_rate_hz = rate_hz + rate_per_mps * 25.0 + rate_per_dps * 90.0
        self.rng, self.next_candidate, self.until = rng, None, -np.inf

    def dropped(self, t_s, speed_mps=0.0, turn_dps=0.0):
        if self.max_rate_hz <= 0.0:
            return False
        if self.next_candidate is None:
            self.next_candidate = t_s + self.rng.exponential(1.0 / self.max_rate_hz)
        elif t_s < self.next_candidate:
            return t_s < self.until
        rate = min(self.rate_hz + self.rate_per_mps * min(abs(speed_mps), 25.0)
                   + self.rate_per_dps * min(abs(turn_dps), 90.0), self.max_rate_hz)
        p_accept = rate / self.max_rate_hz
        while self.next_candidate <= t_s:
            start = self.next_candidate
            accept = self.rng.uniform() < p_accept
            duration = self.rng.exponential(self.mean_duration_s)
            if accept:
                self.until = max(self.until, start + duration)
            self.next_candidate = start + self.rng.exponential(1.0 / self.max_rate_hz)
        return t_s < self.until


def _times(rng, n, mean_step_s):
    t = np.cumsum(rng.exponential(mean_step_s, n))
    t[rng.integers(1, n, n // 20)] = t[rng.integers(1, n, n // 20) - 1]  # some repeated times
    return np.maximum.accumulate(t)


PARAMS = [(0.5, 0.1, 0.02, 0.3), (2.0, 0.0, 0.0, 0.0), (0.0, 0.2, 0.0, 1.5), (0.0, 0.0, 0.05, 0.5),
          (30.0, 1.0, 0.5, 0.02)]


@pytest.mark.parametrize("params", PARAMS)
def test_dropout_kernel_equals_lazy_reference(rng, params):
    """Random times (some repeated), speeds and turn rates beyond the caps; chunks of random
    sizes against one time per call; the same seed gives the same states."""
    n = 6000
    t = _times(rng, n, 0.04)
    speed, turn = rng.uniform(-40, 40, n), rng.uniform(-150, 150, n)
    ref = RefDropout(*params, np.random.default_rng(5))
    want = np.array([ref.dropped(a, b, c) for a, b, c in zip(t, speed, turn)])
    proc = DropoutProcess(*params, np.random.default_rng(5))
    got, i = [], 0
    while i < n:
        j = min(n, i + int(rng.integers(1, 200)))
        got.append(proc.dropped_many(t[i:j], speed[i:j], turn[i:j]))
        i = j
    np.testing.assert_array_equal(np.concatenate(got), want)
    one = DropoutProcess(*params, np.random.default_rng(5)).dropped_many(t, speed, turn)
    np.testing.assert_array_equal(one, want)
    assert 0.0 < want.mean() < 1.0 or params[3] == 0.0  # zero-length dropouts are never seen


def test_dropout_kernel_edges():
    """No rate (never dropped, nothing drawn), a long gap (many candidates in one call), the
    scalar API, and a kernel call past the drawn candidates (refused, state untouched)."""
    off = DropoutProcess(0.0, 0.0, 0.0, 1.0, np.random.default_rng(0))
    assert not off.dropped_many(np.arange(10.0)).any() and not off.dropped(3.0)
    assert off.candidates.size == 0
    ref = RefDropout(1.0, 0.0, 0.0, 0.5, np.random.default_rng(1))
    proc = DropoutProcess(1.0, 0.0, 0.0, 0.5, np.random.default_rng(1))
    t = np.array([0.0, 0.0, 1e-9, 500.0, 500.0, 500.5, 2000.0])
    np.testing.assert_array_equal(proc.dropped_many(t), [ref.dropped(x) for x in t])
    assert proc.dropped(2000.1) == ref.dropped(2000.1)
    state = proc.state.copy()
    out = np.zeros(1, dtype=np.bool_)
    far = np.array([proc.state[3] + 1.0])
    assert not proc.kernel(far, np.zeros(1), np.zeros(1), out)
    np.testing.assert_array_equal(proc.state, state)


def ref_tracking(period, signal_db, elev, u, level, width, hold_s, depth, period_s, ov_elev, ov_unlock, state):
    """The lazy loss-of-lock loop (per period, the first visit decides)."""
    tracking, last, loss = state
    if level > -200.0:
        p_track = 1.0 / (1.0 + np.exp(-(signal_db - level) / width))
    else:
        p_track = np.ones(period.size)
    if len(ov_unlock) and elev is not None:
        p_track = p_track * (1.0 - np.interp(elev, ov_elev, ov_unlock, left=0.0))
    out = np.zeros(period.size)
    for i, k in enumerate(period):
        if last is None or k > last:
            dt = (1 if last is None else k - last) * period_s
            if hold_s <= 0.0 or u[0, k] < dt / hold_s:
                tracking = bool(u[1, k] < p_track[i])
            loss = 0.0 if tracking else depth * float(u[2, k])
            last = k
        out[i] = loss
    return out, (tracking, last, loss)


TRACK = [(-0.5, 1.5, 0.3, 40.0, True), (5.0, 3.0, 0.0, 20.0, False), (-300.0, 1.0, 0.1, 40.0, True),
         (0.0, 0.5, 2.0, 10.0, True)]


@pytest.mark.parametrize("level,width,hold,depth,overhead", TRACK)
def test_tracking_kernel_equals_reference(rng, level, width, hold, depth, overhead):
    """Random levels around the threshold, periods with repeats and gaps, with and without the
    overhead unlock, in random chunks against one call."""
    n = 3000
    period = np.cumsum(rng.integers(0, 3, n)).astype(np.int64)
    sig = rng.uniform(level - 8.0, level + 8.0, n) if level > -200 else rng.uniform(-20, 20, n)
    elev = rng.uniform(0.0, 90.0, n)
    u = rng.uniform(size=(3, int(period.max()) + 1))
    ov_e, ov_u = (np.array([65.0, 75.0, 85.0, 90.0]), np.array([0.1, 0.4, 0.8, 0.9])) if overhead else \
        (np.empty(0), np.empty(0))
    want, end = ref_tracking(period, sig, elev, u, level, width, hold, depth, 0.03276, ov_e, ov_u, (True, None, 0.0))
    st = np.array([1.0, math.nan, 0.0, 0.0])
    got, i = [], 0
    while i < n:
        j = min(n, i + int(rng.integers(1, 100)))
        out = np.empty(j - i)
        KS.tracking_kernel(period[i:j], sig[i:j], elev[i:j], True, u, level, width, hold, depth, 0.03276, ov_e, ov_u,
                           st, out)
        got.append(out)
        i = j
    np.testing.assert_array_equal(np.concatenate(got), want)
    assert st[0] == float(end[0]) and st[1] == end[1] and st[2] == end[2]
    assert (want > 0).any() and (want == 0).any()


def test_tracking_kernel_reads_draws_from_their_first_period(rng):
    """With ``state[3] = b`` column ``j`` of the draws is period ``b + j``: the same losses as
    the full table from period 0 (periods far from 0 need no draws before them)."""
    n, b = 2000, 7_000_000
    period = b + np.cumsum(rng.integers(0, 3, n)).astype(np.int64)
    sig = rng.uniform(-8.0, 8.0, n)
    elev = rng.uniform(0.0, 90.0, n)
    u = rng.uniform(size=(3, int(period.max() - b) + 1))
    ov_e, ov_u = np.array([65.0, 85.0]), np.array([0.2, 0.9])
    want, end = ref_tracking(period - b, sig, elev, u, 0.0, 1.5, 0.3, 40.0, 0.03276, ov_e, ov_u, (True, None, 0.0))
    st = np.array([1.0, math.nan, 0.0, float(b)])
    got = np.empty(n)
    KS.tracking_kernel(period, sig, elev, True, u, 0.0, 1.5, 0.3, 40.0, 0.03276, ov_e, ov_u, st, got)
    np.testing.assert_array_equal(got, want)
    assert st[1] == end[1] + b and st[3] == b


def test_tracking_kernel_edges():
    """No entries (state kept), one entry, and no elevation (the overhead table ignored)."""
    u = np.random.default_rng(2).uniform(size=(3, 10))
    ov_e, ov_u = np.array([0.0, 90.0]), np.array([1.0, 1.0])  # overhead unlock everywhere
    st = np.array([1.0, math.nan, 0.0, 0.0])
    KS.tracking_kernel(np.empty(0, np.int64), np.empty(0), np.empty(0), True, u, 0.0, 1.0, 0.0, 40.0, 0.03, ov_e,
                       ov_u, st, np.empty(0))
    assert st[0] == 1.0 and math.isnan(st[1])
    out = np.empty(1)
    KS.tracking_kernel(np.array([3]), np.array([50.0]), np.array([45.0]), False, u, 0.0, 1.0, 0.0, 40.0, 0.03, ov_e,
                       ov_u, st, out)
    want, _ = ref_tracking(np.array([3]), np.array([50.0]), None, u, 0.0, 1.0, 0.0, 40.0, 0.03, ov_e, ov_u,
                           (True, None, 0.0))
    np.testing.assert_array_equal(out, want)
    KS.tracking_kernel(np.array([4]), np.array([50.0]), np.array([45.0]), True, u, 0.0, 1.0, 0.0, 40.0, 0.03, ov_e,
                       ov_u, st, out)
    assert out[0] == 40.0 * u[2, 4]  # unlocked: the overhead table says P(track) = 0
