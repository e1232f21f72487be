"""Faults survived by the system of processes: the emulator SIGKILLed and restarted, a receiver killed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_system_helpers import alive, kill_tree, read_json, records, run_output, start_run, wait_for, \
    write_scenario

pytestmark = pytest.mark.timeout(150)


def test_emulator_killed_mid_run_is_restarted_and_the_gap_is_reported_exactly(tmp_path):
    scenario = write_scenario(tmp_path, seconds=4.0, rovers=1, uavs=1, seed=3)
    out = tmp_path / "run"
    proc = start_run(scenario, out)
    try:
        def measured() -> int:
            try:
                return (out / "record.jsonl").read_text().count('"measurement"')
            except OSError:
                return 0

        wait_for(lambda: measured() >= 10, 90, "the first 10 measurements")
        status = read_json(out / "status.json")
        first_pid = status["nodes"]["channel"]["pid"]
        os.kill(first_pid, signal.SIGKILL)
        assert proc.wait(120) == 0, run_output(out)
    finally:
        kill_tree(proc)
    status = read_json(out / "status.json")
    channel = status["nodes"]["channel"]
    assert channel["restarts"] == 1 and channel["exit_codes"][0] == -signal.SIGKILL
    assert not alive(first_pid)
    recs = records(out)
    gaps = [r for r in recs if r["type"] == "gap"]
    done = next(r for r in recs if r["type"] == "uav_done")
    summary = recs[-1]
    # the receiver saw the gap as one overflow; the record marks it; the mission completed
    assert len(gaps) == 1 and gaps[0]["lost_samples"] > 0
    assert done["overflows"] == 1 and done["lost_samples"] == gaps[0]["lost_samples"]
    assert done["samples"] == 8_000_000 and summary["type"] == "summary" and summary["gaps"] == 1
    # exact: samples received before the gap + lost = where the restarted emulator joined the stream
    stats = read_json(out / "channel-stats.json")
    assert stats["pid"] != first_pid
    assert round(gaps[0]["t_s"] * 2e6) + gaps[0]["lost_samples"] == stats["start_tick"]
    # what the killed process held or had in flight: bounded by the credit windows (2**20 samples each:
    # its input buffer, its output towards the receiver, the frames the transmitter had credit for)
    assert gaps[0]["lost_samples"] <= 3 * (1 << 20)
    # measurements go on after the gap, each period present once
    periods = [r["period"] for r in recs if r["type"] == "measurement"]
    assert periods == sorted(periods) and len(set(periods)) == len(periods)
    assert max(r["t_s"] for r in recs if r["type"] == "measurement") > gaps[0]["t_s"] + gaps[0]["lost_samples"] / 2e6
    assert "restarting" in json.dumps(status["events"])


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc(tmp_path: Path, name: str, args: list[str]) -> subprocess.Popen:
    with open(tmp_path / f"{name}.out", "w") as out, open(tmp_path / f"{name}.err", "w") as err:
        return subprocess.Popen([sys.executable, "-m", *args], stdout=out, stderr=err, stdin=subprocess.DEVNULL)


def test_a_killed_receiver_does_not_stop_the_transmitter_or_the_other_receiver(tmp_path):
    """tx -> emulator -> two receivers; one receiver is SIGKILLed: the rest run to the end, lossless."""
    tx_addr, rx1, rx2 = (f"tcp://127.0.0.1:{_port()}" for _ in range(3))
    seconds = "8.0"  # long enough that the kill lands mid-stream (the counters are written once a second)
    stats = tmp_path / "emu.json"
    procs = {
        "tx": _proc(tmp_path, "tx", ["search", "tx", "--device", f"type=zmq,addr={tx_addr}", "--seconds", seconds,
                                     "--json"]),
        "channel": _proc(tmp_path, "channel", [
            "channel", "serve", "--profile", "free", "--tx", f"name=rover1,addr={tx_addr}",
            "--rx", f"name=victim,addr={rx1},up=50", "--rx", f"name=survivor,addr={rx2},east=30,up=50",
            "--rx-timeout", "1", "--stats", str(stats)]),
        # the victim takes at most 4 MS/s, so the lockstep stream (16e6 samples) cannot be over
        # before the kill lands, however fast the machine: the kill comes after 400,000
        "victim": _proc(tmp_path, "victim", ["search.nodes.rx_probe", f"type=zmq,addr={rx1}", "16000000",
                                             "--max-msps", "4"]),
        "survivor": _proc(tmp_path, "survivor", ["search.nodes.rx_probe", f"type=zmq,addr={rx2}", "16000000"]),
    }
    try:
        wait_for(lambda: (s := read_json(stats)) and (s["tick"] or 0) >= 400_000, 60, "samples flowing")
        procs["victim"].kill()
        assert procs["victim"].wait(10) == -signal.SIGKILL
        assert procs["tx"].wait(90) == 0, (tmp_path / "tx.err").read_text()
        assert procs["survivor"].wait(60) == 0, (tmp_path / "survivor.err").read_text()
        assert procs["channel"].wait(30) == 0, (tmp_path / "channel.err").read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    sent = json.loads((tmp_path / "tx.out").read_text())
    assert sent["samples"] == 16_000_000
    survivor = json.loads((tmp_path / "survivor.out").read_text())
    assert survivor == {"samples": 16_000_000, "overflows": 0, "lost_samples": 0}
    summary = read_json(stats)
    assert summary["rx"]["survivor"]["dropped_samples"] == 0
    victim = summary["rx"]["victim"]
    assert victim["detaches"] == 1 and victim["dropped_samples"] > 0
    assert summary["tx"]["rover1"]["samples"] == 16_000_000 and summary["tx"]["rover1"]["lost_samples"] == 0
