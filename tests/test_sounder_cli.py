"""The sounder command lines: tx writes every format, rx reads them back, JSON lines, errors, --help."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sounder import SounderConfig, Transmitter
from sounder.cli import rx_main, tx_main
from sounder.fileio import open_iq, read_iq, write_iq
from sounder.__main__ import main as module_main

__all__: list[str] = []

P = SounderConfig().period_samples
FIELDS = {"period", "t_s", "power_db", "quality_db", "snr_db", "cfo_hz", "locked", "sample_index", "delay_chips"}


@pytest.mark.parametrize("name", ["w.cf32", "w.sc16", "w.sigmf-meta"])
def test_tx_writes_the_waveform(tmp_path, capsys, name):
    out = tmp_path / name
    assert tx_main(["--seconds", "0.1", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["samples"] == 200000
    iq = open_iq(out)
    assert len(iq) == 200000
    ref = Transmitter().generate(200000)
    tol = 0.5 / 32767 * np.sqrt(2) + 1e-7 if name.endswith("sc16") else 0.0
    assert np.abs(iq.read() - ref).max() <= tol
    if name.endswith("sigmf-meta"):
        assert iq.sample_rate_hz == 2e6 and iq.center_freq_hz == 3.4e9
        assert (tmp_path / "w.sigmf-data").exists()


def test_rx_json_lines_from_tx_file(tmp_path, capsys):
    out = tmp_path / "w.sigmf-meta"
    assert tx_main(["--seconds", str(4 * P / 2e6), "--out", str(out), "--sigmf-datatype", "sc16"]) == 0
    capsys.readouterr()
    assert rx_main(["--in", str(out), "--mode", "aerpaw", "--gain-rx", "30", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    records = [json.loads(line) for line in lines]
    assert [r["period"] for r in records] == [0, 1, 2, 3]
    assert all(FIELDS <= set(r) for r in records)
    assert records[2]["power_db"] == pytest.approx(37.79, abs=0.05)
    assert records[2]["quality_db"] == pytest.approx(72.2, abs=0.1)
    assert records[2]["locked"] is True and records[2]["t_s"] == pytest.approx(2 * 0.03276)


def test_rx_gold_and_gain_and_text_output(tmp_path, capsys):
    out = tmp_path / "g.cf32"
    assert tx_main(["--seconds", str(3 * P / 2e6), "--out", str(out), "--gold", "4"]) == 0
    capsys.readouterr()
    assert rx_main(["--in", str(out), "--mode", "aerpaw", "--gold", "4", "--gain-rx", "40"]) == 0
    text = capsys.readouterr().out.strip().splitlines()
    assert len(text) == 3 and "locked" in text[2] and "power=  27.7" in text[2]


def test_rx_cir_output_is_strict_json(tmp_path, capsys):
    out = tmp_path / "z.cf32"
    write_iq(out, np.zeros(P, np.complex64))  # silence: log of zero, unknown SNR -> null
    assert rx_main(["--in", str(out), "--mode", "aerpaw", "--json", "--cir"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["power_db"] is None and record["locked"] is False
    assert len(record["cir_re"]) == 4095


def test_errors_exit_2_with_a_message(tmp_path, capsys):
    assert rx_main(["--in", str(tmp_path / "missing.cf32"), "--mode", "aerpaw"]) == 2
    assert "missing.cf32" in capsys.readouterr().err
    bad = tmp_path / "odd.cf32"
    bad.write_bytes(b"\0" * 12)
    assert rx_main(["--in", str(bad), "--mode", "aerpaw"]) == 2
    assert "whole number" in capsys.readouterr().err
    assert rx_main(["--in", str(tmp_path / "x.wav")]) == 2
    assert "extension" in capsys.readouterr().err
    assert tx_main(["--seconds", "0.01", "--out", str(tmp_path / "a.cf32"), "--gold", "99999"]) == 2
    assert "--gold=99999 must be a Gold code index" in capsys.readouterr().err
    assert tx_main(["--seconds", "-1", "--out", str(tmp_path / "a.cf32")]) == 2


@pytest.mark.parametrize("main", [tx_main, rx_main])
def test_help(main, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "--json" in capsys.readouterr().out


def test_python_dash_m_sounder(tmp_path):
    assert module_main(["--help"]) == 0
    assert module_main(["bogus"]) == 2
    out = tmp_path / "m.cf32"
    proc = subprocess.run([sys.executable, "-m", "sounder", "tx", "--seconds", "0.05", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert read_iq(out).size == 100000
