"""Helpers of the system tests (no tests here): small scenarios, running ``foxhunt run`` as a process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["scenario_text", "write_scenario", "start_run", "wait_for", "read_json", "records"]


def scenario_text(*, seconds: float = 1.0, rovers: int = 1, uavs: int = 1, clock: str = "lockstep",
                  seed: int = 1, transport: str = "ipc", strategy: str = "centroid", extra_run: str = "",
                  supervise: str = "") -> str:
    spots = [(-100.0, 150.0), (-250.0, 80.0), (-200.0, 200.0), (-60.0, 100.0)]
    paths = [([-20.0, 0.0], [-150.0, 0.0]), ([-50.0, 50.0], [-200.0, 120.0])]
    lines = ["[run]", 'name = "test"', f'clock = "{clock}"', f"seed = {seed}", f"seconds = {seconds}",
             'profile = "twin2023"', f'transport = "{transport}"', 'rx_mode = "aerpaw"', extra_run]
    for i in range(rovers):
        e, n = spots[i]
        lines += ["[[rover]]", f'name = "rover{i + 1}"', f"gold = {i}", f"east_m = {e}", f"north_m = {n}"]
    for j in range(uavs):
        a, b = paths[j % len(paths)]
        lines += ["[[uav]]", f'name = "uav{j + 1}"', f"alt_m = {40.0 + 10 * j}", "speed_mps = 8.0",
                  f"waypoints = [{a}, {b}]"]
    lines += ["[strategy]", f'name = "{strategy}"', "[supervise]", 'restart = "on-failure"', "max_restarts = 3",
              "backoff_s = 0.2", supervise]
    return "\n".join(lines) + "\n"


def write_scenario(folder: Path, **kw) -> Path:
    path = folder / "scenario.toml"
    path.write_text(scenario_text(**kw))
    return path


def start_run(scenario: Path, out: Path, *extra: str, timeout_s: float = 100.0) -> subprocess.Popen:
    """``python -m search run`` as a real process (its output in out.parent/run.out)."""
    with open(out.parent / f"{out.name}.out", "w") as log:
        return subprocess.Popen([sys.executable, "-m", "search", "run", str(scenario), "--out", str(out),
                                 "--timeout", str(timeout_s), *extra], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def run_output(out: Path) -> str:
    return (out.parent / f"{out.name}.out").read_text()


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def wait_for(predicate, timeout_s: float = 60.0, what: str = "a condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def records(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "record.jsonl").read_text().splitlines()]


def kill_tree(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False
