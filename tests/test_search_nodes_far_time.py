"""search.nodes: SIGTERM ends a node whose send is blocked, and the strategy takes clocks far from t = 0.

* ``vehicle`` and ``vehicle_server`` push poses losslessly: at the high-water mark (consumer
  missing or gone) a blocking send resumed after the SIGTERM handler and blocked again, and the
  vehicle's re-send pause (``seconds / 100``) slept through it: the node lived until SIGKILL.
* ``strategy`` made each pose track with an initial pose at t = 0, so every pose of a clock
  starting more than 60 s past 0 was refused as 'too far ahead' and no measurement was ever
  released; and it stepped its estimate clock 1 s at a time from 1 s to the first measurement.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zmq

from channel.emulator_poses import pose_message
from channel.geometry import Pose

__all__: list[str] = []

ENDS_WITHIN_S = 20.0  # generous: the fixed nodes end within ~0.2 s of the signal


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for_sigterm_handler(proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    """Wait until *proc* catches SIGTERM (its handler is installed: a signal now is its own, not the default)."""
    status = Path(f"/proc/{proc.pid}/status")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"node ended early with {proc.returncode}"
        caught = next((ln.split()[1] for ln in status.read_text().splitlines() if ln.startswith("SigCgt:")), "0")
        if int(caught, 16) & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.05)
    raise AssertionError("the node never installed its SIGTERM handler")


def _stop(proc: subprocess.Popen) -> int | None:
    """SIGTERM *proc*; its exit status, or None (then it is killed) if it is still running after ENDS_WITHIN_S."""
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(ENDS_WITHIN_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc (Linux)")
def test_vehicle_node_ends_on_sigterm_while_its_lockstep_send_is_blocked():
    # nobody listens: the PUSH queue (200) is full at once and the next send waits for room
    proc = subprocess.Popen([sys.executable, "-m", "search.nodes.vehicle", "--name", "uav1", "--waypoints",
                             "0,0;150,0", "--seconds", "100", "--push", f"tcp://127.0.0.1:{_port()}"],
                            stderr=subprocess.DEVNULL)
    try:
        _wait_for_sigterm_handler(proc)
        time.sleep(1.0)  # let it reach the full queue (the 200 sends before it take microseconds)
    finally:
        rc = _stop(proc)
    assert rc == 0, "the vehicle node was still running after SIGTERM" if rc is None else rc


def test_vehicle_node_ends_on_sigterm_between_its_resends():
    # 6000 s of poses (120k): lockstep sends them all, then re-sends every 60 s (seconds / 100)
    ctx = zmq.Context()
    pull = ctx.socket(zmq.PULL)
    pull.linger = 0
    pull.rcvtimeo = 60_000
    port = pull.bind_to_random_port("tcp://127.0.0.1")
    proc = subprocess.Popen([sys.executable, "-m", "search.nodes.vehicle", "--name", "uav1", "--waypoints",
                             "0,0;150,0", "--seconds", "6000", "--push", f"tcp://127.0.0.1:{port}"],
                            stderr=subprocess.DEVNULL)
    try:
        while not json.loads(pull.recv()).get("final"):  # the last pose: it is in its re-send pause now
            pass
    finally:
        rc = _stop(proc)
        pull.close()
        ctx.term()
    assert rc == 0, "the vehicle node was still running after SIGTERM" if rc is None else rc


def test_vehicle_server_ends_on_sigterm_while_a_pose_push_is_blocked():
    rep = f"tcp://127.0.0.1:{_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "search.nodes.vehicle_server", "--rep", rep, "--push",
                             f"tcp://127.0.0.1:{_port()}"], stderr=subprocess.DEVNULL)  # no emulator there
    ctx = zmq.Context()
    req = ctx.socket(zmq.REQ)
    req.linger = 0
    req.rcvtimeo = 30_000  # the first answer waits for the node to start
    req.connect(rep)
    try:
        blocked = False
        for _ in range(10_000):  # each step pushes a pose: the PUSH queue (1000) fills, then a step hangs
            req.send(json.dumps({"op": "step", "dt_s": 0.03276}).encode())
            try:
                json.loads(req.recv())
            except zmq.Again:
                blocked = True
                break
            req.rcvtimeo = 2_000
        assert blocked, "the node's pose queue never filled"
    finally:
        req.close()
        ctx.term()
        rc = _stop(proc)
    assert rc == 0, "the vehicle node was still running after SIGTERM" if rc is None else rc


def _run_strategy(tmp_path: Path, poses: list[bytes], measurements: list[dict],
                  resend: list[bytes] = ()) -> tuple[int | None, list[dict]]:
    """Run the strategy node (one UAV, one rover) on *poses* and *measurements*; (exit status, record).

    While it runs, *resend* is sent again every 0.3 s (as the vehicle node re-sends its trajectory).
    """
    pull, pose_addr = f"tcp://127.0.0.1:{_port()}", f"tcp://127.0.0.1:{_port()}"
    record = tmp_path / "record.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "search.nodes.strategy", "--pull", pull, "--poses", pose_addr,
                             "--uav", "uav1", "--rover", "r1", "--record", str(record)], stderr=subprocess.DEVNULL)
    ctx = zmq.Context()
    to_poses, to_pull = ctx.socket(zmq.PUSH), ctx.socket(zmq.PUSH)
    try:
        for sock, addr in ((to_poses, pose_addr), (to_pull, pull)):
            sock.linger = 5000
            sock.sndtimeo = 30_000
            sock.connect(addr)
        for raw in poses:
            to_poses.send(raw)
        for m in measurements:
            to_pull.send(json.dumps(m).encode())
        to_pull.send(json.dumps({"type": "done", "uav": "uav1", "samples": len(measurements), "lost_samples": 0,
                                 "overflows": 0}).encode())
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            for raw in resend:
                to_poses.send(raw)
            time.sleep(0.3 if resend else 0.05)
        rc = proc.poll()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        to_poses.close()
        to_pull.close()
        ctx.term()
    lines = [json.loads(ln) for ln in record.read_text().splitlines()] if record.exists() else []
    return rc, lines


def _measurement(t_s: float, period: int) -> dict:
    return {"type": "m", "uav": "uav1", "rover": "r1", "period": period, "t_s": t_s, "power_db": -50.0,
            "quality_db": 10.0, "locked": True}


@pytest.mark.parametrize("t0_s", [120.0, 5e5])
@pytest.mark.parametrize("numbered", [False, True], ids=["unnumbered", "numbered"])
def test_strategy_takes_poses_of_a_clock_starting_far_from_zero(tmp_path, t0_s, numbered):
    poses = [pose_message("uav1", Pose(t0_s + 0.05 * k, 10.0 * k, 0.0, 40.0), final=k == 4,
                          seq=k if numbered else None) for k in range(5)]
    rc, record = _run_strategy(tmp_path, poses, [_measurement(t0_s + 0.05 * k + 0.025, k) for k in range(3)])
    assert rc == 0, "the strategy never released the measurements" if rc is None else rc
    measured = [r for r in record if r["type"] == "measurement"]
    # interpolated between the poses it was sent: they were accepted
    assert [r["east_m"] for r in measured] == pytest.approx([5.0, 15.0, 25.0], abs=1e-3)
    assert record[-1]["type"] == "summary" and record[-1]["measurements"] == 3


def test_strategy_starts_its_estimates_at_a_first_measurement_at_unix_time(tmp_path):
    t0 = 1.7e9
    poses = [pose_message("uav1", Pose(0.0, 20.0, 30.0, 40.0), final=True, seq=0)]  # held for ever
    rc, record = _run_strategy(tmp_path, poses, [_measurement(t0, 0), _measurement(t0 + 1.5, 1)])
    assert rc == 0, "the strategy was still stepping its estimate clock towards the first measurement" \
        if rc is None else rc
    estimates = [r for r in record if r["type"] == "estimate"]
    # on the same 1 s grid as a clock counted from 1 s: once per second passed after a measurement
    assert [(r["t_s"], r["east_m"], r["north_m"], r["used"]) for r in estimates] == [(t0 + 1.0, 20.0, 30.0, 1)]
    assert record[-1]["estimates"]["r1"]["used"] == 2


def test_strategy_tracks_make_room_behind_the_released_time(tmp_path):
    # 100,300 poses (5015 s) at once: more than a track holds (MAX_TRACK_POSES), and a full track
    # frees only poses behind the time it was told (forget_before); the strategy never told it
    from channel.emulator_poses import MAX_TRACK_POSES

    n = MAX_TRACK_POSES + 300
    poses = [pose_message("uav1", Pose(0.05 * k, 0.01 * k, 0.0, 40.0), final=k == n - 1, seq=k) for k in range(n)]
    times = (1.0, 2500.0, 4999.0, 5010.0)
    # the last 400 re-sent: the ones refused by a full track get in once it has made room
    rc, lines = _run_strategy(tmp_path, poses, [_measurement(t, k) for k, t in enumerate(times)], resend=poses[-400:])
    assert rc == 0, "the strategy never got the poses past a full track" if rc is None else rc
    measured = [(r["t_s"], r["east_m"]) for r in lines if r["type"] == "measurement"]
    assert measured == [(t, pytest.approx(0.2 * t, abs=1e-6)) for t in times]


def test_a_jump_in_measurement_time_writes_two_estimate_lines_not_one_a_second(tmp_path):
    """After a first estimate, a measurement 1e5 s later (a clock restarted at UNIX time) wrote
    100,000 identical estimate lines (at 1.7e9 s: about 160 GB); now the one at the jump's start
    and the one at its end."""
    poses = [pose_message("uav1", Pose(0.0, 20.0, 30.0, 40.0), final=True, seq=0)]  # held for ever
    jump_s = 1e5
    rc, record = _run_strategy(tmp_path, poses, [_measurement(0.5, 0), _measurement(1.5, 1),
                                                 _measurement(jump_s + 0.5, 2)])
    assert rc == 0
    times = [r["t_s"] for r in record if r["type"] == "estimate"]
    assert times == [1.0, 2.0, jump_s]
    assert record[-1]["estimates"]["r1"]["used"] == 3
