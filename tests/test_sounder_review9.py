"""Review 9 of the sounder: strict JSON with a non-finite CIR and in the figures' medians, the
aerpaw receiver's SNR for Gold codes, the fast receiver's carrier range at low sample rates,
SigMF archives, a closed stdout, and SounderConfig's checks of Gold degree and number types."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

import sounder
from sounder import Receiver, SounderConfig, Transmitter
from sounder.cli import rx_main
from sounder.errors import ConfigError, InputError
from sounder.fileio import open_iq, write_iq

__all__: list[str] = []

P = SounderConfig().period_samples


def _strict(text: str):
    """json.loads that refuses NaN / Infinity (the tokens that are not JSON)."""
    def refuse(token):
        raise ValueError(f"not JSON: {token}")
    return json.loads(text, parse_constant=refuse)


# ---- 1. rx --json --cir: a non-finite CIR entry is null --------------------------------------------
def test_rx_json_cir_with_overflowed_period_is_strict_json(tmp_path, capsys):
    x = Transmitter().generate(2 * P + 100)
    x[P + 5000] = 3e38  # finite in float32, but the correlator overflows: inf/NaN in that CIR
    path = tmp_path / "huge.cf32"
    write_iq(path, x)
    assert rx_main(["--in", str(path), "--mode", "aerpaw", "--json", "--cir"]) == 0
    records = [_strict(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["period"] for r in records] == [0, 1]
    assert all(len(r["cir_re"]) == len(r["cir_im"]) == 4095 for r in records)
    hit = records[1]
    assert any(v is None for v in hit["cir_re"] + hit["cir_im"])
    # finite entries are left as they are (floats), a clean period has no null at all
    assert all(isinstance(v, float) for v in records[0]["cir_re"] + records[0]["cir_im"])


# ---- 2. figures --json: NaN medians are null --------------------------------------------------------
def test_figures_json_turns_nan_into_null(tmp_path, capsys, monkeypatch):
    import sounder.figures as figures

    nan = float("nan")

    def sweep(attenuations_db, periods, rng, config=SounderConfig()):
        rec = {"power_db": [1.0, nan], "quality_db": [2.0, nan], "snr_db": [float("inf"), nan],
               "locked_fraction": [1.0, nan]}
        return {"attenuation_db": [0.0, 5.0], "noise_db": -40.0, "fast": dict(rec), "aerpaw": dict(rec)}

    monkeypatch.setattr(figures, "level_sweep", sweep)
    monkeypatch.setattr(figures, "_plot", lambda levels, out_dir, config: [])
    assert figures.main(["--out", str(tmp_path), "--json"]) == 0
    data = _strict(capsys.readouterr().out)
    assert data["fast"]["power_db"] == [1.0, None]
    assert data["aerpaw"]["snr_db"] == [None, None]


# ---- 3. the aerpaw receiver's snr_db for Gold codes -------------------------------------------------
def _last_snr(config: SounderConfig, esn0_db: float | None, delay: int, seed: int) -> float:
    p = config.period_samples
    x = Transmitter(config).generate(4 * p + 16)[16 - delay: 16 - delay + 4 * p]
    if esn0_db is not None:
        rng = np.random.default_rng(seed)
        ptx = np.mean(np.abs(x[p:]) ** 2)
        sigma = np.sqrt(ptx * config.sps / 10 ** (esn0_db / 10) / 2)
        x = x + sigma * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    return Receiver(config, mode="aerpaw").process(x.astype(np.complex64))[-1].snr_db


# on the chip, half a chip late (the AERPAW chain, without timing recovery, loses the m-sequence
# there at 10 dB too), 14 samples late
@pytest.mark.parametrize("delay, esn0", [(0, 10.0), (0, 20.0), (8, 20.0), (14, 10.0)])
def test_aerpaw_snr_of_a_gold_code_reads_like_the_m_sequence(delay, esn0):
    gold, mseq = SounderConfig(gold_index=5), SounderConfig()
    # a clean Gold channel read ~0.5 dB (its sidelobes, mean square ~N*amp^2, counted as noise)
    assert _last_snr(gold, None, delay, 0) > 40.0
    g, m = _last_snr(gold, esn0, delay, 1), _last_snr(mseq, esn0, delay, 1)
    assert abs(g - m) < 1.0, (g, m)
    assert esn0 - 3.0 < g < esn0 + 1.0, g


def test_aerpaw_snr_m_sequence_keeps_the_old_formula():
    from sounder.rx_aerpaw import AerpawReceiver, is_m_sequence

    assert is_m_sequence(SounderConfig().chips()) and is_m_sequence(SounderConfig(gold_index=1).chips())
    assert not is_m_sequence(SounderConfig(gold_index=5).chips())
    assert AerpawReceiver(SounderConfig())._sidelobes is None  # pw - amp^2, bit for bit as before
    assert AerpawReceiver(SounderConfig(gold_index=5))._sidelobes is not None


# ---- 4. the fast receiver below 768 kS/s ------------------------------------------------------------
def test_fast_default_carrier_range_follows_the_chip_rate(tmp_path, capsys):
    from sounder.rx_fast import FastReceiver

    assert FastReceiver().max_cfo_hz == 12e3  # unchanged at the default rates
    assert FastReceiver(SounderConfig(sample_rate_hz=1e6)).max_cfo_hz == 12e3
    low = SounderConfig(sample_rate_hz=5e5)
    assert FastReceiver(low).max_cfo_hz == pytest.approx(0.95 * low.chip_rate_hz / 4)
    ms = Receiver(low).process(Transmitter(low).generate(3 * low.period_samples))
    assert ms and ms[-1].locked
    path = tmp_path / "half.sigmf-meta"
    write_iq(path, Transmitter(low).generate(3 * low.period_samples), sample_rate_hz=5e5)
    assert rx_main(["--in", str(path), "--json"]) == 0
    assert [_strict(line)["locked"] for line in capsys.readouterr().out.splitlines()][-1] is True
    with pytest.raises(ConfigError, match=r"chip_rate/4 = 7812\.5 Hz"):
        FastReceiver(low, max_cfo_hz=8e3)
    assert rx_main(["--in", str(path), "--max-cfo", "8000"]) == 2
    assert "7812.5 Hz" in capsys.readouterr().err
    assert rx_main(["--in", str(path), "--max-cfo", "5000", "--json"]) == 0
    capsys.readouterr()
    assert rx_main(["--in", str(path), "--max-cfo", "5000", "--mode", "aerpaw"]) == 2
    assert "--max-cfo" in capsys.readouterr().err


# ---- 5. SigMF archives ------------------------------------------------------------------------------
@pytest.mark.parametrize("datatype", ["cf32", "sc16"])
def test_sigmf_archive_is_read_in_place(tmp_path, datatype):
    from sigmf import sigmffile

    x = Transmitter().generate(5000)
    write_iq(tmp_path / "pair.sigmf-meta", x, sample_rate_hz=2e6, center_freq_hz=3.4e9, sigmf_datatype=datatype)
    sigmffile.fromfile(str(tmp_path / "pair.sigmf-meta")).archive(str(tmp_path / "rec"))
    archive = tmp_path / "rec.sigmf"
    assert archive.is_file() and not (tmp_path / "rec.sigmf-meta").exists()
    iq = open_iq(archive)
    assert isinstance(iq.raw, np.memmap)  # mapped from the tar, not loaded
    assert (len(iq), iq.sample_rate_hz, iq.center_freq_hz, iq.format) == (5000, 2e6, 3.4e9, "sigmf")
    ref = open_iq(tmp_path / "pair.sigmf-meta").read()
    np.testing.assert_array_equal(iq.read(), ref)
    np.testing.assert_array_equal(np.concatenate(list(iq.chunks(777))), ref)


def test_sigmf_archive_unreadable_kinds_are_input_errors(tmp_path):
    x = Transmitter().generate(100)
    write_iq(tmp_path / "a.sigmf-meta", x, sample_rate_hz=2e6)
    write_iq(tmp_path / "b.sigmf-meta", x, sample_rate_hz=2e6)
    with tarfile.open(tmp_path / "gz.sigmf", "w:gz") as tar:
        tar.add(tmp_path / "a.sigmf-meta", "a/a.sigmf-meta")
        tar.add(tmp_path / "a.sigmf-data", "a/a.sigmf-data")
    with pytest.raises(InputError, match="compressed archives are not supported.*tar -xf"):
        open_iq(tmp_path / "gz.sigmf")
    with tarfile.open(tmp_path / "two.sigmf", "w") as tar:
        for name in ("a", "b"):
            tar.add(tmp_path / f"{name}.sigmf-meta", f"x/{name}.sigmf-meta")
            tar.add(tmp_path / f"{name}.sigmf-data", f"x/{name}.sigmf-data")
    with pytest.raises(InputError, match="2 recordings.*tar -xf"):
        open_iq(tmp_path / "two.sigmf")
    (tmp_path / "junk.sigmf").write_bytes(b"not a tar" * 100)
    with pytest.raises(InputError, match="junk.sigmf"):
        open_iq(tmp_path / "junk.sigmf")
    # NAME.sigmf that is no file still names the pair NAME.sigmf-meta / NAME.sigmf-data
    assert len(open_iq(tmp_path / "a.sigmf")) == 100


# ---- 6. a closed stdout, SounderConfig's checks, pn's docstring -------------------------------------
def _run_with_closed_stdout(args: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(Path(sounder.__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, "-m", "sounder", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env)
    proc.stdout.close()  # the reader is gone before the first line (`| head -0`)
    err = proc.stderr.read().decode()
    proc.stderr.close()
    return subprocess.CompletedProcess(args, proc.wait(timeout=120), "", err)


@pytest.mark.parametrize("case", ["rx-json", "rx-text", "tx-json"])
def test_closed_stdout_exits_quietly_with_status_0(tmp_path, case):
    path = tmp_path / "r.cf32"
    write_iq(path, Transmitter().generate(3 * P))  # 3 periods: both receivers print
    args = {"rx-json": ["rx", "--in", str(path), "--json"],
            "rx-text": ["rx", "--in", str(path), "--mode", "aerpaw"],
            "tx-json": ["tx", "--seconds", "0.01", "--out", str(tmp_path / "t.cf32"), "--json"]}[case]
    done = _run_with_closed_stdout(args)
    assert done.returncode == 0 and "Error" not in done.stderr, (done.returncode, done.stderr)


def test_config_refuses_gold_below_degree_3_and_bools_and_takes_numpy_reals():
    with pytest.raises(ConfigError, match="gold_index.*pn_degree >= 3"):
        SounderConfig(pn_degree=2, gold_index=0)
    for name in ("rolloff", "amplitude", "sample_rate_hz"):
        for flag in (True, np.bool_(True)):
            with pytest.raises(ConfigError, match=name):
                SounderConfig(**{name: flag})
    cfg = SounderConfig(sample_rate_hz=np.float32(2e6), rolloff=np.float32(0.5), amplitude=np.float64(0.6))
    assert (cfg.sample_rate_hz, cfg.rolloff, cfg.amplitude) == (2e6, 0.5, 0.6)
    assert all(type(v) is float for v in (cfg.sample_rate_hz, cfg.rolloff, cfg.amplitude))
    assert SounderConfig(sample_rate_hz=np.float32(2e6)) == SounderConfig()
    assert SounderConfig(pn_degree=3, gold_index=0).bits().size == 7


def test_gold_docstring_quotes_gold_pair():
    from sounder.pn import gold, gold_pair

    doc = " ".join(gold.__doc__.split())
    assert f"{gold_pair(11)[1]} for degree 11, {gold_pair(12)[1]} for degree 12" in doc
