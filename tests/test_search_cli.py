"""``foxhunt mission``: JSON output, refusals before start, the output files and plots."""

from __future__ import annotations

import csv
import json

import pytest

from search.mission_cli import build_parser, main

FAST = ["--strategy", "aerpaw", "--profile", "twin2023", "--fidelity", "measurement", "--no-progress"]


def test_defaults_are_the_afar_mission():
    args = build_parser().parse_args([])
    assert (args.rover, args.profile, args.fidelity, args.seed, args.strategy) == ("spot2", "testbed", "iq", 0, None)


def test_json_output_has_the_promised_keys(capsys):
    assert main(FAST + ["--rover", "spot1", "--seed", "2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("strategy", "profile", "seed", "rover", "fast", "final", "violations", "measurements", "path_m"):
        assert key in data
    assert data["strategy"] == "aerpaw" and data["seed"] == 2 and data["profile"] == "twin2023"
    assert set(data["rover"]) >= {"lat", "lon"}
    for key in ("fast", "final"):
        assert set(data[key]) >= {"lat", "lon", "error_m"}
    assert data["violations"] == 0 and data["measurements"] > 18000 and data["path_m"] > 100


def test_summary_mentions_both_estimates(capsys):
    assert main(FAST + ["--rover", "spot1"]) == 0
    out = capsys.readouterr().out
    assert "fast" in out and "final" in out and "violations 0" in out


@pytest.mark.parametrize("extra, message", [
    (["--rover", "spot9"], "no hiding spot"),
    (["--rover", "35.0,-78.0"], "outside the rover area"),
    (["--strategy", "nope"], "unknown strategy 'nope'"),
    (["--option", "alt_m=15"], "alt_m=15.0 outside 20-110"),
    (["--option", "alt_m"], "expected KEY=VALUE"),
    (["--profile", "nowhere"], "profile='nowhere'"),
    (["--seed", "-3"], "seed=-3"),
])
def test_bad_settings_are_refused_before_the_mission(capsys, extra, message):
    args = FAST + extra
    if "--strategy" in extra:
        args = args[2:]
    assert main(args) == 2
    assert message in capsys.readouterr().err.replace("\n", "")


def test_list_strategies(capsys):
    assert main(["--list-strategies"]) == 0
    assert "aerpaw\tsearch.strategies.aerpaw:AerpawStrategy" in capsys.readouterr().out


def test_out_writes_record_flight_log_and_plots(tmp_path, capsys, shared_data):
    out = tmp_path / "run"
    assert main(FAST + ["--rover", "spot3", "--out", str(out), "--plot", str(tmp_path / "p.png"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    record = json.loads((out / "mission.json").read_text())
    assert record["final"] == data["final"]
    for png in (out / "mission.png", out / "error.png", tmp_path / "p.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the flight CSV has the shared real flights' columns, and a sidecar with the truth
    real = next((shared_data / "afar2023" / "flights").glob("testbed_*.csv"))
    with real.open() as fh:
        real_header = next(csv.reader(fh))
    with (out / "flight.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == real_header
    assert len(rows) - 1 == record["measurements"]
    side = json.loads((out / "flight.json").read_text())
    assert (side["rover_lat_deg"], side["rover_lon_deg"]) == (record["rover"]["lat"], record["rover"]["lon"])
    assert side["rover_spot"] == 3


def test_flight_log_reads_back_like_a_real_flight(tmp_path, capsys):
    flightlogs = pytest.importorskip("search.flightlogs")
    assert main(FAST + ["--rover", "spot1", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    log = flightlogs.read_flight_csv(tmp_path / "flight.csv")
    record = json.loads((tmp_path / "mission.json").read_text())
    assert len(log) == record["measurements"]
    assert log.rover_lat_deg == record["rover"]["lat"] and log.rover_lon_deg == record["rover"]["lon"]
    assert log.alt_m.max() == pytest.approx(30.0, abs=1.6)


def test_plots_draw_a_strategy_posterior(tmp_path):
    import numpy as np

    from search.errors import ConfigError
    from search.plots import plot_mission
    from search.strategy import PosteriorMap
    from search.strategies.aerpaw import AerpawStrategy

    from .test_search_mission import fly

    class Mapped(AerpawStrategy):
        name = "mapped"
        drawn = 0

        def posterior_map(self):
            type(self).drawn += 1
            e, n = np.linspace(-300, 0, 31), np.linspace(-50, 330, 39)
            return PosteriorMap(e, n, np.exp(-((e[None, :] + 100) ** 2 + (n[:, None] - 80) ** 2) / 2e3), "posterior")

    result = fly(Mapped, rover="spot1")
    path = plot_mission(result, tmp_path / "m.png")
    assert Mapped.drawn == 1 and path.stat().st_size > 10_000
    with pytest.raises(ConfigError, match="shape"):
        PosteriorMap(np.zeros(3), np.zeros(4), np.zeros((3, 4)))


def test_realtime_paces_a_short_mission():
    from search.mission import MissionConfig, run_mission

    from .test_search_mission import free_space

    cfg = MissionConfig(strategy="aerpaw", rover="spot1", fidelity="measurement", realtime=True,
                        fast_deadline_s=0.5, final_deadline_s=1.0)
    rec = run_mission(cfg, link_factory=free_space).record
    assert rec["realtime"] and rec["measurements"] == rec["periods"] == 31


def test_foxhunt_dispatches_to_the_mission_cli(capsys):
    from search.cli import main as foxhunt

    assert foxhunt(["mission", "--list-strategies"]) == 0
    assert "aerpaw" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        foxhunt(["mission", "--help"])
    assert info.value.code == 0
    assert "--fidelity" in capsys.readouterr().out
