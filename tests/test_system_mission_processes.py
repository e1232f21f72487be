"""``foxhunt mission --processes``: a real strategy in a closed loop with TX, channel and RX processes."""

from __future__ import annotations

import json
import os
import signal

import pytest

from channel.geometry import Pose
from search.errors import ConfigError
from search.mission import MissionConfig, run_mission
from search.mission_cli import main as mission_main
from search.process_chain import NodeFailed, ProcessChain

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
    assert {p.name for p in (tmp_path / "a" / "logs").iterdir()} == {"tx.log", "channel.log", "rx.log"}


def test_processes_need_the_iq_fidelity(capsys):
    assert mission_main(["--processes", "--fidelity", "measurement", "--json"]) == 2
    assert "fidelity='iq'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="transport"):
        run_mission(MissionConfig(processes=True, transport="udp"))


def test_a_node_that_dies_fails_the_chain_naming_it(tmp_path):
    chain = ProcessChain(profile="twin2023", seed=1, rover_pose=Pose(0.0, -100.0, 150.0, 1.5),
                         uav_pose=Pose(0.0, 0.0, 0.0, 0.0), seconds=5.0, log_dir=tmp_path, timeout_s=30.0)
    try:
        pose = Pose(0.0, 0.0, 0.0, 30.0)
        assert len(chain.process([(0, pose, pose), (1, pose, pose), (2, pose, pose)])) >= 1
        os.kill(chain._procs["channel"].pid, signal.SIGKILL)
        with pytest.raises(NodeFailed, match="node 'channel' exited with status -9"):
            chain.process([(k, pose, pose) for k in range(3, 40)])
    finally:
        chain.close()
    assert all(p.poll() is not None for p in chain._procs.values())   # nothing left running
