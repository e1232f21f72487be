"""``foxhunt mission --processes``: a real strategy in a closed loop with TX, channel and RX processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import zmq

import pytest

from channel.geometry import Pose
from search.errors import ConfigError
from search.mission import MissionConfig, run_mission
from search.mission_cli import main as mission_main
from search.nodes.vehicle_server import RemoteVehicle, VehicleNodeError, state_of
from search.process_chain import NodeFailed, ProcessChain
from search.vehicle import Vehicle

pytestmark = pytest.mark.timeout(240)


def _record(capsys, *extra):
    argv = ["--processes", "--max-seconds", "6", "--rover", "spot1", "--strategy", "aerpaw", "--seed", "3",
            "--json", "--no-progress", *extra]
    assert mission_main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    data.pop("timing_s")
    return data


def test_lockstep_mission_across_processes_is_deterministic(capsys, tmp_path):
    first = _record(capsys, "--out", str(tmp_path / "a"))
    second = _record(capsys, "--transport", "tcp")
    first.pop("outputs", None)
    assert first == second                       # same seed: the same record, ipc or tcp
    assert first["processes"] is True and first["lost_samples"] == 0
    # every sounder period flown was measured, but the last ones still in the receiver's pipeline
    assert first["periods"] - 3 <= first["measurements"] <= first["periods"]
    assert first["locked_fraction"] > 0.5        # spot 1, twin-like start: the receiver locks
    assert {p.name for p in (tmp_path / "a" / "logs").iterdir()} == {"tx.log", "channel.log", "rx.log",
                                                                   "vehicle.log"}


def test_processes_need_the_iq_fidelity(capsys):
    assert mission_main(["--processes", "--fidelity", "measurement", "--json"]) == 2
    assert "fidelity='iq'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="transport"):
        run_mission(MissionConfig(processes=True, transport="udp"))


def test_a_node_that_dies_fails_the_chain_naming_it(tmp_path):
    chain = ProcessChain(profile="twin2023", seed=1, rover_pose=Pose(0.0, -100.0, 150.0, 1.5),
                         uav_pose=Pose(0.0, 0.0, 0.0, 0.0), seconds=5.0, log_dir=tmp_path, timeout_s=30.0)
    try:
        def fly(periods):   # the vehicle node sends each period's pose to the emulator as it steps
            batch = []
            for k in periods:
                chain.vehicle.step(0.03276)
                batch.append((k, None, chain.vehicle.pose()))
            return chain.process(batch)

        chain.vehicle.takeoff(30.0)
        assert len(fly(range(3))) >= 1
        os.kill(chain._procs["channel"].pid, signal.SIGKILL)
        with pytest.raises(NodeFailed, match="node 'channel' exited with status -9"):
            fly(range(3, 40))
    finally:
        chain.close()
    assert all(p.poll() is not None for p in chain._procs.values())   # nothing left running


def test_the_vehicle_node_flies_exactly_like_an_in_process_vehicle(tmp_path):
    rep, poses = f"ipc://{tmp_path}/vehicle", f"ipc://{tmp_path}/poses"
    ctx = zmq.Context()
    pull = ctx.socket(zmq.PULL)
    pull.rcvtimeo = 30_000
    pull.bind(poses)
    node = subprocess.Popen([sys.executable, "-m", "search.nodes.vehicle_server", "--rep", rep, "--push", poses],
                            stderr=subprocess.DEVNULL)
    remote = RemoteVehicle(rep, 65520, 2e6, timeout_s=30.0)
    try:
        local = Vehicle()
        script = [("takeoff", (30.0,)), ("goto", (-80.0, 40.0, 45.0, None)), ("set_heading", (270.0,)),
                  ("set_velocity", (3.0, -2.0, 0.5)), ("hold", ())]
        steps = 0
        for op, args in script:
            for vehicle in (remote, local):
                getattr(vehicle, op)(*args)
            for _ in range(150):          # ~5 s of flight between commands
                remote.step(0.03276)
                local.step(0.03276)
                steps += 1
        remote.speed_mps = local.speed_mps = 7.5
        remote.goto(-20.0, 10.0, 40.0)
        local.goto(-20.0, 10.0, 40.0)
        for _ in range(60):
            remote.step(0.03276)
            local.step(0.03276)
            steps += 1
        assert state_of(remote) == state_of(local)       # bit for bit: JSON carries floats exactly
        # the first pose and every step's reached the emulator's address, numbered, stamped at the period's end
        messages = [json.loads(pull.recv()) for _ in range(1 + steps)]
        assert [m["seq"] for m in messages] == list(range(1 + steps))
        assert messages[-1]["t_s"] == steps * 65520 / 2e6
        # a bad request is refused with a reason, and the node goes on
        with pytest.raises(VehicleNodeError, match="unknown op"):
            remote._call("fly_to_the_moon")
        with pytest.raises(VehicleNodeError, match="dt_s"):
            remote._call("step", dt_s=-1.0)
        remote.step(0.03276)
        assert node.poll() is None
    finally:
        remote.close()
        if node.poll() is None:
            node.kill()
        node.wait()
        pull.close(0)
        ctx.term()
