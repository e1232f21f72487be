"""Regression tests for the ninth review of ``foxhunt run``: hosts with no nodes, the transmitters'
extra time at high rates, SIGHUP, seeds, IPv6 hosts, the final node states, tcp ports, run names
and ``--out``, ``raise_at_s``.

Unit level where possible (scenario loading, ``build_nodes``, ``--check``, the supervisor on tiny
``sh`` nodes); one short real process run (SIGHUP to a supervisor).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import types
from pathlib import Path

import pytest

from search import run_cli
from search import supervisor as supervisor_mod
from search.errors import ConfigError, SearchError
from search.scenario import load_scenario
from search.supervisor import NodeSpec, Supervisor
from tests.test_system_helpers import scenario_text
from vusrp.args import parse_args
from vusrp.endpoint import DEFAULT_WINDOW

__all__: list[str] = []

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parent.parent
VUSRP_MAX_SEED = 2 ** 63 - 1  # vusrp's device-arg bound on ``seed``
CHANNEL_BLOCK_SAMPLES = 16384  # the channel emulator's default block


def _split(*, control: str = "127.0.0.2", fieldhost: str = "127.0.0.3", extra_hosts: str = "",
           extra_run: str = "") -> str:
    """A two-host scenario (as /tmp/review9_run/mk.py): strategy and channel on ``ground``, the
    rover and the UAV on ``field``."""
    text = scenario_text(seconds=1.0, rovers=1, uavs=1, seed=5, transport="tcp", extra_run=extra_run)
    text = text.replace('rx_mode = "aerpaw"', 'rx_mode = "aerpaw"\nhost = "ground"\nport_base = 41000')
    text = text.replace("gold = 0", 'gold = 0\nhost = "field"').replace("speed_mps = 8.0",
                                                                       'speed_mps = 8.0\nhost = "field"')
    return (text + f'[hosts]\nground = {{ address = "{control}" }}\nfield = {{ address = "{fieldhost}" }}\n'
            + extra_hosts)


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _alive(pid: int) -> bool:
    """True when *pid* is a live (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# ---- bug 1: a host of [hosts] with no node on it -------------------------------------------------
@pytest.mark.parametrize("check", [True, False])
def test_a_host_with_no_nodes_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture, check: bool) -> None:
    """``--host spare`` (in [hosts], nothing placed there) would wait for ever: refused, exit 2."""
    path = _write(tmp_path, _split(extra_hosts='spare = { address = "127.0.0.4" }\n'))
    argv = [str(path), "--host", "spare", "--out", str(tmp_path / "out"), "--timeout", "5"]
    assert run_cli.main(argv + (["--check"] if check else [])) == 2
    err = capsys.readouterr().err
    assert "--host 'spare'" in err and "places no node on host 'spare'" in err and str(path) in err
    assert not (tmp_path / "out").exists()  # refused before anything starts
    # the hosts that do hold nodes are still accepted
    assert run_cli.main([str(path), "--host", "field", "--check"]) == 0


def test_a_supervisor_with_nothing_to_complete_the_run_is_refused(tmp_path: Path) -> None:
    """No node, or only services and no final node: the loop could never complete."""
    with pytest.raises(SearchError, match="nothing would complete the run"):
        Supervisor([], tmp_path / "a")
    with pytest.raises(SearchError, match="nothing would complete the run"):
        Supervisor([NodeSpec("vehicle-u", ("true",), service=True)], tmp_path / "b")


# ---- bug 2: transmit time past the mission, in lockstep, within the credit window -----------------
def _node_seconds(sc, name: str) -> float:
    nodes = {n.name: n for n in run_cli.build_nodes(sc, Path("/tmp/unused"), lambda a: f"ipc:///tmp/x/{a}")}
    argv = list(nodes[name].argv)
    return float(argv[argv.index("--seconds") + 1])


@pytest.mark.parametrize("rate_hz", [1e5, 2e6, 4.2e6, 8e6, 61.44e6])
def test_lockstep_transmitters_end_within_the_receivers_credit_window(tmp_path: Path, rate_hz: float) -> None:
    """The channel runs ahead of a receiver by its credit window (2**22 samples) only: a
    transmitter that must send more than that past the mission waits for credit for ever once
    the channel is stopped (a field host then never completes). At most half the window, at
    least one channel block, and the full second at 2 MS/s and below."""
    sc = load_scenario(_write(tmp_path, scenario_text(seconds=1.0, extra_run=f"rate_hz = {rate_hz!r}")))
    for node in ("tx-rover1", "vehicle-uav1"):
        extra_samples = (_node_seconds(sc, node) - sc.seconds) * rate_hz
        assert extra_samples <= DEFAULT_WINDOW / 2 + 1, node
        assert extra_samples >= CHANNEL_BLOCK_SAMPLES, node
        if rate_hz <= 2e6:
            assert _node_seconds(sc, node) == pytest.approx(sc.seconds + 1.0)


def test_realtime_transmitters_keep_their_extra_second(tmp_path: Path) -> None:
    """A realtime sender never waits for credit: it keeps the full second of start-up margin."""
    sc = load_scenario(_write(tmp_path, scenario_text(seconds=1.0, clock="realtime", extra_run="rate_hz = 8e6")))
    assert _node_seconds(sc, "tx-rover1") == pytest.approx(2.0)


# ---- bug 3: SIGHUP stops every node ------------------------------------------------------------
_HUP_SCRIPT = """\
import sys
from pathlib import Path
from search.supervisor import NodeSpec, Supervisor
# the node hangs up its supervisor (as a closed terminal would), then lingers
node = NodeSpec("hup", ("sh", "-c", "kill -HUP $PPID; exec sleep 30"), policy="never", final=True)
sys.exit(Supervisor([node], Path(sys.argv[1]), poll_s=0.05, grace_s=2.0).run(20))
"""


def test_sighup_stops_every_node_and_exits_129(tmp_path: Path) -> None:
    """SIGHUP (terminal closed) used to kill the supervisor and leave its nodes (own sessions) running."""
    run = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", _HUP_SCRIPT, str(run)], cwd=REPO, env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    pid = None
    try:
        _, err = proc.communicate(timeout=40)
        status = json.loads((run / "status.json").read_text())
        pid = status["nodes"]["hup"]["pid"]
        assert proc.returncode == 128 + signal.SIGHUP, err.decode(errors="replace")
        assert status["nodes"]["hup"]["state"] == "stopped"
        assert status["nodes"]["hup"]["exit_codes"] == [-signal.SIGTERM]
        assert not _alive(pid)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if pid is not None and _alive(pid):  # the old code's orphan
            os.killpg(pid, signal.SIGKILL)


# ---- bug 4: seeds whose derived receiver seeds overflow ---------------------------------------
def test_a_seed_whose_receiver_seeds_overflow_is_refused(tmp_path: Path) -> None:
    """UAV j's receiver seed is seed * 1000 + j and vusrp takes up to 2**63 - 1."""
    bound = (VUSRP_MAX_SEED - 7) // 1000  # 8 UAVs at most: j <= 7
    for seed in (bound + 1, VUSRP_MAX_SEED):
        with pytest.raises(ConfigError, match=rf"s.toml:\d+: run.seed: {seed} is out of range \[0, {bound}\]"):
            load_scenario(_write(tmp_path, scenario_text(seed=seed)))
    sc = load_scenario(_write(tmp_path, scenario_text(seed=bound, uavs=2)))
    for node in run_cli.build_nodes(sc, tmp_path, lambda a: f"ipc:///tmp/x/{a}"):
        if node.name.startswith("rx-"):
            device = node.argv[node.argv.index("--device") + 1]
            assert parse_args(device).int("seed", 0) <= VUSRP_MAX_SEED  # vusrp accepts it


# ---- bug 5: IPv6 host addresses ---------------------------------------------------------------
@pytest.mark.parametrize("where", ["control", "fieldhost"])
def test_ipv6_host_addresses_are_refused(tmp_path: Path, where: str) -> None:
    """No socket enables zmq.IPV6, so an IPv6 address could never bind: refused, naming the host."""
    path = _write(tmp_path, _split(**{where: "::1"}))
    host = "ground" if where == "control" else "field"
    with pytest.raises(ConfigError, match=rf"hosts.{host}: address '::1' is IPv6"):
        load_scenario(path)


# ---- bug 6: the final state of a node that exited on its own ---------------------------------
def test_stop_all_records_the_real_state_of_nodes_that_exited(tmp_path: Path) -> None:
    """A node that exited since the last poll was left ``running`` with no exit code."""
    nodes = [NodeSpec("ok", ("sh", "-c", "exit 0")), NodeSpec("bad", ("sh", "-c", "exit 3")),
             NodeSpec("live", ("sh", "-c", "exec sleep 30"), final=True)]
    sup = Supervisor(nodes, tmp_path / "run", grace_s=5.0)
    try:
        for node in sup.nodes:
            sup._spawn(node)
        for node in sup.nodes[:2]:
            node.proc.wait(20)  # exited, and the loop has not polled it: still "running"
        sup.stop_all()
    finally:
        for node in sup.nodes:
            if node.proc is not None and node.proc.poll() is None:
                node.proc.kill()
                node.proc.wait()
    status = json.loads((tmp_path / "run" / "status.json").read_text())["nodes"]
    assert (status["ok"]["state"], status["ok"]["exit_codes"]) == ("done", [0])
    assert (status["bad"]["state"], status["bad"]["exit_codes"]) == ("failed", [3])
    assert (status["live"]["state"], status["live"]["exit_codes"]) == ("stopped", [-signal.SIGTERM])


# ---- bug 7: duplicate loopback tcp ports --------------------------------------------------------
class _Kernel:
    """A fake ``socket`` module. Its bind-to-0 gives the lowest port no open socket holds (a port
    released at once comes straight back, as a real kernel may), or, with *script*, the next
    port of the script whatever is open."""

    def __init__(self, script=None, first_port: int = 40000) -> None:
        self.bound: set[int] = set()
        kernel = self

        class FakeSocket:
            def __init__(self, *args, **kwargs) -> None:
                self.port: int | None = None

            def bind(self, address: tuple[str, int]) -> None:
                if script is not None:
                    port = next(script)
                else:
                    port = first_port
                    while port in kernel.bound:
                        port += 1
                self.port = port
                kernel.bound.add(port)

            def getsockname(self) -> tuple[str, int]:
                return ("127.0.0.1", self.port)

            def close(self) -> None:
                kernel.bound.discard(self.port)

            def __enter__(self) -> FakeSocket:
                return self

            def __exit__(self, *exc) -> None:
                self.close()

        self.module = types.SimpleNamespace(socket=FakeSocket)


def test_tcp_transport_never_gives_two_sockets_one_port(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Each port came from its own bind-to-0-then-release, so the kernel could hand one out twice."""
    kernel = _Kernel()
    monkeypatch.setattr(supervisor_mod, "socket", kernel.module)
    path = _write(tmp_path, scenario_text(rovers=2, uavs=2, transport="tcp"))
    assert run_cli.main([str(path), "--check"]) == 0
    ports = set(re.findall(r"tcp://127\.0\.0\.1:(\d+)", capsys.readouterr().out))
    sc = load_scenario(path)
    assert len(ports) == len(sc.address_names())  # every bound socket its own port
    assert not kernel.bound  # every probe released: the nodes can bind them


def test_node_addresses_never_return_a_port_twice(monkeypatch: pytest.MonkeyPatch) -> None:
    """Even one name at a time, when the kernel hands a port released just before out again."""
    kernel = _Kernel(script=iter(port for p in range(40000, 40100) for port in (p, p)))
    monkeypatch.setattr(supervisor_mod, "socket", kernel.module)
    addresses = supervisor_mod.NodeAddresses("tcp")
    got = [addresses(f"n{k}") for k in range(5)]
    assert len(set(got)) == len(got)
    assert addresses("n0") == got[0]  # one name, one address
    assert not kernel.bound
    addresses.cleanup()


# ---- bug 8: [run] name and --out ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../../escape", "a\\u0000b", "", ".hidden", "a/b"])
def test_a_bad_run_name_is_refused(tmp_path: Path, name: str) -> None:
    """The name is the default run folder ./foxhunt-runs/NAME: one safe path component."""
    text = scenario_text().replace('name = "test"', f'name = "{name}"')
    with pytest.raises(ConfigError, match=r"s.toml:2: run.name: .* must match"):
        load_scenario(_write(tmp_path, text))


def test_good_run_names_and_the_file_name_default(tmp_path: Path) -> None:
    assert load_scenario(_write(tmp_path, scenario_text().replace('"test"', '"two-rovers.v2"'))).name == \
        "two-rovers.v2"
    unnamed = scenario_text().replace('name = "test"\n', "")
    assert load_scenario(_write(tmp_path, unnamed, "my scenario.toml")).name == "my_scenario"


def test_out_under_a_regular_file_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--out below a regular file raised NotADirectoryError (a traceback)."""
    path = _write(tmp_path, scenario_text())
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert run_cli.main([str(path), "--out", str(afile / "run"), "--timeout", "5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("foxhunt run: error: --out ") and str(afile / "run") in err


# ---- bug 9: raise_at_s only with strategy "raise" --------------------------------------------------
def test_raise_at_s_is_refused_for_other_strategies(tmp_path: Path) -> None:
    text = scenario_text().replace("[strategy]", "[strategy]\nraise_at_s = 0.2")
    with pytest.raises(ConfigError, match=r"strategy.raise_at_s: applies only to strategy 'raise'"):
        load_scenario(_write(tmp_path, text))
    raising = scenario_text(strategy="raise").replace("[strategy]", "[strategy]\nraise_at_s = 0.2")
    assert load_scenario(_write(tmp_path, raising)).strategy.raise_at_s == 0.2
