"""``foxhunt run``: scenarios refused before anything starts, determinism across processes,
a strategy that raises, Ctrl-C."""

from __future__ import annotations

import json
import signal

import pytest

from search.run_cli import main as run_main
from search.scenario import load_scenario
from tests.test_system_helpers import (alive, kill_tree, read_json, records, run_output, scenario_text, start_run,
                                       wait_for, write_scenario)

pytestmark = pytest.mark.timeout(150)


# ---- refused before anything starts ----------------------------------------------------------
@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("seconds = 1.0", "seconds = -1.0"), r"scenario.toml:5: run.seconds: -1.0 is out of range"),
    (lambda s: s.replace("[run]", "[run]\nrate_hz = -2e6"), r"scenario.toml:2: run.rate_hz: -2000000.0 is out of range"),
    (lambda s: s.replace("alt_m = 40.0", "alt_m = 150.0"), r"uav\[0\].alt_m: 150.0 is out of range \[20.0, 110.0\]"),
    (lambda s: s.replace('name = "centroid"', 'name = "teleport"'), r"strategy.name: 'teleport' must be one of"),
    (lambda s: s.replace("[-150.0, 0.0]", "[5000.0, 0.0]"), r"uav\[0\].waypoints: waypoint 1 \[5000.0, 0.0\] is outside"),
    (lambda s: s.replace('clock = "lockstep"', 'clock = "warp"'), r"run.clock: 'warp' must be one of"),
    (lambda s: s.replace("gold = 0", "gold = 0\ncolour = 3"), r"rover\[0\].colour: unknown key"),
    (lambda s: s.replace('profile = "twin2023"', 'profile = "nope"'), r"run.profile: unknown channel profile"),
    (lambda s: s.replace("[[uav]]", "[[uav]\n"), r"scenario.toml: not valid TOML: .*line"),
])
def test_broken_scenarios_are_refused_naming_file_line_and_field(tmp_path, capsys, edit, message):
    path = tmp_path / "scenario.toml"
    path.write_text(edit(scenario_text()))
    out = tmp_path / "run"
    assert run_main([str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("foxhunt run: error: ") and str(path) in err
    import re

    assert re.search(message, err), err
    assert not out.exists()  # nothing started


def test_two_rovers_need_distinct_gold_codes(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(rovers=2).replace("gold = 1", "gold = 0"))
    from search.errors import ConfigError

    with pytest.raises(ConfigError, match="its own Gold code"):
        load_scenario(path)


def test_check_prints_every_node_and_starts_nothing(tmp_path, capsys):
    path = write_scenario(tmp_path, rovers=2, uavs=2)
    assert run_main([str(path), "--out", str(tmp_path / "run"), "--check"]) == 0
    names = [line.split(":")[0] for line in capsys.readouterr().out.splitlines()]
    assert names == ["strategy", "tx-rover1", "tx-rover2", "channel", "vehicle-uav1", "rx-uav1", "vehicle-uav2",
                     "rx-uav2"]
    assert not (tmp_path / "run").exists()


def test_the_shipped_scenario_is_valid():
    from pathlib import Path

    sc = load_scenario(Path(__file__).resolve().parent.parent / "docs" / "scenarios" / "two-rovers.toml")
    assert len(sc.rovers) == 2 and len(sc.uavs) == 2 and sc.clock == "lockstep"


# ---- real runs ---------------------------------------------------------------------------------
def test_lockstep_runs_are_byte_identical_across_processes(tmp_path):
    """Two runs of one seed: every node a separate process, the mission records byte for byte equal."""
    scenario = write_scenario(tmp_path, seconds=1.0, rovers=2, uavs=2, seed=7)
    outs = [tmp_path / "a", tmp_path / "b"]
    procs = [start_run(scenario, out) for out in outs]  # at the same time: different timing, same record
    for proc, out in zip(procs, outs):
        assert proc.wait(140) == 0, run_output(out)
    a, b = ((out / "record.jsonl").read_bytes() for out in outs)
    assert a == b
    recs = records(outs[0])
    kinds = [r["type"] for r in recs]
    assert kinds.count("uav_done") == 2 and kinds[-1] == "summary"
    summary = recs[-1]
    assert summary["gaps"] == 0 and summary["lost_samples"] == 0
    # 2 UAVs x 2 rovers x 30 periods per second
    assert summary["measurements"] == 2 * 2 * 30
    for r in recs:
        if r["type"] == "uav_done":
            assert r["samples"] == 2_000_000 and r["lost_samples"] == 0
    stats = read_json(outs[0] / "channel-stats.json")
    # The emulator delivers in order; once a receiver has taken its 2 s and exited, the emulator
    # detaches it and counts what it then drops (the transmitters run a little longer). So any
    # drop must come after every sample the receiver asked for had been delivered.
    for x in stats["rx"].values():
        assert x["dropped_samples"] == 0 or x["samples"] >= 2_000_000, x
    assert all(x["lost_samples"] == 0 for x in stats["tx"].values())
    # (another seed gives other samples: tests/test_emulator.py::test_lockstep_is_deterministic_for_a_seed)


def test_a_strategy_that_raises_ends_the_run_with_a_clear_error_and_keeps_the_record(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(seconds=1.5, strategy="raise").replace('name = "raise"',
                                                                         'name = "raise"\nraise_at_s = 0.5'))
    out = tmp_path / "run"
    proc = start_run(path, out)
    assert proc.wait(140) == 1
    text = run_output(out)
    assert "node 'strategy' failed for good (exit status 1)" in text
    assert "RuntimeError: strategy 'raise' raised at t=0.5" in text
    recs = records(out)
    times = [r["t_s"] for r in recs if r["type"] == "measurement"]
    assert times and max(times) < 0.5 and len(times) >= 14  # every period before the raise is written
    status = json.loads((out / "status.json").read_text())
    assert status["nodes"]["strategy"]["state"] == "failed"
    assert all(not alive(n["pid"]) for n in status["nodes"].values())


def test_ctrl_c_shuts_every_node_down(tmp_path):
    path = write_scenario(tmp_path, seconds=30.0)
    out = tmp_path / "run"
    proc = start_run(path, out)
    try:
        status = wait_for(lambda: (s := read_json(out / "status.json")) and
                          all(n["state"] == "running" for n in s["nodes"].values()) and s, 60, "every node running")
        wait_for(lambda: (s := read_json(out / "channel-stats.json")) and (s["tick"] or 0) > 0, 60, "samples")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 130
    finally:
        kill_tree(proc)
    assert "interrupted; every node stopped" in run_output(out)
    assert all(not alive(n["pid"]) for n in status["nodes"].values())
