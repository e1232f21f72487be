"""Command-line inputs a fuzzer of every option found unchecked (2026-12-18): each now gets a
clear error naming the option and exit status 2 (1 for a failed write), not a traceback, a hang
or an exit 0 on nonsense."""

from __future__ import annotations

import subprocess
import sys

import pytest

__all__: list[str] = []


def _run(args, timeout=120):
    return subprocess.run([sys.executable, "-m", "search", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("spec", [":", ":Foo", ".x:Y"])
def test_a_strategy_spec_with_an_empty_or_relative_module_is_refused(spec):
    from search.errors import StrategyError
    from search.registry import load_strategy

    with pytest.raises(StrategyError, match="cannot import module"):
        load_strategy(spec)


def test_campaign_workers_are_bounded():
    from search.campaign_cli import MAX_WORKERS, main

    assert main(["--strategies", "aerpaw", "--workers", str(2 ** 70)]) == 2
    assert MAX_WORKERS == 1024


@pytest.mark.parametrize("cell", ["0.05", "1e-300", str(2 ** 70)])
def test_replay_cell_size_is_bounded(cell, capsys, tmp_path):
    from search.replay_cli import main

    flight = tmp_path / "f.csv"
    flight.write_text("t_s,lat_deg,lon_deg,alt_m,power_db,quality_db\n0,35.7,-78.7,30,1,70\n")
    assert main(["--flight", str(flight), "--cell-m", cell]) == 2
    assert "--cell-m" in capsys.readouterr().err


@pytest.mark.timeout(120)
@pytest.mark.parametrize("freq", ["nan", "inf", "1e21", "-1"])
def test_tx_center_freq_must_be_a_frequency(freq, tmp_path):
    r = _run(["tx", "--seconds", "0.01", "--out", str(tmp_path / "t.sigmf-meta"), "--center-freq", freq])
    assert r.returncode == 2 and "--center-freq" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.timeout(120)
def test_tx_onto_a_full_disk_is_an_error_not_a_traceback():
    r = _run(["tx", "--seconds", "0.01", "--out", "/dev/full", "--format", "cf32"])
    assert r.returncode == 1 and "cannot write /dev/full" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("seconds", ["1e30", str(2 ** 70), "inf", "nan", "0"])
def test_mission_max_seconds_is_bounded(seconds, capsys):
    from search.mission_cli import main

    assert main(["--fidelity", "measurement", "--max-seconds", seconds]) == 2
    assert "--max-seconds" in capsys.readouterr().err


@pytest.mark.timeout(120)
@pytest.mark.parametrize("args", [["mission", "--list-strategies"]])
def test_mission_output_into_a_closed_pipe_ends_quietly(args):
    reader = subprocess.Popen([sys.executable, "-m", "search", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE)
    reader.stdout.close()  # the reader has gone before the first line
    _, err = reader.communicate(timeout=100)
    assert reader.returncode == 0 and b"Traceback" not in err


@pytest.mark.parametrize("addr", ["tcp://127.0.0.1:70000", "tcp://127.0.0.1:0", "inproc://x"])
def test_emulator_refuses_a_transmitter_address_it_could_never_reach(addr):
    from channel.emulator import parse_endpoint_spec
    from channel.errors import ConfigError

    with pytest.raises(ConfigError, match="--tx"):
        parse_endpoint_spec(f"name=t,addr={addr}", "tx")


@pytest.mark.parametrize("timeout", ["inf", "nan", "-1", "1e300"])
def test_vusrp_replay_timeout_is_checked(timeout, capsys, tmp_path):
    from vusrp.cli import main

    assert main(["replay", "--in", str(tmp_path / "none"), "--device", "type=zmq,addr=tcp://127.0.0.1:5611",
                 "--timeout", timeout]) == 2
    assert "--timeout" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--seconds", "inf"], ["--seconds", "1e300"], ["--chunk", str(2 ** 70)],
                                  ["--repeats", "0"]])
def test_bench_options_are_bounded(args, capsys):
    from sounder.benchmark import main

    assert main(["--quick", "--no-gr", *args]) == 2
    assert "foxhunt bench: error" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--n-seeds", "--iterations"])
def test_channel_replay_counts_are_bounded(option, capsys):
    from channel.cli import main

    assert main(["validate", "--flights", "nowhere.csv", "--profile", "free", option, str(2 ** 70)]) == 2
    assert option in capsys.readouterr().err
