"""The supervisor's health rules on small real processes: start-up grace, hung nodes, services."""

from __future__ import annotations

import sys

import pytest

from search.supervisor import NodeSpec, RunFailed, Supervisor

pytestmark = pytest.mark.timeout(60)


def _python(code: str) -> tuple[str, ...]:
    return (sys.executable, "-c", code)


def _beating(path, *, start_delay_s: float, beats: int, period_s: float = 0.1) -> tuple[str, ...]:
    """A node that starts slowly, then touches *path* every *period_s*, *beats* times, then exits 0."""
    return _python(f"import time, pathlib; time.sleep({start_delay_s}); p = pathlib.Path({str(path)!r})\n"
                   f"for _ in range({beats}):\n    p.write_text('beat'); time.sleep({period_s})\n")


def test_a_slow_start_is_not_a_hang(tmp_path):
    """No heartbeat for 1.5 s (three heartbeat timeouts) while starting, then regular beats: done."""
    beat = tmp_path / "beat"
    node = NodeSpec("slow", _beating(beat, start_delay_s=1.5, beats=10), policy="never", final=True,
                    heartbeat=beat, heartbeat_timeout_s=0.5, startup_timeout_s=20.0)
    sup = Supervisor([node], tmp_path / "run", poll_s=0.05)
    assert sup.run(30) == 0
    assert [e["event"] for e in sup.events if e["node"] == "slow"] == ["started", "exited"]


def test_a_heartbeat_left_by_the_previous_run_does_not_count(tmp_path):
    """A stale file from before the node started means 'starting', not 'hung'."""
    beat = tmp_path / "beat"
    beat.write_text("old")
    import os
    import time

    os.utime(beat, (time.time() - 3600, time.time() - 3600))
    node = NodeSpec("slow", _beating(beat, start_delay_s=1.0, beats=5), policy="never", final=True,
                    heartbeat=beat, heartbeat_timeout_s=0.5, startup_timeout_s=20.0)
    assert Supervisor([node], tmp_path / "run", poll_s=0.05).run(30) == 0


def test_a_node_whose_heartbeat_stops_is_killed_as_hung(tmp_path):
    beat = tmp_path / "beat"
    code = (f"import time, pathlib; p = pathlib.Path({str(beat)!r})\n"
            "for _ in range(5):\n    p.write_text('beat'); time.sleep(0.1)\ntime.sleep(60)\n")
    node = NodeSpec("stuck", _python(code), policy="never", final=True, heartbeat=beat,
                    heartbeat_timeout_s=0.5, startup_timeout_s=20.0)
    sup = Supervisor([node], tmp_path / "run", poll_s=0.05, grace_s=1.0)
    with pytest.raises(RunFailed, match="node 'stuck' failed for good .killed by signal 9"):
        sup.run(30)
    assert "hung" in [e["event"] for e in sup.events]


def test_a_node_that_never_beats_is_hung_after_the_startup_timeout(tmp_path):
    node = NodeSpec("mute", _python("import time; time.sleep(60)"), policy="never", final=True,
                    heartbeat=tmp_path / "never", heartbeat_timeout_s=0.2, startup_timeout_s=1.0)
    sup = Supervisor([node], tmp_path / "run", poll_s=0.05, grace_s=1.0)
    with pytest.raises(RunFailed, match="'mute' failed for good"):
        sup.run(30)
    hung = [e for e in sup.events if e["event"] == "hung"]
    assert len(hung) == 1


def test_without_a_final_node_the_run_ends_when_every_worker_is_done_and_services_are_stopped(tmp_path):
    worker = NodeSpec("worker", _python("import time; time.sleep(0.3)"), policy="never")
    service = NodeSpec("service", _python("import time; time.sleep(60)"), policy="never", service=True)
    sup = Supervisor([worker, service], tmp_path / "run", poll_s=0.05, grace_s=2.0)
    assert sup.run(30) == 0
    nodes = sup.status()["nodes"]
    assert nodes["worker"]["state"] == "done" and nodes["service"]["state"] == "stopped"
