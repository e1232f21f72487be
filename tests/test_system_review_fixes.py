"""Regression tests for the system review: restart "always", scenario checks, bad receiver messages."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest

from search.errors import ConfigError
from search.process_chain import ProcessChain
from search.scenario import load_scenario
from search.supervisor import NodeSpec, Supervisor

__all__: list[str] = []

pytestmark = pytest.mark.timeout(60)

# A small valid scenario: one rover, one UAV (nodes strategy, channel, tx-r1, vehicle-u1, rx-u1).
_BASE = """\
[run]
seconds = 1.0

[[rover]]
name = "r1"
east_m = -100.0
north_m = 150.0

[[uav]]
name = "u1"
waypoints = [[-20.0, 0.0], [-150.0, 0.0]]
"""


def _write(tmp_path: Path, text: str) -> Path:
    """Write *text* as a scenario file and return its path."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


# ---- bug 1: restart "always" and a clean exit -----------------------------------------------------
def test_always_policy_clean_exit_after_restarts_is_done_not_failed(tmp_path: Path) -> None:
    """A node that keeps exiting 0 under "always" ends "done" once its restarts are used up.

    tx and rx nodes exit 0 when they finish, so a run with ``restart = "always"`` must not abort.
    """
    nodes = [NodeSpec("strategy", (sys.executable, "-c", "import time; time.sleep(1.5)"), policy="never",
                      final=True),
             NodeSpec("rx", ("true",), policy="always", max_restarts=2, backoff_s=0.05)]
    sup = Supervisor(nodes, tmp_path / "run", poll_s=0.05, grace_s=1.0)
    assert sup.run(20) == 0
    rx = sup.status()["nodes"]["rx"]
    # it was restarted as "always" asks, then left done
    assert rx["restarts"] == 2
    assert rx["state"] == "done"
    assert rx["exit_codes"] == [0, 0, 0]


def test_always_policy_completes_a_run_without_final_node(tmp_path: Path) -> None:
    """Without a final node, workers that exit 0 under "always" still complete the run."""
    nodes = [NodeSpec("tx", ("true",), policy="always", max_restarts=1, backoff_s=0.05)]
    assert Supervisor(nodes, tmp_path / "run", poll_s=0.05, grace_s=1.0).run(20) == 0


# ---- bug 2: misspelled node names in [supervise.nodes] -------------------------------------------
@pytest.mark.parametrize("key", ["strateg", "chanel", "tx-rover1", "rx-u2", "vehicle-r1"])
def test_unknown_supervise_node_is_refused(tmp_path: Path, key: str) -> None:
    """A key of [supervise.nodes] that names no node of the scenario is an error naming file and key."""
    path = _write(tmp_path, _BASE + f'\n[supervise.nodes]\n{key} = "always"\n')
    with pytest.raises(ConfigError, match=rf"s\.toml:\d+: supervise\.nodes\.{key}: .*not a node"):
        load_scenario(path)


def test_known_supervise_nodes_are_accepted(tmp_path: Path) -> None:
    """Every node name the supervisor uses may be given a policy."""
    extra = ('\n[supervise.nodes]\nstrategy = "never"\nchannel = "always"\n"tx-r1" = "never"\n'
             '"vehicle-u1" = "on-failure"\n"rx-u1" = "always"\n')
    sc = load_scenario(_write(tmp_path, _BASE + extra))
    assert sc.supervise.policy("rx-u1") == "always"
    assert sc.supervise.policy("channel") == "always"


# ---- bug 3: entries that are not tables ------------------------------------------------------------
_NO_ROVER = _BASE[:_BASE.index("[[rover]]")] + _BASE[_BASE.index("[[uav]]"):]
_NO_UAV = _BASE[:_BASE.index("[[uav]]")]


@pytest.mark.parametrize("text, name", [
    ("rover = [1]\n" + _NO_ROVER, "rover"),
    ("uav = [1]\n" + _NO_UAV, "uav"),
    ("strategy = 5\n" + _BASE, "strategy"),
    ("supervise = 5\n" + _BASE, "supervise"),
], ids=["rover", "uav", "strategy", "supervise"])
def test_entries_that_are_not_tables_are_config_errors(tmp_path: Path, text: str, name: str) -> None:
    """A non-table rover/uav entry or strategy/supervise value is a ConfigError, not a TypeError.

    ``foxhunt run`` turns only SearchError into exit status 2; a TypeError was a traceback.
    """
    with pytest.raises(ConfigError, match=rf"s\.toml(:\d+)?: {name}.*table"):
        load_scenario(_write(tmp_path, text))


# ---- bug 4: malformed receiver messages --------------------------------------------------------------
def _bare_chain() -> ProcessChain:
    """A ProcessChain without its processes: enough state for ``_handle``."""
    pc = object.__new__(ProcessChain)
    pc.gaps, pc.lost_samples, pc._consumed = [], 0, 0
    return pc


@pytest.mark.parametrize("msg", [
    {"type": "m", "power_db": 1},                     # no period
    {"type": "progress"},                             # no samples
    {"type": "progress", "samples": None},
    {"type": "m", "period": 0, "power_db": "x"},      # not a number
    {"type": "m", "period": 1e400},                   # json Infinity: int() overflows
    {"type": "gap", "lost_samples": "many"},
])
def test_a_bad_receiver_message_is_counted_not_fatal(msg: dict, caplog: pytest.LogCaptureFixture) -> None:
    """One malformed message is counted (with its error) and logged once; the mission goes on."""
    pc = _bare_chain()
    out: list = []
    with caplog.at_level(logging.WARNING, logger="search.process_chain"):
        pc._handle(msg, out)
    assert out == [] and pc._consumed == 0 and pc.lost_samples == 0 and pc.gaps == []
    assert pc.bad_messages == 1
    assert pc.last_bad_message
    assert len([r for r in caplog.records if r.name == "search.process_chain"]) == 1
    # a good message afterwards is still handled
    pc._handle({"type": "progress", "samples": 10}, out)
    assert pc._consumed == 10 and pc.bad_messages == 1


@pytest.mark.parametrize("raw", [b"not json", b"\xff\xfe", b"[1, 2]"])
def test_a_non_json_receiver_message_is_counted(raw: bytes) -> None:
    """A message that is not a JSON object is counted as bad, not silently dropped."""
    pc = _bare_chain()

    class _Sock:  # stands in for the PULL socket
        def recv(self) -> bytes:
            return raw

    pc._meas = _Sock()
    assert pc._read() is None
    assert pc.bad_messages == 1 and pc.last_bad_message
