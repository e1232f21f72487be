"""Regression tests for three review findings in ``sounder``.

1. ``FastReceiver``: a period with a non-finite sample is reported once, not locked, and the loops
   coast through it (README, "The fast receiver"); lock is lost only after ``lost_after``
   consecutive misses, and chunked processing equals one-shot processing bit for bit.
2. ``fileio``: SigMF names with dots (``capture_3.4GHz.sigmf-meta``) keep their whole base name.
3. ``SounderConfig``: ``pn_seed`` reaches Gold codes (``gold()`` documents it: it selects the cyclic
   shift of ``u``); a non-default ``pn_mask`` with ``gold_index`` is a ``ConfigError`` (the family
   is built from the default m-sequence's pair, so another mask loses the Gold bound).

Streams are seeded (``numpy.random.default_rng``); comparisons are exact (no tolerance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sounder import ConfigError, SounderConfig, Transmitter, gold, mseq
from sounder.fileio import _sigmf_paths, open_iq, write_iq
from sounder.measurement import Measurement
from sounder.pn import default_mask
from sounder.rx_fast import FastReceiver

__all__: list[str] = []

CFG = SounderConfig()
P = CFG.period_samples
LAG = 777  # the stream starts this many samples into the code (acquisition is not at 0)


# ---- 1. FastReceiver and non-finite samples -------------------------------------------------------
def stream(n_periods: int, seed: int = 5) -> np.ndarray:
    """*n_periods* of the default waveform (x0.3) in complex AWGN of std 0.05 per component."""
    rng = np.random.default_rng(seed)
    n = n_periods * P
    x = (Transmitter(CFG).generate(n + LAG)[LAG:] * 0.3).astype(np.complex64)
    x += ((rng.standard_normal(n) + 1j * rng.standard_normal(n)) * 0.05).astype(np.complex64)
    return x


def run(x: np.ndarray, sizes: list[int] | None = None, **options) -> tuple[FastReceiver, list[Measurement]]:
    """Feed *x* in chunks of *sizes* (cycled; one chunk when ``None``)."""
    rx = FastReceiver(CFG, **options)
    sizes = sizes or [x.size]
    out: list[Measurement] = []
    pos, k = 0, 0
    while pos < x.size:
        out += rx.process(x[pos: pos + sizes[k % len(sizes)]])
        pos += sizes[k % len(sizes)]
        k += 1
    return rx, out


def records(ms: list[Measurement]) -> list[str]:
    """Exact, NaN-equal records (``repr`` of a float round-trips; ``nan == nan`` here)."""
    return [repr(m.to_dict()) for m in ms]


def assert_in_order(ms: list[Measurement]) -> None:
    assert [m.period for m in ms] == list(range(len(ms)))
    idx = [m.sample_index for m in ms]
    assert all(b > a for a, b in zip(idx, idx[1:])), f"sample_index goes back: {idx}"


def test_nan_sample_reports_its_period_once_and_keeps_lock():
    """One NaN in period 5 of 24: every period reported once, in order, at the sample indices of the
    clean stream (the loops coast); that one NaN and unlocked; no re-acquisition."""
    x = stream(24)
    x[6 * P + 1234] = np.nan
    rx, ms = run(x)
    _, clean = run(stream(24))
    assert_in_order(ms)
    assert [m.sample_index for m in ms] == [m.sample_index for m in clean]
    bad = [m for m in ms if np.isnan(m.power_db)]
    assert len(bad) == 1 and not bad[0].locked and rx.invalid_periods == 1
    assert bad[0].sample_index <= 6 * P + 1234 < bad[0].sample_index + P
    assert rx.acquisitions == 1
    first = next(i for i, m in enumerate(ms) if m.locked)
    assert all(m.locked for m in ms[first:] if m is not bad[0])


@pytest.mark.parametrize("sizes", [[2 * P], [P], [100_003], [7 * P + 5000], [1, 4096, 65_519, 250_000, 3]])
def test_nan_sample_chunked_equals_one_shot(sizes):
    x = stream(24)
    x[6 * P + 1234] = np.nan
    whole_rx, whole = run(x)
    part_rx, parts = run(x, sizes)
    assert records(parts) == records(whole)
    assert part_rx.invalid_periods == whole_rx.invalid_periods == 1


@pytest.mark.parametrize("lost_after", [1, 4])
def test_lock_lost_only_after_lost_after_invalid_periods(lost_after):
    """A NaN burst over periods 6..11: lock survives ``lost_after - 1`` of them, is lost at the next
    one (then searching), is re-acquired after the burst, and every period is reported once."""
    x = stream(24)
    start = LAG  # x[k*P - LAG] is the first code sample of a period
    x[6 * P - start: 12 * P - start] = np.nan
    rx, ms = run(x, lost_after=lost_after)
    assert_in_order(ms)
    assert rx.acquisitions == 2
    bad = [i for i, m in enumerate(ms) if np.isnan(m.power_db)]
    assert not any(ms[i].locked for i in bad)
    _, parts = run(x, [P // 2 + 17], lost_after=lost_after)
    assert records(parts) == records(ms)


def test_short_nan_burst_does_not_lose_lock():
    """NaN inside two periods (clear of the neighbours' filter margins), ``lost_after=4``: both
    reported invalid and coasted through, a single acquisition."""
    x = stream(16)
    x[6 * P - LAG + 2000: 8 * P - LAG - 2000] = np.nan
    rx, ms = run(x)
    assert_in_order(ms)
    assert rx.acquisitions == 1 and rx.invalid_periods == 2
    assert ms[-1].locked


@pytest.mark.parametrize("gap", [10, 20])
def test_nan_in_lead_samples_only_is_invalid(gap: int):
    """A burst ending *gap* samples before a code start reaches that period's lag -1 / early
    samples but not c(0): the period is still invalid (NaN, not locked, not re-timed on a NaN
    discriminator), and the loops coast on at the clean stream's sample indices."""
    x = stream(16)
    x[6 * P - LAG + 2000: 8 * P - LAG - gap] = np.nan
    rx, ms = run(x)
    _, clean = run(stream(16))
    assert [m.sample_index for m in ms] == [m.sample_index for m in clean]
    assert rx.acquisitions == 1 and rx.invalid_periods == 3
    for m in ms:
        assert np.isfinite(m.power_db) or (np.isnan(m.power_db) and not m.locked), m


# ---- 2. SigMF names with dots ------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["capture_3.4GHz.sigmf-meta", "capture_3.4GHz.sigmf-data", "capture_3.4GHz.sigmf",
                                  "capture_3.4GHz.SIGMF-META"])
def test_sigmf_paths_keep_dotted_base(tmp_path: Path, name: str):
    meta, data = _sigmf_paths(tmp_path / name)
    assert (meta.name, data.name) == ("capture_3.4GHz.sigmf-meta", "capture_3.4GHz.sigmf-data")
    assert meta.parent == data.parent == tmp_path


def test_sigmf_explicit_format_appends_to_base(tmp_path: Path):
    meta, data = _sigmf_paths(tmp_path / "capture_3.4GHz")
    assert (meta.name, data.name) == ("capture_3.4GHz.sigmf-meta", "capture_3.4GHz.sigmf-data")


def test_write_iq_dotted_sigmf_round_trip(tmp_path: Path):
    x = (np.random.default_rng(7).standard_normal(64) * (1 + 1j)).astype(np.complex64)
    path = tmp_path / "run.2024-05-01.sigmf-meta"
    data_path = write_iq(path, x, sample_rate_hz=2e6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.2024-05-01.sigmf-data", "run.2024-05-01.sigmf-meta"]
    assert data_path == tmp_path / "run.2024-05-01.sigmf-data"
    f = open_iq(path)
    assert f.sample_rate_hz == 2e6
    np.testing.assert_array_equal(f.read(), x)


# ---- 3. pn_seed / pn_mask with Gold codes -----------------------------------------------------------
def test_gold_uses_pn_seed():
    """``gold()``'s ``u`` is ``mseq(degree, mask, seed)``: the config's seed must reach it."""
    cfg = SounderConfig(gold_index=3, pn_seed=5)
    np.testing.assert_array_equal(cfg.bits(), gold(12, 3, seed=5))
    assert not np.array_equal(cfg.bits(), SounderConfig(gold_index=3).bits())
    # rover 0 transmits this configuration's m-sequence
    np.testing.assert_array_equal(SounderConfig(gold_index=0, pn_seed=5).bits(), SounderConfig(pn_seed=5).bits())


def test_gold_defaults_unchanged():
    """The default seed keeps AERPAW's sequence (rover 0) and the existing Gold codes."""
    np.testing.assert_array_equal(SounderConfig().bits(), mseq(12))
    np.testing.assert_array_equal(SounderConfig(gold_index=0).bits(), mseq(12))
    np.testing.assert_array_equal(SounderConfig(gold_index=7).bits(), gold(12, 7))
    np.testing.assert_array_equal(SounderConfig(gold_index=7, pn_mask=default_mask(12)).bits(), gold(12, 7))


def test_gold_with_other_mask_is_a_config_error():
    with pytest.raises(ConfigError, match="pn_mask"):
        SounderConfig(pn_degree=7, pn_mask=0x4E, gold_index=3)
    SounderConfig(pn_degree=7, pn_mask=0x4E)  # an m-sequence with its own mask stays allowed
