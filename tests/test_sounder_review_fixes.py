"""Regression tests for review findings in ``sounder`` (sections 1-3, then 4-10 of a second review).

1. ``FastReceiver``: a period with a non-finite sample is reported once, not locked, and the loops
   coast through it (README, "The fast receiver"); lock is lost only after ``lost_after``
   consecutive misses, and chunked processing equals one-shot processing bit for bit.
2. ``fileio``: SigMF names with dots (``capture_3.4GHz.sigmf-meta``) keep their whole base name.
3. ``SounderConfig``: ``pn_seed`` reaches Gold codes (``gold()`` documents it: it selects the cyclic
   shift of ``u``); a non-default ``pn_mask`` with ``gold_index`` is a ``ConfigError`` (the family
   is built from the default m-sequence's pair, so another mask loses the Gold bound).
4. ``AerpawReceiver``: a non-finite sample enters the loops as 0; the periods whose correlator vector
   depends on it read NaN (``invalid_periods``), later ones recover; chunking does not matter.
5. ``FastReceiver`` acquisition: the finiteness check covers exactly the samples the search reads.
6. ``FastReceiver`` acquisition: no period-long hole in the timeline after a detection.
7. Non-numeric, non-finite or other-mode options are ``ConfigError`` naming the option.
8. ``foxhunt rx --sample-rate 0`` and ``--in <directory>`` exit 2 with an error line.
9. ``IqWriter.write``: int16 pairs to cf32 are converted, flat int16 counts samples, other arrays
   are ``InputError``.

Streams are seeded (``numpy.random.default_rng``); comparisons are exact (no tolerance) except the
AERPAW recovery test of section 4, which states its loop-transient tolerance.
"""

from __future__ import annotations

from pathlib import Path

import math

import numpy as np
import pytest

from sounder import ConfigError, InputError, Receiver, SounderConfig, Transmitter, gold, mseq
from sounder.cli import rx_main
from sounder.convert import fc32_to_sc16, sc16_to_fc32
from sounder.fileio import IqWriter, _sigmf_paths, open_iq, read_iq, write_iq
from sounder.measurement import Measurement
from sounder.pn import default_mask
from sounder.rx_aerpaw import AerpawReceiver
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
    return rx, feed(rx, x, sizes)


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


# ---- 4. AerpawReceiver and non-finite samples --------------------------------------------------------
AER_CFG = SounderConfig(sps=4, ntaps=41)  # 16380-sample periods: chunks of one sample stay quick


def aerpaw_stream(cfg: SounderConfig, n_periods: int, seed: int = 0) -> np.ndarray:
    """The waveform 10 dB down, 1.5 kHz off, 12345 samples into the code, AWGN of std 0.01."""
    p = cfg.period_samples
    rng = np.random.default_rng(seed)
    x = Transmitter(cfg).generate(n_periods * p + 12345)[12345:]
    t = np.arange(x.size) / cfg.sample_rate_hz
    y = x * 10 ** (-10 / 20) * np.exp(2j * np.pi * 1500.0 * t)
    y += 0.01 * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size)) / np.sqrt(2)
    return y.astype(np.complex64)


def feed(rx, x: np.ndarray, sizes: list[int] | None = None) -> list[Measurement]:
    """Feed *x* to *rx* in chunks of *sizes* (cycled; one chunk when ``None``)."""
    sizes = sizes or [x.size]
    out: list[Measurement] = []
    pos, k = 0, 0
    while pos < x.size:
        out += rx.process(x[pos: pos + sizes[k % len(sizes)]])
        pos += sizes[k % len(sizes)]
        k += 1
    return out


def expected_invalid(cfg: SounderConfig, indices, fll_filter_size: int = 33) -> set[int]:
    """The periods whose correlator vector reads input samples *indices* (worked out here, not
    taken from the receiver): the FLL delays by ``fll_filter_size`` samples, the RRC spreads over
    ``ntaps``, the kept samples are ``sps-1, 2*sps-1, ...`` and vector ``k`` correlates kept
    samples ``k*n - (n-1) .. k*n + n - 1``."""
    s = np.asarray(indices, dtype=np.int64)
    sps, n = cfg.sps, cfg.n_chips
    j_lo = -(-(s + fll_filter_size + 1) // sps) - 1
    j_hi = (s + fll_filter_size + cfg.ntaps) // sps - 1
    return {k for a, b in zip((j_lo // n).tolist(), ((j_hi + n - 1) // n).tolist()) for k in range(a, b + 1)}


@pytest.mark.parametrize("where", ["one", "burst", "inf"])
def test_aerpaw_nan_invalidates_its_periods_and_the_stream_recovers(where: str):
    """Default waveform, 12 periods. One NaN (period 3), a 600-sample NaN burst across the 6th
    period boundary (and a chunk boundary: the stream is fed in periods), or one inf: exactly the
    periods whose correlator vector depends on them read NaN, not locked, no CIR, counted; every
    other period reads as the clean stream does, within the loops' transient: power 0.01 dB,
    quality 0.1 dB, cfo 2 Hz, same ``locked`` (measured: 7e-7 dB, 2e-5 dB, 0.034 Hz at most)."""
    cfg = SounderConfig()
    p = cfg.period_samples
    x = aerpaw_stream(cfg, 12)
    clean = feed(AerpawReceiver(cfg, return_cir=True), x, [p])
    bad_at = {"one": [3 * p + 1000], "burst": list(range(6 * p - 300, 6 * p + 300)), "inf": [2 * p + 5]}[where]
    y = x.copy()
    y[bad_at] = np.inf if where == "inf" else np.nan
    rx = AerpawReceiver(cfg, return_cir=True)
    ms = feed(rx, y, [p])
    invalid = {m.period for m in ms if math.isnan(m.power_db)}
    assert invalid == expected_invalid(cfg, bad_at) and rx.invalid_periods == len(invalid)
    assert len(invalid) == {"one": 2, "burst": 3, "inf": 2}[where]  # a vector also reads the previous n-1
    assert [m.period for m in ms] == list(range(12)) == [m.period for m in clean]
    for m, c in zip(ms, clean):
        assert m.sample_index == c.sample_index
        if m.period in invalid:
            assert math.isnan(m.quality_db) and math.isnan(m.snr_db) and not m.locked and m.cir is None
            continue
        assert abs(m.power_db - c.power_db) <= 0.01, (m, c)
        assert abs(m.quality_db - c.quality_db) <= 0.1, (m, c)
        assert abs(m.cfo_hz - c.cfo_hz) <= 2.0, (m, c)
        assert m.locked == c.locked and np.isfinite(m.power_db) and m.cir is not None
    assert ms[-1].locked and max(invalid) < 11
    assert np.isnan(x).sum() == 0  # the caller's array is not modified (y was the copy)


def test_aerpaw_nan_marks_exactly_the_dependent_periods():
    """With both loops off the chain is linear and time-invariant, so the periods a sample reaches
    are visible: replacing it by a large finite value changes exactly the periods a NaN there
    makes invalid, and every other period equals the clean run bit for bit."""
    cfg = AER_CFG
    p = cfg.period_samples
    x = aerpaw_stream(cfg, 6)
    opts = dict(fll_bw=0.0, costas_bw=0.0)
    clean = AerpawReceiver(cfg, **opts).process(x)
    for s in (0, 7, p - 40, p - 1, 2 * p + 3, 3 * p + p // 2, 6 * p - 200):
        big = x.copy()
        big[s] = 1e3
        bumped = AerpawReceiver(cfg, **opts).process(big)
        changed = {c.period for c, b in zip(clean, bumped)
                   if (c.power_db, c.quality_db, c.snr_db) != (b.power_db, b.quality_db, b.snr_db)}
        y = x.copy()
        y[s] = np.nan
        rx = AerpawReceiver(cfg, **opts)
        ms = rx.process(y)
        invalid = {m.period for m in ms if math.isnan(m.power_db)}
        assert invalid == changed == expected_invalid(cfg, [s]) & set(range(len(ms))), s
        assert rx.invalid_periods == len(invalid)
        assert records([m for m in ms if m.period not in invalid]) == \
            records([c for c in clean if c.period not in invalid])


@pytest.mark.parametrize("sizes", [[1], [7], [4099], "random"])
def test_aerpaw_nan_chunked_equals_one_shot(sizes):
    """NaN at one sample and a burst across a period boundary: chunked output equals one-shot
    output bit for bit (NaN equal), ``invalid_periods`` included."""
    cfg = AER_CFG
    p = cfg.period_samples
    x = aerpaw_stream(cfg, 8, seed=3)
    x[p + 777] = np.nan
    x[4 * p - 50: 4 * p + 60] = np.nan
    if sizes == "random":
        sizes = np.random.default_rng(11).integers(1, 3 * p, 40).tolist()
    whole_rx = AerpawReceiver(cfg)
    whole = whole_rx.process(x)
    part_rx = AerpawReceiver(cfg)
    parts = feed(part_rx, x, sizes)
    assert len(whole) == 8 and whole[-1].locked and whole[-2].locked  # recovered
    invalid = {m.period for m in whole if math.isnan(m.power_db)}
    assert invalid == expected_invalid(cfg, [p + 777, *range(4 * p - 50, 4 * p + 60)]) == {1, 2, 3, 4, 5}
    assert records(parts) == records(whole)
    assert part_rx.invalid_periods == whole_rx.invalid_periods == 5


# ---- 5. FastReceiver: the acquisition's finiteness check -------------------------------------------
def noise(n_periods: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = n_periods * P
    return (0.01 * (rng.standard_normal(n) + 1j * rng.standard_normal(n))).astype(np.complex64)


def test_search_nan_in_period_1_leaves_period_0_valid():
    """Noise only (searching throughout; block ``k`` is searched at chip phase ``0`` or ``sps/2``
    alternately, reading ``x[k*P + phase - offset :][: pre + post]``). A NaN that only block 1
    reads (its middle, or the first sample after block 0's last) leaves block 0 valid and equal to
    the NaN-free run; one just before block 1's first read invalidates block 0 alone."""
    x = noise(6)
    _, clean = run(x)
    eng = FastReceiver(CFG)._engine
    length = eng.pre + eng.post
    first0 = -eng.design.offset  # block 0, phase 0
    first1 = P + CFG.sps // 2 - eng.design.offset  # block 1, phase sps/2
    for s, bad in ((P + P // 2, 1), (first0 + length, 1), (first1 - 1, 0)):
        y = x.copy()
        y[s] = np.nan
        rx, ms = run(y)
        assert rx.invalid_periods == 1, s
        assert [i for i, m in enumerate(ms) if np.isnan(m.power_db)] == [bad], s
        assert records(ms[:bad] + ms[bad + 1:]) == records(clean[:bad] + clean[bad + 1:])


# ---- 6. FastReceiver: the period an acquisition spends (documented, kept) ----------------------------
def late_signal(lag: int, noise_periods: float = 1.3, n_periods: int = 6, seed: int = 0) -> np.ndarray:
    """Noise, then from ``noise_periods`` on the waveform x0.1 (code starts at ``k*P - lag``)."""
    rng = np.random.default_rng(seed)
    x = Transmitter(CFG).generate(n_periods * P + lag)[lag:] * 0.1
    x = x + 0.02 * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    k = int(noise_periods * P)
    x[:k] = 0.02 * (rng.standard_normal(k) + 1j * rng.standard_normal(k))
    return x.astype(np.complex64)


def test_an_acquisition_reports_no_biased_reading_of_the_detecting_block():
    """The signal appears mid-block 1 and is detected there. Lag 777 (a reviewer's case): the
    first tracked period starts 777 samples before block 2, so the code period that lay mostly
    in the detecting block is not reported: one period is missing from the timeline. Reporting
    it was tried: the search's reading there (at the detected bin, before the carrier is refined)
    is 0-4 dB low, and six IQ missions' mean final error went from 7.6 to 11.0 m, so the
    receiver keeps the hole, and the README says so. Lag 3P/4: the first tracked period starts a
    quarter period into the detecting block and stands for it. Either way the reports are in
    order, every locked one is a tracked period, and chunked equals one-shot bit for bit."""
    for lag in (777, 3 * P // 4):
        rx, ms = run(late_signal(lag))
        assert rx.acquisitions == 1
        assert_in_order(ms)
        first = next(i for i, m in enumerate(ms) if m.locked)
        tracked, before = ms[first], ms[first - 1]
        assert not before.locked and before.sample_index % P == 0  # a search block's report
        gap = tracked.sample_index - before.sample_index
        if lag < P // 2:
            assert 1.5 * P < gap < 2 * P, lag  # the detecting block's period is not reported
        else:
            assert P < gap < 1.5 * P, lag
        assert all(m.locked for m in ms[first:])
        for sizes in ([P // 2 + 17], [100_003], [1, 4096, 65_519, 250_000, 3]):
            assert records(run(late_signal(lag), sizes)[1]) == records(ms), (lag, sizes)


# ---- 7. options: type, range, mode ------------------------------------------------------------------
@pytest.mark.parametrize("mode, options, name", [
    ("fast", {"gain_rx_db": "30"}, "gain_rx_db"), ("fast", {"gain_rx_db": None}, "gain_rx_db"),
    ("fast", {"pfa": "0.001"}, "pfa"), ("fast", {"max_cfo_hz": "12e3"}, "max_cfo_hz"),
    ("fast", {"fll_gain": "0.3"}, "fll_gain"), ("fast", {"track_threshold_db": None}, "track_threshold_db"),
    ("aerpaw", {"gain_rx_db": None}, "gain_rx_db"), ("aerpaw", {"costas_bw": "0.5"}, "costas_bw"),
    ("aerpaw", {"fll_bw": "0.01"}, "fll_bw"), ("aerpaw", {"lock_threshold_db": "20"}, "lock_threshold_db"),
    ("aerpaw", {"lock_threshold_db": float("nan")}, "lock_threshold_db"),
    ("aerpaw", {"lock_threshold_db": float("inf")}, "lock_threshold_db"),
    ("fast", {"lock_threshold_db": 20.0}, "lock_threshold_db"), ("aerpaw", {"pfa": 1e-3}, "pfa"),
])
def test_bad_option_is_a_config_error_naming_it(mode, options, name):
    with pytest.raises(ConfigError, match=name):
        Receiver(mode=mode, **options)


def test_numeric_options_of_any_real_type_still_accepted_and_bool_refused():
    """numpy scalars and ints are numbers; a bool is not (``gain_rx_db=True`` was read as 1 dB)."""
    Receiver(mode="aerpaw", gain_rx_db=np.float32(30), lock_threshold_db=25, costas_bw=np.float64(0.5))
    Receiver(mode="fast", gain_rx_db=30, pfa=np.float64(1e-3), lost_after=np.int64(3))
    for mode in ("fast", "aerpaw"):
        with pytest.raises(ConfigError, match="gain_rx_db"):
            Receiver(mode=mode, gain_rx_db=True)


# ---- 8. the rx command line ----------------------------------------------------------------------------
def test_rx_sample_rate_zero_is_an_error(tmp_path: Path, capsys):
    path = tmp_path / "a.cf32"
    write_iq(path, Transmitter().generate(2 * P))
    assert rx_main(["--in", str(path), "--sample-rate", "0", "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "foxhunt rx: error:" in captured.err and "--sample-rate" in captured.err


def test_rx_input_directory_is_an_error(tmp_path: Path, capsys):
    folder = tmp_path / "adir.cf32"
    folder.mkdir()
    with pytest.raises(InputError, match="directory"):
        open_iq(folder)
    assert rx_main(["--in", str(folder)]) == 2
    assert "foxhunt rx: error:" in capsys.readouterr().err


# ---- 9. IqWriter.write: what each format accepts --------------------------------------------------------
def test_writer_converts_between_sample_types(tmp_path: Path):
    """int16 pairs into cf32 go through ``sc16_to_fc32`` (they were cast to garbage ``<c8``);
    complex into sc16 through ``fc32_to_sc16`` (as before); complex128 is accepted."""
    s16 = Transmitter().generate_sc16(1000)
    path = write_iq(tmp_path / "w.cf32", s16)
    got = read_iq(path)
    assert got.size == 1000 and np.array_equal(got, sc16_to_fc32(s16))
    x = Transmitter().generate(1000).astype(np.complex128)
    with IqWriter(tmp_path / "w.sc16") as w:
        w.write(x)
    assert w.samples_written == 1000
    assert np.array_equal(open_iq(tmp_path / "w.sc16").raw, fc32_to_sc16(x))


def test_writer_flat_int16_counts_samples(tmp_path: Path):
    """Flat interleaved int16 (``sc16_to_fc32``'s other layout) is ``n`` samples, not ``2n``."""
    s16 = Transmitter().generate_sc16(1000)
    with IqWriter(tmp_path / "w.sc16") as w:
        w.write(s16.reshape(-1))
        w.write(s16)
    assert w.samples_written == 2000
    assert np.array_equal(open_iq(tmp_path / "w.sc16").raw, np.concatenate([s16, s16]))


BAD_ARRAYS = {"float64": np.zeros(10), "float32-pairs": np.zeros((5, 2), np.float32),
              "int32-pairs": np.zeros((5, 2), np.int32), "int16-3cols": np.zeros((3, 3), np.int16),
              "int16-odd": np.zeros(7, np.int16), "complex-2d": np.zeros((2, 2), np.complex64)}
# (sc16 already refused float32 pairs, int32 pairs and 2-D complex, in the converter: not listed)
BAD_CASES = [(e, k) for e in ("cf32", "sc16") for k in BAD_ARRAYS
             if not (e == "sc16" and k in ("float32-pairs", "int32-pairs", "complex-2d"))]


@pytest.mark.parametrize("ext, kind", BAD_CASES, ids=[f"{k}-{e}" for e, k in BAD_CASES])
def test_writer_refuses_other_arrays(tmp_path: Path, ext: str, kind: str):
    """Anything but 1-D complex or int16 I/Q is an InputError naming the dtype; nothing written."""
    bad = BAD_ARRAYS[kind]
    with IqWriter(tmp_path / f"w.{ext}") as w:
        with pytest.raises(InputError, match=str(bad.dtype)):
            w.write(bad)
    assert w.samples_written == 0 and (tmp_path / f"w.{ext}").stat().st_size == 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("big", [1e20, 3e38])
def test_aerpaw_a_huge_finite_sample_does_not_hang_the_loops(big: float):
    """A finite sample of 1e20 or more overflowed the FLL's float32 error to inf and its phase to
    inf or 1e38, where GNU Radio's phase-wrap loop (subtract 2*pi until within +-2*pi) never
    ends: ``process`` hung. Now an overflowed loop error is no correction and a phase beyond
    +-64*pi is reduced with fmod. The kick still drives the FLL to its frequency limit, as it
    would GNU Radio's; it pulls back in (measured: locked again after 14 and 29 periods), so
    every period is reported and the last five read as the clean stream (power 0.05 dB)."""
    cfg = SounderConfig()
    p = cfg.period_samples
    x = aerpaw_stream(cfg, 40)
    clean = feed(AerpawReceiver(cfg), x, [p])
    y = x.copy()
    y[3 * p + 1000] = np.complex64(big)
    ms = feed(AerpawReceiver(cfg), y, [p])
    assert [m.period for m in ms] == list(range(40))
    for m, c in zip(ms[-5:], clean[-5:]):
        assert m.locked and c.locked and abs(m.power_db - c.power_db) <= 0.05, (m, c)


def test_aerpaw_phase_wrap_matches_gnuradio_inside_its_range_and_ends_outside():
    from sounder._kernels_aerpaw import phase_wrap

    two_pi = np.float32(2 * math.pi)

    def gnuradio(phase):  # control_loop::phase_wrap, in float32
        phase = np.float32(phase)
        while phase > two_pi:
            phase = np.float32(phase - two_pi)
        while phase < -two_pi:
            phase = np.float32(phase + two_pi)
        return phase

    rng = np.random.default_rng(3)
    for phase in np.concatenate([rng.uniform(-190, 190, 2000), [0.0, 2 * math.pi, -2 * math.pi, 201.0]]):
        assert phase_wrap(np.float32(phase)) == gnuradio(phase), phase
    for phase in (1e20, -3e38, np.inf, -np.inf, np.nan):
        wrapped = phase_wrap(np.float32(phase))
        assert -two_pi <= wrapped <= two_pi
