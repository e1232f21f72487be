"""``foxhunt run SCENARIO.toml``: every node of a scenario as its own supervised OS process.

Nodes (see ``search/scenario.py`` for the file and ``search/nodes/`` for the node programs):
one ``tx-ROVER`` per rover (``python -m search tx --device type=zmq,...`` with its Gold code),
``channel`` (``python -m channel serve``), one ``vehicle-UAV`` and one ``rx-UAV`` per UAV, and
``strategy``, whose clean exit completes the run. They talk over ZeroMQ: ``ipc://`` sockets in a
private folder, or loopback ``tcp://`` ports (``transport``).

Outputs in ``--out`` (default ``./foxhunt-runs/NAME``): ``record.jsonl`` (the mission record),
``logs/NODE.log``, ``status.json`` (pids, states, restarts), ``channel-stats.json``, ``run.json``.

A scenario with ``[hosts]`` runs as one ``foxhunt run SCENARIO --host NAME`` per host (default
folder ``./foxhunt-runs/NAME/HOST``): each starts and supervises the nodes placed on its host, at
the fixed tcp addresses the file gives (``search.scenario``). The control host's run is complete
when the strategy is; another host's when its transmitters and receivers are done (its vehicle
emulators are services and are then stopped).

Exit status: 0 complete, 1 a node failed for good (the message names it) or the run timed
out, 2 a bad scenario or ``--out`` (refused before anything starts), 130 interrupted (Ctrl-C,
SIGTERM), 129 hung up (SIGHUP: the terminal closed); every node is stopped in each case.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from vusrp.endpoint import DEFAULT_WINDOW

from .cliargs import nonempty_path
from .errors import SearchError
from .scenario import RX_SEED_STRIDE, Scenario, load_scenario
from .supervisor import STOP_STATUS, NodeAddresses, NodeSpec, RunFailed, Supervisor

__all__ = ["main", "build_nodes", "build_parser", "ScenarioAddresses", "tx_extra_s"]

TX_EXTRA_S = 1.0  # transmitters run a little longer than the receivers need (at most)
RX_WINDOW_SAMPLES = DEFAULT_WINDOW  # the credit window of the rx nodes (their device args set none)


def tx_extra_s(sc: Scenario) -> float:
    """Seconds the transmitters (and vehicles) run past the mission length ``sc.seconds``.

    In lockstep a transmitter sends only what the channel takes, and the channel runs ahead of
    a receiver only by the receiver's credit window (``RX_WINDOW_SAMPLES``, plus the window it
    grants each transmitter). Past that, a transmitter waits for credit that never comes once
    the receiver is done and the control host stops the channel; on another host it holds that
    host's run up until ``--timeout`` (at 8 MS/s one second is 8e6 samples, the window 2**22).
    So in lockstep the extra is at most half the window: margin for the credit a receiver has
    not yet granted when it stops, and still far more than the one channel block (16384
    samples) the receivers need past the end. At 2 MS/s and below it stays the full second. In
    realtime a sender never waits for credit (it drops at the high-water mark), and the second
    covers the processes' start-up skew.
    """
    if sc.clock != "lockstep":
        return TX_EXTRA_S
    return min(TX_EXTRA_S, 0.5 * RX_WINDOW_SAMPLES / sc.rate_hz)


class ScenarioAddresses:
    """The fixed tcp addresses of a multi-host scenario: each bound socket on its binder's host
    interface, at ``port_base`` + its index in ``Scenario.address_names()``."""

    def __init__(self, sc: Scenario) -> None:
        # IPv4 only: the scenario refuses IPv6 host addresses (no socket enables zmq.IPV6)
        self._addresses = {name: f"tcp://{sc.hosts[sc.binder_host(name)]}:{sc.port_base + k}"
                           for k, name in enumerate(sc.address_names())}

    def __call__(self, name: str) -> str:
        return self._addresses[name]

    def cleanup(self) -> None:
        """Nothing to remove (kept for the interface of ``NodeAddresses``)."""


def build_nodes(sc: Scenario, run_dir: Path, addr, *, python: str = sys.executable,
                host: str | None = None) -> list[NodeSpec]:
    """The node command lines of scenario *sc* (addresses from *addr(name)*); only those placed on
    *host* when it is given."""
    sv = sc.supervise
    clock = sc.clock
    curve = sc.curve_dir
    dev_curve = f",curve={curve}" if curve else ""  # vusrp device arg
    node_curve = ["--curve", curve] if curve else []
    strategy_addr, strategy_poses, poses_addr = addr("strategy"), addr("strategy-poses"), addr("poses")
    tx_addrs = {r.name: addr(f"tx-{r.name}") for r in sc.rovers}
    extra_s = tx_extra_s(sc)
    rx_addrs = {u.name: addr(f"rx-{u.name}") for u in sc.uavs}

    def spec(name: str, argv: list[str], **kw) -> NodeSpec:
        return NodeSpec(name, tuple(argv), policy=sv.policy(name), max_restarts=sv.max_restarts,
                        backoff_s=sv.backoff_s, **kw)

    nodes = [spec("strategy", [python, "-m", "search.nodes.strategy", "--pull", strategy_addr, "--poses",
                               strategy_poses, *sum((["--uav", u.name] for u in sc.uavs), []),
                               *sum((["--rover", r.name] for r in sc.rovers), []),
                               "--record", str(run_dir / "record.jsonl"), "--name", sc.strategy.name,
                               *(["--raise-at", repr(sc.strategy.raise_at_s)]
                                 if sc.strategy.raise_at_s != float("inf") else []), *node_curve], final=True)]
    for r in sc.rovers:
        nodes.append(spec(f"tx-{r.name}", [
            python, "-m", "search", "tx", "--device", f"type=zmq,addr={tx_addrs[r.name]},clock={clock}{dev_curve}",
            "--seconds", repr(sc.seconds + extra_s), "--gold", str(r.gold), "--sample-rate", repr(sc.rate_hz),
            "--timeout", "3600"]))
    channel = [python, "-m", "channel", "serve", "--profile", sc.profile, "--clock", clock, "--seed", str(sc.seed),
               "--rate", repr(sc.rate_hz), "--poses", poses_addr, "--rx-timeout", "3",
               "--stats", str(run_dir / "channel-stats.json"), *node_curve]
    for r in sc.rovers:
        channel += ["--tx", f"name={r.name},addr={tx_addrs[r.name]},east={r.east_m!r},north={r.north_m!r},"
                            f"up={r.up_m!r}"]
    for u in sc.uavs:
        e, n = u.waypoints[0]
        channel += ["--rx", f"name={u.name},addr={rx_addrs[u.name]},vehicle={u.name},east={e!r},north={n!r},"
                            f"up={u.alt_m!r}"]
    nodes.append(spec("channel", channel, heartbeat=run_dir / "channel-stats.json", heartbeat_timeout_s=30.0))
    for j, u in enumerate(sc.uavs):
        nodes.append(spec(f"vehicle-{u.name}", [
            python, "-m", "search.nodes.vehicle", "--name", u.name,
            "--waypoints=" + ";".join(f"{e!r},{n!r}" for e, n in u.waypoints), "--alt", repr(u.alt_m),
            "--speed", repr(u.speed_mps), "--seconds", repr(sc.seconds + extra_s), "--push", poses_addr,
            "--push", strategy_poses, "--clock", clock, *node_curve], service=True))
        nodes.append(spec(f"rx-{u.name}", [
            python, "-m", "search.nodes.rx", "--device",
            f"type=zmq,addr={rx_addrs[u.name]},clock={clock},seed={sc.seed * RX_SEED_STRIDE + j}{dev_curve}",
            "--uav", u.name,
            *sum((["--rover", f"{r.name}:{r.gold}"] for r in sc.rovers), []), "--seconds", repr(sc.seconds),
            "--rate", repr(sc.rate_hz), "--mode", sc.rx_mode, "--push", strategy_addr, *node_curve]))
    if host is not None:
        nodes = [n for n in nodes if sc.node_host(n.name) == host]
    return nodes


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt run", description=(
        "Run a scenario (TOML) as supervised separate processes: rover transmitters, the channel emulator, "
        "UAV vehicles and receivers, the strategy."))
    p.add_argument("scenario", type=Path, help="scenario TOML (see docs/scenarios/)")
    p.add_argument("--out", type=nonempty_path, default=None, help="run folder (default ./foxhunt-runs/NAME)")
    p.add_argument("--timeout", type=float, default=None, help="fail the run after this many wall seconds")
    p.add_argument("--host", default=None, help="run only the nodes the scenario's [hosts] places on this host "
                   "(required when it names several)")
    p.add_argument("--check", action="store_true", help="validate the scenario, print the nodes, start nothing")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    """``foxhunt run``; returns the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s run %(levelname)s %(message)s", stream=sys.stderr)
    try:
        sc = load_scenario(args.scenario)
        if args.timeout is not None and not args.timeout > 0:
            raise SearchError(f"--timeout={args.timeout} must be > 0")
        host = _chosen_host(sc, args.host)
    except SearchError as exc:
        print(f"foxhunt run: error: {exc}", file=sys.stderr)
        return 2
    default_dir = Path("foxhunt-runs") / sc.name / host if sc.multi_host else Path("foxhunt-runs") / sc.name
    what = "--out" if args.out is not None else "the default run folder"
    try:
        run_dir = (args.out or default_dir).resolve()
    except (OSError, ValueError) as exc:  # a NUL in the path, a symlink loop
        print(f"foxhunt run: error: {what} {args.out or default_dir}: {exc}", file=sys.stderr)
        return 2
    addresses = ScenarioAddresses(sc) if sc.multi_host else NodeAddresses(sc.transport)
    try:
        if isinstance(addresses, NodeAddresses):  # tcp: all ports chosen together, no two the same
            addresses.reserve(sc.address_names())
        nodes = build_nodes(sc, run_dir, addresses, host=host if sc.multi_host else None)
        if args.check:
            for n in nodes:
                print(f"{n.name}: {' '.join(n.argv)}")
            return 0
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "run.json").write_text(json.dumps({"scenario": str(sc.path), "host": host, "nodes": {
                n.name: {"argv": list(n.argv), "policy": n.policy} for n in nodes}}, indent=1))
            supervisor = Supervisor(nodes, run_dir)
        except (OSError, ValueError) as exc:  # --out under a regular file, not writable, a NUL in it
            print(f"foxhunt run: error: {what} {run_dir}: cannot create the run folder: {exc}", file=sys.stderr)
            return 2
        started = time.monotonic()
        try:
            status = supervisor.run(args.timeout)
        except RunFailed as exc:
            print(f"foxhunt run: error: {exc}", file=sys.stderr)
            status = 1
        summary = {"scenario": str(sc.path), "host": host, "run_dir": str(run_dir), "status": status,
                   "wall_s": round(time.monotonic() - started, 3), "nodes": supervisor.status()["nodes"]}
        stats_path = run_dir / "channel-stats.json"
        if stats_path.exists():
            try:
                summary["channel"] = json.loads(stats_path.read_text())
            except ValueError:
                pass
        try:
            if args.json:
                print(json.dumps(summary))
            elif status == 0 and host == sc.host:
                print(f"foxhunt run: {sc.name} complete in {summary['wall_s']:.1f} s; record "
                      f"{run_dir / 'record.jsonl'}", file=sys.stderr)
            elif status == 0:
                print(f"foxhunt run: {sc.name} on host {host}: every node done in {summary['wall_s']:.1f} s",
                      file=sys.stderr)
            elif status in STOP_STATUS.values():
                print("foxhunt run: interrupted; every node stopped", file=sys.stderr)
        except OSError:  # after a SIGHUP the terminal may be gone: the status still tells
            pass
        return status
    finally:
        addresses.cleanup()


def _chosen_host(sc: Scenario, host: str | None) -> str:
    """The host this ``foxhunt run`` stands for: ``--host``, or the one host of the scenario."""
    if host is None:
        if len(sc.hosts) > 1:
            raise SearchError(f"{sc.path}: the scenario places nodes on hosts {', '.join(sc.hosts)}: run "
                              "'foxhunt run SCENARIO --host NAME' on each")
        return next(iter(sc.hosts))
    if host not in sc.hosts:
        raise SearchError(f"--host {host!r}: not a host of {sc.path} ({', '.join(sc.hosts)})")
    if not sc.nodes_on(host):  # nothing to run: the run could never complete
        used = [h for h in sc.hosts if sc.nodes_on(h)]
        raise SearchError(f"--host {host!r}: {sc.path} places no node on host {host!r} (nodes run on "
                          f"{', '.join(used)}); place a [[rover]] or [[uav]] there with host = {host!r}, "
                          "or do not run this host")
    return host


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
