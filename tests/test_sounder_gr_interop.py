"""Interop with the real peer: Debian's GNU Radio 3.10, run as a separate process (tests/peers.py).

* PN: glfsr_source_b output and glfsr_mask() defaults against ``sounder.mseq`` / ``DEFAULT_MASKS``.
* RRC: firdes.root_raised_cosine against ``sounder.rrc_taps``.
* TX: AERPAW's TX flowgraph against ``sounder.Transmitter`` (relative error < 1e-3; no shift).
* RX: AERPAW's RX flowgraph fed with our TX output through the same impairments (attenuation,
  CFO, AWGN applied in numpy, written to a file): stage by stage on a clean input, and the
  per-period medians (power within 0.3 dB, quality within 1 dB) where GNU Radio is locked; both
  lose lock at 30 dB attenuation with a -5 kHz offset (AWGN sigma 0.03, i.e. -4 dB per sample).
* RX timing (neither chain has timing recovery): fractional sample delays and a +-20 ppm
  sample-clock offset, per period against GNU Radio on the same IQ.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sounder import SounderConfig, Transmitter, mseq, rrc_taps
from sounder.pn import DEFAULT_MASKS
from sounder.rx_aerpaw import AerpawReceiver
from tests.peers import run_gr
from tests.test_sounder_rx_aerpaw import periodic_waveform_at

pytestmark = pytest.mark.gnuradio

P = SounderConfig().period_samples
SIGMA = 0.03  # complex AWGN std: locked at 30 dB / 0 Hz, lost at 30 dB / -5 kHz in both chains

GR_PN = """
import json, sys
import numpy as np
from gnuradio import gr, blocks, digital
cases = json.loads(sys.argv[1])
out = {"masks": {d: int(digital.glfsr.glfsr_mask(d)) for d in range(2, 21)}, "bits": []}
for degree, mask, seed in cases:
    n = 2 * ((1 << degree) - 1) + 5
    tb = gr.top_block()
    src = digital.glfsr_source_b(degree, True, mask, seed)
    head = blocks.head(gr.sizeof_char, n)
    snk = blocks.vector_sink_b()
    tb.connect(src, head, snk)
    tb.run()
    out["bits"].append(list(snk.data()))
from gnuradio import filter
RRC_CASES = [(16, 2e6, 125e3, 0.99, 161), (1, 2e6, 125e3, 0.5, 40), (1, 2e6, 250e3, 1.0, 33),
             (2.5, 1e6, 1e5, 0.35, 101)]
out["rrc"] = [list(filter.firdes.root_raised_cosine(*a)) for a in RRC_CASES]
print(json.dumps(out))
"""

GR_TX = """
import sys
from gnuradio import gr, blocks, digital, filter
n, path = int(sys.argv[1]), sys.argv[2]
tb = gr.top_block()
src = digital.glfsr_source_b(12, True, 0, 1)
c2s = digital.chunks_to_symbols_bc((-1, 1), 1)
up = filter.interp_fir_filter_ccf(16, [1] + [0] * 15)
rrc = filter.fir_filter_ccf(1, filter.firdes.root_raised_cosine(16, 2e6, 125e3, 0.99, 161))
amp = blocks.multiply_const_cc(0.6)
tb.connect(src, c2s, up, rrc, amp, blocks.head(gr.sizeof_gr_complex, n), blocks.file_sink(gr.sizeof_gr_complex, path))
tb.run()
"""

GR_RX = """
import sys, time
import numpy as np
from gnuradio import gr, blocks, digital, filter

__all__: list[str] = []
tb = gr.top_block()
g = digital.glfsr_source_b(12, True, 0, 1)
snk = blocks.vector_sink_b()
tb.connect(g, blocks.head(gr.sizeof_char, 4095), snk)
tb.run()
chips = [complex(2.0 * b - 1.0) for b in snk.data()][::-1]
stages = sys.argv[1] == "stages"
for path in sys.argv[2:]:
    tb = gr.top_block()
    src = blocks.file_source(gr.sizeof_gr_complex, path, False)
    fll = digital.fll_band_edge_cc(16, 0.99, 33, 2 * np.pi / 16 / 100)
    rrc = filter.fir_filter_ccf(1, filter.firdes.root_raised_cosine(1, 2e6, 125e3, 0.99, 161))
    keep = blocks.keep_one_in_n(gr.sizeof_gr_complex, 16)
    costas = digital.costas_loop_cc(0.5, 2)
    corr = filter.fft_filter_ccc(1, chips)
    s2v = blocks.stream_to_vector(gr.sizeof_gr_complex, 4095)
    tb.connect(src, fll, rrc, keep, costas, corr, s2v, blocks.file_sink(gr.sizeof_gr_complex * 4095, path + ".vec"))
    if stages:
        tb.connect(keep, blocks.file_sink(gr.sizeof_gr_complex, path + ".keep"))
        tb.connect(costas, blocks.file_sink(gr.sizeof_gr_complex, path + ".costas"))
    t0 = time.perf_counter()
    tb.run()
    print(path, time.perf_counter() - t0)
"""


def aerpaw_formulas(vectors: np.ndarray, gain_rx_db: float = 30.0, with_peak: bool = False) -> np.ndarray:
    """AERPAW's per-vector formulas in plain numpy: rows of (power_db, quality_db[, peak index])."""
    out = []
    for v in vectors:
        arg = int(np.argmax(np.abs(v)))
        c = np.roll(v, 2 - arg)
        s = abs(c[1] + c[2] + c[3])
        row = (20 * np.log10(s) - gain_rx_db, 20 * np.log10(s) - 20 * np.log10(abs(np.mean(c[2000:3000]))))
        out.append(row + (arg,) if with_peak else row)
    return np.array(out)


def impair(x, rng, atten_db, cfo_hz, sigma):
    n = x.size
    y = x * 10 ** (-atten_db / 20) * np.exp(2j * np.pi * cfo_hz * np.arange(n) / 2e6)
    noise = (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)
    return (y + sigma * noise).astype(np.complex64)


def test_glfsr_vectors_masks_and_rrc_taps():
    cases = [(12, 0, 1), (12, 0, 0x5A5), (5, 0, 3), (7, 0x41, 5), (9, 0x110, 77), (10, 0, 1023), (16, 0, 1),
             (4, 0x3, 2), (11, 0x500, 9)]
    out = json.loads(run_gr(GR_PN, json.dumps(cases)).stdout)
    assert {int(d): m for d, m in out["masks"].items()} == DEFAULT_MASKS
    from sounder.pn import glfsr_bits

    for (degree, mask, seed), bits in zip(cases, out["bits"]):
        bits = np.array(bits, np.uint8)
        period = (1 << degree) - 1
        if mask == 0:
            np.testing.assert_array_equal(mseq(degree, seed=seed), bits[:period])
        np.testing.assert_array_equal(glfsr_bits(degree, mask or DEFAULT_MASKS[degree], seed, bits.size), bits)
    for args, gr_taps in zip([(16, 2e6, 125e3, 0.99, 161), (1, 2e6, 125e3, 0.5, 40), (1, 2e6, 250e3, 1.0, 33),
                              (2.5, 1e6, 1e5, 0.35, 101)], out["rrc"]):
        ours = rrc_taps(*args)
        assert ours.size == len(gr_taps)
        assert np.max(np.abs(ours - gr_taps)) <= 1e-6 * np.max(np.abs(ours))


def test_tx_chain_equals_gnuradio(tmp_path):
    n = 3 * P + 777
    path = tmp_path / "gr_tx.cf32"
    run_gr(GR_TX, str(n), str(path))
    gr_iq = np.fromfile(path, np.complex64)
    ours = Transmitter().generate(n)
    assert gr_iq.size == n
    rel = np.max(np.abs(gr_iq - ours)) / np.max(np.abs(gr_iq))
    assert rel < 1e-3  # measured: 2e-7 (float32 rounding), no shift needed


def test_rx_stages_equal_gnuradio_on_clean_input(tmp_path):
    x = Transmitter().generate(4 * P)
    path = tmp_path / "clean.cf32"
    x.tofile(path)
    run_gr(GR_RX, "stages", str(path))
    rx = AerpawReceiver()
    dec, _ = rx._run_front(np.concatenate([np.zeros(33, np.complex64), x[:-33]]))
    gr_costas = np.fromfile(str(path) + ".costas", np.complex64)
    assert gr_costas.size == dec.size == 4 * P // 16
    assert np.max(np.abs(gr_costas - dec)) / np.max(np.abs(gr_costas)) < 1e-3
    gr_vec = np.fromfile(str(path) + ".vec", np.complex64).reshape(-1, 4095)
    ours = AerpawReceiver().process(x)
    gr_meas = aerpaw_formulas(gr_vec)
    assert gr_vec.shape[0] >= 3
    for k, (p, q) in enumerate(gr_meas):
        assert ours[k].power_db == pytest.approx(p, abs=1e-3)
        assert ours[k].quality_db == pytest.approx(q, abs=1e-3)
    assert gr_meas[1:, 0] == pytest.approx(37.786, abs=0.01)
    assert gr_meas[1:, 1] == pytest.approx(72.221, abs=0.01)


CONDITIONS = [(0.0, 0.0), (10.0, 5000.0), (20.0, -2000.0), (30.0, 0.0), (30.0, -5000.0)]


def test_rx_chain_matches_gnuradio_and_loses_lock_where_it_does(tmp_path, rng):
    n_periods = 16
    x = Transmitter().generate(n_periods * P)
    paths = []
    for atten_db, cfo_hz in CONDITIONS:
        path = tmp_path / f"rx_{atten_db:g}_{cfo_hz:g}.cf32"
        impair(x, rng, atten_db, cfo_hz, SIGMA).tofile(path)
        paths.append(path)
    run_gr(GR_RX, "vectors", *map(str, paths))
    skip = 3  # let both chains' loops settle
    for (atten_db, cfo_hz), path in zip(CONDITIONS, paths):
        gr_meas = aerpaw_formulas(np.fromfile(str(path) + ".vec", np.complex64).reshape(-1, 4095))[skip:]
        ours = AerpawReceiver().process(np.fromfile(path, np.complex64))[skip: skip + gr_meas.shape[0]]
        mine = np.array([(m.power_db, m.quality_db) for m in ours])
        gr_locked = np.median(gr_meas[:, 1]) > 60.0
        if (atten_db, cfo_hz) == (30.0, -5000.0):
            assert not gr_locked, "GNU Radio was expected to lose lock here"
            assert not any(m.locked for m in ours)
            assert np.median(mine[:, 1]) < 55.0 and np.median(mine[:, 0]) < 37.8 - atten_db - 10
            continue
        assert gr_locked, f"GNU Radio lost lock at {atten_db} dB / {cfo_hz} Hz"
        assert all(m.locked for m in ours)
        assert abs(np.median(mine[:, 0]) - np.median(gr_meas[:, 0])) < 0.3
        assert abs(np.median(mine[:, 1]) - np.median(gr_meas[:, 1])) < 1.0
        assert abs(np.median(mine[:, 0]) - (37.786 - atten_db)) < 0.5


def test_rx_timing_offsets_match_gnuradio(tmp_path):
    # Fractional delays (in 2 MS/s samples) and the receiver's sample clock 20 ppm fast or slow
    # (its sample n is the TX waveform at n / (1 + ppm*1e-6)): 14 periods drift 18.3 samples.
    n_periods = 14
    cases = {"delay_4.75": np.arange(n_periods * P) - 4.75, "delay_11.25": np.arange(n_periods * P) - 11.25,
             "ppm_+20": np.arange(n_periods * P) / (1 + 20e-6), "ppm_-20": np.arange(n_periods * P) / (1 - 20e-6)}
    paths = []
    for name, t in cases.items():
        path = tmp_path / f"{name}.cf32"
        periodic_waveform_at(t).tofile(path)
        paths.append(path)
    run_gr(GR_RX, "vectors", *map(str, paths))
    for name, path in zip(cases, paths):
        gr_meas = aerpaw_formulas(np.fromfile(str(path) + ".vec", np.complex64).reshape(-1, 4095), with_peak=True)
        ours = AerpawReceiver().process(np.fromfile(path, np.complex64))
        k = min(len(ours), gr_meas.shape[0])
        assert k >= n_periods - 1, name
        for m, (p_db, q_db, arg) in zip(ours[1:k], gr_meas[1:k]):
            assert m.locked, name
            assert m.power_db == pytest.approx(p_db, abs=0.01), name  # clean input: measured < 1e-3 dB
            assert m.quality_db == pytest.approx(q_db, abs=0.1), name
            assert m.power_db == pytest.approx(37.786, abs=0.06), name  # no loss without timing recovery
        peaks_ours = np.array([m.delay_chips for m in ours[1:k]])
        if name.startswith("ppm"):
            # the peak walks one chip, later for a fast receiver clock, in both chains
            sign = 1.0 if "+" in name else -1.0
            assert peaks_ours[-1] - peaks_ours[0] == sign, name
            assert gr_meas[k - 1, 2] - gr_meas[1, 2] == sign, name
        else:
            np.testing.assert_array_equal(peaks_ours, gr_meas[1:k, 2])
