"""``foxhunt run --host``: one scenario split over several hosts, each running its own supervisor.

Two kinds of "other host" are tested:

* loopback aliases (``127.0.0.2``, ``127.0.0.3``): two supervisors that share nothing but the
  scenario file, each binding its own interface address;
* two network stacks: the field host's supervisor runs in its own Linux network namespace,
  joined to the control host by a veth pair on a private 10.214.x.0/24 subnet (the first one
  that no address or route of the host overlaps), so it cannot reach the control host's
  loopback at all, and every link is CURVE-encrypted. This needs root and ``ip netns``; it is
  skipped with the reason where they are missing, or where every such subnet is in use.

In lockstep the record does not depend on where the nodes run: a split run's record is byte
for byte the record of the same scenario on one host.
"""

from __future__ import annotations

import contextlib
import fcntl
import ipaddress
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from search.run_cli import main as run_main
from search.scenario import load_scenario
from tests.test_system_helpers import records, run_output, scenario_text

pytestmark = pytest.mark.timeout(200)


def _free_port_base(count: int = 8) -> int:
    """A base port with *count* free ports above it on 127.0.0.1 (best effort).

    The base is a port the system hands out for port 0 (free, and not the same for runs side by
    side, as a fixed seed's would be); the ports above it are then tried one by one.
    """
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + count > 65536:
            continue
        try:
            for k in range(count):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
    raise RuntimeError("no free port range")


def split_scenario(*, control: str, field: str, port_base: int, curve: str | None = None,
                   insecure: bool = False) -> str:
    """The one-rover, one-UAV test scenario with the rover and the UAV on host ``field``."""
    text = scenario_text(seconds=1.0, rovers=1, uavs=1, seed=5, transport="tcp")
    placement = ['host = "ground"', f"port_base = {port_base}"]
    if curve:
        placement.append(f'curve = "{curve}"')
    if insecure:
        placement.append("insecure = true")
    text = text.replace('rx_mode = "aerpaw"', 'rx_mode = "aerpaw"\n' + "\n".join(placement))
    text = text.replace("gold = 0", 'gold = 0\nhost = "field"').replace("speed_mps = 8.0",
                                                                        'speed_mps = 8.0\nhost = "field"')
    return (text + f'[hosts]\nground = {{ address = "{control}" }}\nfield = {{ address = "{field}" }}\n')


def one_host_record(tmp_path: Path) -> bytes:
    path = tmp_path / "one-host.toml"
    path.write_text(scenario_text(seconds=1.0, rovers=1, uavs=1, seed=5, transport="tcp"))
    out = tmp_path / "one-host"
    assert run_main([str(path), "--out", str(out), "--timeout", "150"]) == 0
    return (out / "record.jsonl").read_bytes()


def start_host(scenario: Path, host: str, out: Path, prefix: tuple[str, ...] = ()) -> subprocess.Popen:
    with open(out.parent / f"{out.name}.out", "w") as log:
        return subprocess.Popen([*prefix, sys.executable, "-m", "search", "run", str(scenario), "--host", host,
                                 "--out", str(out), "--timeout", "150"], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def finish(procs: dict[str, subprocess.Popen], outs: dict[str, Path]) -> None:
    try:
        for host, proc in procs.items():
            assert proc.wait(170) == 0, f"host {host}:\n{run_output(outs[host])}"
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()


# ---- the file ----------------------------------------------------------------------------------
def test_placement_and_fixed_addresses_come_from_the_file(tmp_path, capsys):
    path = tmp_path / "split.toml"
    path.write_text(split_scenario(control="127.0.0.2", field="127.0.0.3", port_base=41000))
    sc = load_scenario(path)
    assert sc.multi_host and sc.host == "ground" and sc.hosts == {"ground": "127.0.0.2", "field": "127.0.0.3"}
    assert [sc.node_host(n) for n in ("strategy", "channel", "tx-rover1", "vehicle-uav1", "rx-uav1")] == \
        ["ground", "ground", "field", "field", "field"]
    assert run_main([str(path), "--host", "field", "--check"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["tx-rover1", "vehicle-uav1", "rx-uav1"]
    text = "\n".join(lines)
    # the transmitter binds on its own host; the receiver and the vehicle reach the control host
    assert "type=zmq,addr=tcp://127.0.0.3:41003," in text
    assert "addr=tcp://127.0.0.2:41004," in text  # rx-uav1, bound by the emulator
    assert "--push tcp://127.0.0.2:41002 --push tcp://127.0.0.2:41001" in text  # poses, strategy poses
    assert run_main([str(path), "--host", "ground", "--check"]) == 0
    assert [line.split(":")[0] for line in capsys.readouterr().out.splitlines()] == ["strategy", "channel"]


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('transport = "tcp"', 'transport = "ipc"'), r"run.transport: nodes on \[hosts\] talk over tcp"),
    (lambda s: s.replace('gold = 0\nhost = "field"', 'gold = 0\nhost = "moon"'),
     r":\d+: rover\[0\].host: 'moon' is not a host of \[hosts\] \(ground, field\)"),
    (lambda s: s.replace('field = { address = "127.0.0.3" }', 'field = { address = "0.0.0.0" }'),
     r"hosts.field: address '0.0.0.0' is a wildcard"),
    (lambda s: s.replace('field = { address = "127.0.0.3" }', 'field = { address = "uav.local" }'),
     r"hosts.field: address 'uav.local' is not an IP address"),
    (lambda s: s.replace('field = { address = "127.0.0.3" }', 'field = { address = "10.1.2.3" }'),
     r"run: hosts with non-loopback addresses need CURVE"),
    (lambda s: s.replace("port_base = 41000", "port_base = 80"), r"run.port_base: 80 is out of range"),
    (lambda s: s.replace('host = "ground"', 'host = "ground"\ncurve = "nokeys"'), r"run.curve: .*nokeys holds no CURVE keys"),
])
def test_bad_placements_are_refused_before_anything_starts(tmp_path, capsys, edit, message):
    path = tmp_path / "split.toml"
    path.write_text(edit(split_scenario(control="127.0.0.2", field="127.0.0.3", port_base=41000)))
    assert run_main([str(path), "--host", "ground", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and re.search(message, err), err
    assert not (tmp_path / "run").exists()


def test_the_shipped_two_host_scenario_is_valid():
    sc = load_scenario(Path(__file__).resolve().parent.parent / "docs" / "scenarios" / "two-hosts.toml")
    assert sc.multi_host and {sc.node_host(n) for n in ("tx-rover1", "vehicle-uav1", "rx-uav1")} == {"field"}


def test_a_split_scenario_needs_a_known_host(tmp_path, capsys):
    path = tmp_path / "split.toml"
    path.write_text(split_scenario(control="127.0.0.2", field="127.0.0.3", port_base=41000))
    assert run_main([str(path), "--check"]) == 2
    assert "places nodes on hosts ground, field: run 'foxhunt run SCENARIO --host NAME' on each" in \
        capsys.readouterr().err
    assert run_main([str(path), "--host", "moon", "--check"]) == 2
    assert "--host 'moon': not a host of" in capsys.readouterr().err


# ---- real runs -----------------------------------------------------------------------------------
def test_two_hosts_on_loopback_aliases_give_the_one_host_record(tmp_path):
    """Each host's supervisor starts only its nodes; the record equals the one-host run's."""
    base = _free_port_base()
    path = tmp_path / "split.toml"
    path.write_text(split_scenario(control="127.0.0.2", field="127.0.0.3", port_base=base))
    outs = {h: tmp_path / h for h in ("field", "ground")}
    finish({h: start_host(path, h, outs[h]) for h in outs}, outs)
    split = (outs["ground"] / "record.jsonl").read_bytes()
    assert not (outs["field"] / "record.jsonl").exists()  # the strategy ran on the control host only
    assert split == one_host_record(tmp_path)
    summary = records(outs["ground"])[-1]
    assert summary["type"] == "summary" and summary["measurements"] == 30 and summary["lost_samples"] == 0
    # the field host finished by itself: its transmitter and receiver done, its vehicle (a service) stopped
    status = __import__("json").loads((outs["field"] / "status.json").read_text())["nodes"]
    assert status["tx-rover1"]["state"] == "done" and status["rx-uav1"]["state"] == "done"
    assert status["vehicle-uav1"]["state"] == "stopped"


def _netns_or_skip():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2's ip")
    name = f"fh{os.getpid() % 100000}"
    probe = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot create a network namespace here: {probe.stderr.strip()}")
    return name


# the subnets the veth pair may take, tried in order: 10.214.1.0/24, 10.214.2.0/24, ...
VETH_SUBNETS = tuple(ipaddress.ip_network(f"10.214.{k}.0/24") for k in range(1, 255))


def _host_ipv4_networks() -> list[ipaddress.IPv4Network]:
    """The IPv4 networks this host uses: its interfaces' addresses and its routes, every table.

    Catch-all routes (``default``, a VPN's ``0.0.0.0/1``: shorter than /8) are left out: a
    connected /24 does not take traffic another route of the host sends there.
    """
    used: list[ipaddress.IPv4Network] = []
    for argv in (["ip", "-j", "-4", "addr", "show"], ["ip", "-j", "-4", "route", "show", "table", "all"]):
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=30)
        try:
            entries = json.loads(proc.stdout) if proc.returncode == 0 else None
        except json.JSONDecodeError:
            entries = None
        if not isinstance(entries, list):
            pytest.skip(f"cannot list the host's addresses and routes with {' '.join(argv)}: "
                        f"{proc.stderr.strip() or proc.stdout.strip()[:200]}")
        for entry in entries:
            prefixes = [f"{a['local']}/{a.get('prefixlen', 32)}" for a in entry.get("addr_info", [])
                        if a.get("family") == "inet" and "local" in a]
            if entry.get("dst") not in (None, "default"):
                prefixes.append(entry["dst"])
            for prefix in prefixes:
                try:
                    net = ipaddress.ip_network(prefix, strict=False)
                except ValueError:
                    continue
                if net.version == 4 and net.prefixlen >= 8:
                    used.append(net)
    return used


def _unused_subnet() -> ipaddress.IPv4Network:
    """The first of ``VETH_SUBNETS`` that no address or route of the host overlaps (else skip)."""
    used = _host_ipv4_networks()
    for subnet in VETH_SUBNETS:
        if not any(subnet.overlaps(net) for net in used):
            return subnet
    pytest.skip(f"every subnet of {VETH_SUBNETS[0]} .. {VETH_SUBNETS[-1]} overlaps an address or a "
                "route of this host: no private subnet for the veth pair")


@contextlib.contextmanager
def _subnet_lock():
    """Held while a subnet is chosen and taken, so two runs side by side do not take the same."""
    with open(Path(tempfile.gettempdir()) / "foxhunt-test-veth-subnet.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def test_a_host_in_its_own_network_namespace_with_curve(tmp_path):
    """The field host in its own network stack (a veth pair on an unused 10.214.x.0/24), every
    link CURVE."""
    ns = _netns_or_skip()
    veth = (f"{ns}a", f"{ns}b")

    def ip(*argv: str, netns: str | None = None) -> None:
        cmd = ["ip", "netns", "exec", netns, "ip", *argv] if netns else ["ip", *argv]
        subprocess.run(cmd, check=True, capture_output=True)

    try:
        ip("link", "add", veth[0], "type", "veth", "peer", "name", veth[1])
        ip("link", "set", veth[1], "netns", ns)
        with _subnet_lock():  # chosen and taken at once: a run beside this one sees it in use
            subnet = _unused_subnet()
            control, field = (str(subnet.network_address + k) for k in (1, 2))
            ip("addr", "add", f"{control}/{subnet.prefixlen}", "dev", veth[0])
        ip("link", "set", veth[0], "up")
        ip("addr", "add", f"{field}/{subnet.prefixlen}", "dev", veth[1], netns=ns)
        ip("link", "set", veth[1], "up", netns=ns)
        ip("link", "set", "lo", "up", netns=ns)
        from vusrp.security import create_keys

        create_keys(tmp_path / "keys")
        path = tmp_path / "split.toml"
        path.write_text(split_scenario(control=control, field=field, port_base=_free_port_base(), curve="keys"))
        outs = {h: tmp_path / h for h in ("field", "ground")}
        procs = {"field": start_host(path, "field", outs["field"], prefix=("ip", "netns", "exec", ns)),
                 "ground": start_host(path, "ground", outs["ground"])}
        finish(procs, outs)
        assert (outs["ground"] / "record.jsonl").read_bytes() == one_host_record(tmp_path)
    finally:
        subprocess.run(["ip", "link", "del", veth[0]], capture_output=True)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
