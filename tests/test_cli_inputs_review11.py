"""Bad inputs to the estimators' CLI and to model TOMLs end in a message naming them, not a
traceback (each case below had ended in one)."""

from __future__ import annotations

import pytest

from search.errors import ConfigError
from search.estimators.__main__ import main
from search.estimators.model import MeasurementModel, load_model


@pytest.mark.parametrize("argv, match", [
    (["fit", "--profile", "nosuch", "--out", "{tmp}/m.toml"], "unknown channel profile 'nosuch'"),
    (["fit", "--profile", "testbed", "--seed", "-1", "--out", "{tmp}/m.toml"], "--seed -1"),
    (["fit", "--profile", "testbed", "--n-flights", "0", "--out", "{tmp}/m.toml"], "--n-flights 0"),
    (["fit", "--out", "{tmp}"], "is a folder"),
    (["fit", "--out", "{tmp}/no/such/m.toml"], "does not exist"),
    (["lofo", "--folds", "0,99"], "--folds 99: out of range"),
])
def test_estimators_cli_refuses_bad_arguments_by_name(argv, match, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err
    assert not (tmp_path / "m.toml").exists()


@pytest.mark.parametrize("line, match", [
    ('tempering = "x"', "tempering must hold finite numbers"),
    ("tempering = 1e300", "tempering must hold finite numbers"),
    ("tempering = 1000.0", "tempering must be at most 100"),
    ("knots_deg = 5", "knots_deg must be a list"),
    ("tempering = [1]", "tempering must be a number"),
    ("use_attitude = 1", "use_attitude must be true or false"),
    ("point_estimate = 3", "point_estimate must be a string"),
    ('gain_db = ["a"]', "gain_db must hold finite numbers"),
    ("nu = " + "9" * 400, "nu must hold finite numbers"),
])
def test_model_toml_values_of_the_wrong_type_or_size_are_refused(line, match, tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(f"[model]\n{line}\n")
    with pytest.raises(ConfigError, match=match):
        load_model(p)


def test_shipped_models_and_a_default_model_pass_the_checks():
    from search.estimators.model import DATA_DIR

    for p in sorted(DATA_DIR.glob("*.toml")):
        load_model(p)
    MeasurementModel()


def test_replay_with_a_broken_model_exits_2_naming_the_field(tmp_path, capsys):
    from pathlib import Path

    from search.replay_cli import main as replay

    flight = Path("../shared/data/afar2023/flights/testbed_team288_loc3.csv")
    if not flight.exists():
        pytest.skip("the shared flights are not here")
    p = tmp_path / "m.toml"
    p.write_text('[model]\ntempering = "x"\n')
    assert replay(["--flight", str(flight), "--model", str(p)]) == 2
    err = capsys.readouterr().err
    assert "tempering" in err and "Traceback" not in err


def test_sounder_tx_refuses_a_sample_rate_beyond_any_radio_before_writing(tmp_path, capsys):
    """``foxhunt tx --seconds 0.01 --sample-rate 1e12`` had written 80 GB."""
    from sounder.cli import tx_main

    out = tmp_path / "x.sigmf-data"
    assert tx_main(["--out", str(out), "--seconds", "0.01", "--sample-rate", "1e12"]) == 2
    assert "--sample-rate=1000000000000.0 must be a rate in (0, 1e+09] Hz" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "x.sigmf-meta").exists()


@pytest.mark.parametrize("extra, match", [
    (["--gain-rx", "1e21"], "--gain-rx=1e+21 must be a gain within +-200 dB"),
    (["--gain-rx", "nan"], "--gain-rx=nan"),
    (["--sample-rate", "1e300"], "--sample-rate=1e+300"),
])
def test_sounder_rx_refuses_a_gain_or_rate_beyond_any_front_end(extra, match, tmp_path, capsys):
    from sounder.cli import rx_main, tx_main

    rec = tmp_path / "r.sigmf-data"
    assert tx_main(["--out", str(rec), "--seconds", "0.1"]) == 0
    capsys.readouterr()
    assert rx_main(["--in", str(rec), "--json", *extra]) == 2
    captured = capsys.readouterr()
    assert match in captured.err and captured.out == ""


def test_sounder_bounds_are_inclusive_of_real_radios():
    from sounder.config import MAX_SAMPLE_RATE_HZ, SounderConfig
    from sounder.errors import ConfigError as SounderConfigError
    from sounder.rx import MAX_GAIN_RX_DB, Receiver

    SounderConfig(sample_rate_hz=61.44e6)
    SounderConfig(sample_rate_hz=MAX_SAMPLE_RATE_HZ)
    Receiver(gain_rx_db=-MAX_GAIN_RX_DB)
    Receiver(gain_rx_db=76.0)
    with pytest.raises(SounderConfigError, match="sample_rate_hz"):
        SounderConfig(sample_rate_hz=MAX_SAMPLE_RATE_HZ * 1.01)
    for bad in (MAX_GAIN_RX_DB + 1, float("inf"), "30"):
        with pytest.raises(SounderConfigError, match="gain_rx_db"):
            Receiver(gain_rx_db=bad)


def test_sigmf_recorder_refuses_values_outside_sigmf_before_creating_the_file(tmp_path):
    """A rate of 1e300 or a frequency of 2e12 had recorded every sample and then failed SigMF's
    schema at close, with a traceback."""
    from vusrp.errors import ConfigError as VusrpConfigError
    from vusrp.sigmf_io import SIGMF_MAX_HZ, SigMFRecorder

    for rate, freq, match in ((1e300, 3.4e9, "sample rate"), (0.0, 3.4e9, "sample rate"),
                              (float("nan"), 3.4e9, "sample rate"), (2e6, 2e12, "centre frequency"),
                              (2e6, float("inf"), "centre frequency")):
        with pytest.raises(VusrpConfigError, match=match):
            SigMFRecorder(tmp_path / "r", "fc32", rate, freq)
        assert not list(tmp_path.iterdir())
    with SigMFRecorder(tmp_path / "ok", "fc32", SIGMF_MAX_HZ, -SIGMF_MAX_HZ) as rec:
        with pytest.raises(VusrpConfigError, match="centre frequency"):
            rec.set_frequency(-2e12)


def test_vusrp_record_with_an_out_of_schema_frequency_exits_2_and_writes_nothing(tmp_path, capsys):
    from sounder.cli import tx_main
    from vusrp.cli import main as vusrp_main

    src = tmp_path / "src.sigmf-data"
    assert tx_main(["--out", str(src), "--seconds", "0.01"]) == 0
    capsys.readouterr()
    for extra in (["--freq", "2e12"], ["--rate", "1e300"]):
        assert vusrp_main(["record", "--device", f"type=file,path={tmp_path / 'src'}", "--out",
                           str(tmp_path / "rec"), "--samples", "1000", *extra]) == 2
        err = capsys.readouterr().err
        assert "SigMF recorder" in err and "Traceback" not in err
        assert not list(tmp_path.glob("rec*"))


@pytest.mark.parametrize("cmd, extra, match", [
    ("rx", ["--gain-rx", "1e21"], "--gain-rx=1e+21"),
    ("rx", ["--sample-rate", "0"], "--sample-rate=0.0"),
    ("tx", ["--sample-rate", "1e12"], "--sample-rate=1000000000000.0"),
])
def test_device_mode_tx_and_rx_name_the_bad_option(cmd, extra, match, tmp_path, capsys):
    from search.cli import main as foxhunt

    src = tmp_path / "src.sigmf-data"
    assert foxhunt(["tx", "--out", str(src), "--seconds", "0.1"]) == 0
    capsys.readouterr()
    dev = f"type=file,path={tmp_path / ('src' if cmd == 'rx' else 'out')}"
    assert foxhunt([cmd, "--device", dev, "--seconds", "0.1", *extra]) == 2
    assert match in capsys.readouterr().err
    assert not list(tmp_path.glob("out*"))


# ---- the second fuzz of 2026-12-18 -------------------------------------------------------
def test_tx_refuses_a_file_larger_than_the_disk_a_huge_amplitude_and_no_sample(tmp_path, capsys):
    from sounder.cli import tx_main

    out = tmp_path / "x.cf32"
    for extra, match in ((["--seconds", "1e300"], "do not fit"),            # had filled the disk
                         (["--seconds", "0.01", "--amplitude", "1e300"], "amplitude"),   # -inf samples, exit 0
                         (["--seconds", "0.01", "--sample-rate", "1"], "is no sample")):   # an empty file, exit 0
        assert tx_main(["--out", str(out), *extra]) == 2
        assert match in capsys.readouterr().err
        assert not out.exists()


@pytest.mark.parametrize("line, match", [
    ("level_step_db = 1e-9", "levels each side"),       # 224 GiB
    ("level_span_db = 100000", "levels each side"),
    ("bin_s = 1e-6", "bin_s must be within"),
])
def test_model_toml_that_would_need_gigabytes_is_refused(line, match, tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(f"[model]\n{line}\n")
    with pytest.raises(ConfigError, match=match):
        load_model(p)


@pytest.mark.parametrize("argv", [
    ["mission", "--out", ""], ["mission", "--plot", ""], ["mission", "--strategy", ""],
    ["campaign", "--strategies", "foxhunt", "--out", ""], ["campaign", "--strategies", "foxhunt", "--plot", ""],
    ["run", "x.toml", "--out", ""], ["rx", "--device", "type=file,path=x", "--log", ""],
    ["rx", "--device", "type=file,path=x", "--pub", " "],
    ["channel", "validate", "--flights", "f.csv", "--plot", ""],
])
def test_empty_paths_and_addresses_are_refused_by_name(argv, capsys):
    from search.cli import main as foxhunt

    with pytest.raises(SystemExit) as exc:
        foxhunt(argv)
    assert exc.value.code == 2
    assert "must not be empty" in capsys.readouterr().err


def test_vusrp_record_and_keys_refuse_empty_and_folder_names(tmp_path, capsys):
    from vusrp.cli import main as vusrp_main

    for out in ("", str(tmp_path) + "/", str(tmp_path), str(tmp_path / ".sigmf-meta")):
        with pytest.raises(SystemExit) as exc:
            vusrp_main(["record", "--device", "type=file,path=x", "--out", out, "--samples", "10"])
        assert exc.value.code == 2
    with pytest.raises(SystemExit):
        vusrp_main(["keys", ""])
    assert not list(tmp_path.iterdir())


def test_mission_output_paths_are_checked_before_the_flight(tmp_path, monkeypatch, capsys):
    import search.mission as mission
    from search.mission_cli import main as mission_main

    def no_flight(*a, **k):
        raise AssertionError("the mission flew before its outputs were checked")

    monkeypatch.setattr(mission, "run_mission", no_flight)
    (tmp_path / "f").write_text("a file")
    assert mission_main(["--out", str(tmp_path / "f" / "run")]) == 2
    assert "--out" in capsys.readouterr().err
    assert mission_main(["--plot", str(tmp_path / "p.xyz")]) == 2
    assert "--plot" in capsys.readouterr().err


def test_the_rx_node_exits_after_giving_up_instead_of_hanging(free_port):
    """It had logged "giving up" and then waited for ever in ctx.term() (an open monitor socket)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "search.nodes.rx", "--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}",
           "--uav", "u", "--rover", "r:0", "--seconds", "1", "--timeout", "1",
           "--push", f"tcp://127.0.0.1:{free_port + 1}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "giving up" in proc.stderr


def test_bench_tools_bound_their_counts(capsys, bench_targets):
    from sounder.figures import main as figures
    from vusrp.cli import main as vusrp_main

    assert vusrp_main(["bench", "--samples", str(10 ** 20)]) == 2
    assert "--samples" in capsys.readouterr().err
    assert vusrp_main(["bench", "--rounds", str(10 ** 20)]) == 2
    for argv in (["--seed", "-1"], ["--periods", str(10 ** 20)]):
        with pytest.raises(SystemExit):
            figures(argv)
    targets = bench_targets
    for argv in (["--testbed", str(10 ** 20)], ["--workers", "0"], ["--seed", "-1"], ["--parts", ""],
                 ["--out", "/"]):
        with pytest.raises(SystemExit):
            targets.main(argv)


def _scenario_text() -> str:
    from pathlib import Path

    return (Path(__file__).resolve().parent.parent / "docs" / "scenarios" / "two-rovers.toml").read_text()


def test_scenario_refuses_too_many_waypoints_and_a_curve_path_that_splits_device_args(tmp_path):
    """40,000 waypoints had passed --check and ended the run in E2BIG; a CURVE folder with ',' or
    '=' had passed too, and every radio node then failed on its device args."""
    from search.errors import ConfigError as SearchConfigError
    from search.scenario import MAX_WAYPOINTS, load_scenario
    from vusrp.cli import main as vusrp_main

    text = _scenario_text()
    many = "[" + ", ".join("[-20.0, 0.0]" for _ in range(MAX_WAYPOINTS + 1)) + "]"
    p = tmp_path / "many.toml"
    p.write_text(text.replace("waypoints = [[-50.0, 50.0], [-200.0, 120.0]]", f"waypoints = {many}"))
    with pytest.raises(SearchConfigError, match="waypoints; at most"):
        load_scenario(p)
    keys = tmp_path / "k,x=1"
    assert vusrp_main(["keys", str(keys)]) == 0
    p = tmp_path / "curve.toml"
    p.write_text(text.replace('rx_mode = "aerpaw"', f'rx_mode = "aerpaw"\ncurve = "{keys}"'))
    with pytest.raises(SearchConfigError, match="may not hold"):
        load_scenario(p)


def test_a_node_that_cannot_start_is_a_run_failure_not_a_traceback(tmp_path):
    from search.supervisor import NodeSpec, RunFailed, Supervisor

    sup = Supervisor([NodeSpec("big", ("/bin/true", "x" * (1 << 18)))], tmp_path)   # one 256 KiB argument
    with pytest.raises(RunFailed, match="could not start"):
        sup.run(timeout_s=10)


def test_process_chain_names_a_too_deep_tmpdir_and_leaves_no_folder(tmp_path, monkeypatch):
    import tempfile

    from search.errors import ConfigError as SearchConfigError
    from search.supervisor import NodeAddresses

    deep = tmp_path / ("d" * 110)
    deep.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(deep))
    addr = NodeAddresses("ipc")
    with pytest.raises(SearchConfigError, match="set a shorter TMPDIR"):
        addr("tx")
    addr.cleanup()
    assert not list(deep.iterdir())


@pytest.mark.parametrize("extra, match", [
    (["--rover", "r:x"], "NAME:GOLD"), (["--rover", "r:0", "--rate", "0"], "sample_rate_hz"),
    (["--rover", "r:99999"], "gold_index"), (["--rover", "r:0", "--gain-rx", "nan"], "gain_rx_db"),
    (["--rover", "r:0", "--timeout", "nan"], "--timeout"), (["--rover", "r:0", "--curve", "/nonexistent"], "curve"),
])
def test_rx_node_refuses_bad_arguments_with_exit_2(extra, match, free_port, capsys):
    from search.nodes.rx import main as rx_node

    argv = ["--device", f"type=zmq,addr=tcp://127.0.0.1:{free_port}", "--uav", "u", "--seconds", "1",
            "--push", f"tcp://127.0.0.1:{free_port + 1}", *extra]
    assert rx_node(argv) == 2
    assert match in capsys.readouterr().err


@pytest.mark.parametrize("extra, match", [
    (["--seconds", "1e300"], "--seconds"), (["--seconds", "-1"], "--seconds"), (["--seconds", "nan"], "--seconds"),
    (["--seconds", "1", "--alt", "inf"], "--alt"), (["--seconds", "1", "--speed", "0"], "--speed"),
])
def test_vehicle_node_refuses_bad_arguments_with_exit_2(extra, match, free_port, capsys):
    """--seconds 1e300 had grown its memory without bound; -1 sent no final pose and stayed up."""
    from search.nodes.vehicle import main as vehicle_node

    assert vehicle_node(["--name", "u", "--waypoints", "0,0;10,0", "--push", f"tcp://127.0.0.1:{free_port}",
                         *extra]) == 2
    assert match in capsys.readouterr().err


@pytest.mark.parametrize("extra, match", [
    (["--pull", "tcp://127.0.0.1:0", "--record", "{tmp}/r.jsonl"], "port '0'"),
    (["--pull", "tcp://127.0.0.1:{port}", "--record", ""], "--record"),
    (["--pull", "tcp://127.0.0.1:{port}", "--record", "{tmp}"], "--record"),
    (["--pull", "tcp://127.0.0.1:{port}", "--record", "{tmp}/no/r.jsonl"], "--record"),
])
def test_strategy_node_refuses_bad_addresses_and_record_paths(extra, match, free_port, tmp_path, capsys):
    from search.nodes.strategy import main as strategy_node

    extra = [a.replace("{tmp}", str(tmp_path)).replace("{port}", str(free_port)) for a in extra]
    assert strategy_node(["--poses", f"tcp://127.0.0.1:{free_port + 1}", "--uav", "u", "--rover", "r", *extra]) == 2
    assert match in capsys.readouterr().err


def test_vehicle_server_and_rx_probe_refuse_bad_arguments(free_port, capsys):
    from search.nodes.rx_probe import main as rx_probe
    from search.nodes.vehicle_server import main as vehicle_server

    assert vehicle_server(["--rep", f"tcp://127.0.0.1:{free_port}", "--push", f"tcp://127.0.0.1:{free_port + 1}",
                           "--east", "nan"]) == 2
    assert "finite" in capsys.readouterr().err
    dev = f"type=zmq,addr=tcp://127.0.0.1:{free_port}"
    for argv in ([dev, "-5"], [dev, "10", "--rate", "0"], [dev, "10", "--timeout", "nan"]):
        with pytest.raises(SystemExit) as exc:
            rx_probe(argv)
        assert exc.value.code == 2
    assert rx_probe(["type=zmq,addr=tcp://", "10"]) == 2


def test_messages_name_the_option_typed(capsys, tmp_path):
    from search.mission_cli import main as mission_main
    from sounder.cli import tx_main

    out = str(tmp_path / "a.cf32")
    for argv, match in ((["--gold", "-1"], "--gold=-1"), (["--amplitude", "nan"], "--amplitude=nan")):
        assert tx_main(["--seconds", "0.01", "--out", out, *argv]) == 2
        assert match in capsys.readouterr().err
    assert mission_main(["--option", "alt_m="]) == 2
    assert "option alt_m='' is not a number" in capsys.readouterr().err
    assert mission_main(["--seed", str(10 ** 23)]) == 2   # with --processes it had failed inside a node
    assert "2**63 - 1" in capsys.readouterr().err


def test_channel_replay_bounds_its_seed_like_fit_and_serve(tmp_path, capsys):
    from pathlib import Path

    from channel.cli import main as channel_main

    flight = Path("../shared/data/afar2023/flights/testbed_team288_loc1.csv")
    if not flight.exists():
        pytest.skip("the shared flights are not here")
    assert channel_main(["replay", "--flight", str(flight), "--profile", "testbed", "--seed", str(2 ** 63),
                         "--out", str(tmp_path / "o.csv")]) == 2
    assert "at most 2**63 - 1" in capsys.readouterr().err


def test_rx_says_when_a_recording_is_shorter_than_one_period(tmp_path, capsys):
    from sounder.cli import rx_main, tx_main

    rec = tmp_path / "short.sigmf-data"
    assert tx_main(["--out", str(rec), "--seconds", "0.01"]) == 0   # 20,000 samples < 65,520
    capsys.readouterr()
    assert rx_main(["--in", str(rec), "--json"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and "less than one sounder period (65520)" in captured.err


def test_replay_bounds_its_deadlines(capsys):
    from pathlib import Path

    from search.replay_cli import main as replay

    flight = Path("../shared/data/afar2023/flights/testbed_team288_loc1.csv")
    if not flight.exists():
        pytest.skip("the shared flights are not here")
    assert replay(["--flight", str(flight), "--deadlines", "1e300"]) == 2   # had printed a 300-digit time
    assert "(0, 86400]" in capsys.readouterr().err
    assert replay(["--flight", str(flight), "--deadlines", ",".join(str(k + 1) for k in range(101))]) == 2
    assert "at most 100" in capsys.readouterr().err


def test_inproc_addresses_no_other_process_can_reach_are_refused(capsys, tmp_path):
    from channel.emulator import main as serve
    from search.cli import main as foxhunt

    assert serve(["--profile", "free", "--tx", "name=r0,addr=tcp://127.0.0.1:5555",
                  "--rx", "name=u0,addr=tcp://127.0.0.1:5556", "--poses", "inproc://x"]) == 2
    assert "--poses 'inproc://x'" in capsys.readouterr().err
    src = tmp_path / "s.sigmf-data"
    assert foxhunt(["tx", "--out", str(src), "--seconds", "0.1"]) == 0
    capsys.readouterr()
    assert foxhunt(["rx", "--device", f"type=file,path={tmp_path / 's'}", "--seconds", "0.1",
                    "--pub", "inproc://x"]) == 2
    assert "--pub inproc://x" in capsys.readouterr().err


def test_tx_to_a_file_device_refuses_more_than_the_disk_holds(tmp_path, capsys):
    from search.cli import main as foxhunt

    assert foxhunt(["tx", "--device", f"type=file,path={tmp_path / 'big'}", "--seconds", "1e300"]) == 2
    assert "do not fit" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("argv", [
    ["mission", "--field", ""], ["campaign", "--strategies", "foxhunt", "--field", ""], ["replay", "--flight", ""],
    ["replay", "--flight", "x.csv", "--model", ""], ["replay", "--flight", "x.csv", "--field", ""],
    ["channel", "serve", "--stats", ""], ["channel", "replay", "--flight", "", "--out", "o.csv"],
])
def test_more_empty_paths_are_refused_by_name(argv, capsys):
    """These had been read as ".", the current folder, and named so in their error."""
    from search.cli import main as foxhunt

    with pytest.raises(SystemExit) as exc:
        foxhunt(argv)
    assert exc.value.code == 2
    assert "must not be empty" in capsys.readouterr().err


def test_a_utc_offset_beyond_a_day_is_refused_with_the_format():
    from search.errors import ConfigError as SearchConfigError
    from search.flightlogs_aerpaw import _zone

    for bad in ("+99:00", "+05:60", "-24:00"):
        with pytest.raises(SearchConfigError, match="HH at most 23"):
            _zone(bad)
    assert str(_zone("+23:59")) == "UTC+23:59"
