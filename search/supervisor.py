"""Start, watch and stop the OS processes of a run: restart policies, health, one log per node.

Each node is a command line run as its own process (its own session, so a Ctrl-C at the
terminal reaches the supervisor only and the supervisor shuts the nodes down in order), with
stdout and stderr appended to ``logs/NAME.log``. The supervisor polls the processes:

* a node that exits 0 is done; when it is the *final* node (the strategy), the run is complete
  and the others are stopped; a run with no final node (a host of a multi-host scenario that
  does not hold the strategy) is complete once every node that is not a *service* (the vehicle
  emulators, which serve poses until stopped) is done;
* a node with policy ``always`` is restarted after a clean exit too, while it has restarts left;
  once they are used up, a clean exit leaves it done (never failed);
* a node that exits non-zero (or is killed) is restarted after ``backoff_s`` if its policy
  allows (``on-failure``, ``always``) and it has restarts left; otherwise the run fails: every
  node is stopped and the error names the node, its exit status and the end of its log;
* a node with a heartbeat file (the channel emulator rewrites its stats every second) that
  goes stale for ``heartbeat_timeout_s`` is hung: it is killed and handled as a failure. Until
  a node has written its first heartbeat it is starting (imports, JIT caches, building its
  channel realisations), which on a loaded machine can take far longer than a heartbeat
  period: it is hung only after ``startup_timeout_s`` without one.

``status.json`` in the run folder always holds every node's pid, state, restarts and exit
codes (tests and people read it to find a process); the final one is written after every node
has been polled, so a node that exited on its own shows its real state and exit code. Stopping
sends SIGTERM, waits ``grace_s``, then SIGKILL. SIGINT and SIGTERM stop the run (status 130),
and so does SIGHUP (the terminal closed; status 129, as a shell reports it): the nodes run in
their own sessions, so the supervisor is the only one that hears the hang-up.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError, SearchError

__all__ = ["NodeAddresses", "NodeSpec", "NodeState", "RunFailed", "STOP_STATUS", "Supervisor", "log_tail"]

log = logging.getLogger("search.supervisor")

# The signals that stop a run, and the exit status each gives. SIGHUP (the terminal closed)
# must stop the nodes too: they run in their own sessions, so the hang-up reaches only the
# supervisor, and its default action would kill it and leave every node running. 129 = 128 +
# SIGHUP, as a shell reports it; SIGTERM keeps the 130 it always gave.
STOP_STATUS: dict[int, int] = {signal.SIGINT: 130, signal.SIGTERM: 130}
if hasattr(signal, "SIGHUP"):  # POSIX only
    STOP_STATUS[signal.SIGHUP] = 128 + signal.SIGHUP


MAX_PORT_TRIES = 100  # bind-to-0 attempts for one tcp port before giving up


MAX_IPC_PATH_BYTES = 107   # a Unix socket path's limit (sun_path) less its final NUL


class NodeAddresses:
    """Socket addresses for nodes: ``ipc://`` paths in a private folder, or free loopback tcp ports.

    A tcp port is found by binding a probe socket to port 0 and closing it. ``reserve(names)``
    chooses the ports of all *names* together: every probe stays bound until the last port is
    chosen, so the kernel cannot hand one port out twice (a port released at once may come
    back on the very next bind-to-0). A port already given out is never given again, and one
    name always gets the same address. No probe is left open when a call returns, so the
    caller or its nodes can bind every address at once.
    """

    def __init__(self, transport: str) -> None:
        self.transport = transport
        # ipc paths must stay short (about 100 bytes): a private folder under the temp dir
        self.folder = Path(tempfile.mkdtemp(prefix="fh-")) if transport == "ipc" else None
        self._given: dict[str, str] = {}
        self._ports: set[int] = set()

    def __call__(self, name: str) -> str:
        if self.transport == "ipc":
            path = f"{self.folder}/{name}"
            if len(path.encode()) > MAX_IPC_PATH_BYTES:
                # libzmq refuses it at bind time, after the nodes have been set up
                raise ConfigError(f"ipc socket path {path} is longer than {MAX_IPC_PATH_BYTES} bytes (the "
                                  f"temporary folder {self.folder.parent} is too deep): set a shorter TMPDIR "
                                  "or use the tcp transport")
            return f"ipc://{path}"
        if name not in self._given:
            self.reserve([name])
        return self._given[name]

    def reserve(self, names: list[str]) -> None:
        """Choose the tcp ports of every name in *names* together (nothing for ipc)."""
        if self.transport == "ipc":
            return
        probes: list[socket.socket] = []
        try:
            for name in names:
                if name not in self._given:
                    port, probe = self._probe_port()
                    probes.append(probe)
                    self._given[name] = f"tcp://127.0.0.1:{port}"
        finally:
            for probe in probes:  # released only now: the nodes bind them
                probe.close()

    def _probe_port(self) -> tuple[int, socket.socket]:
        """A loopback port that no address of this run has, and the open socket that holds it."""
        for _ in range(MAX_PORT_TRIES):
            probe = socket.socket()
            try:
                probe.bind(("127.0.0.1", 0))
                port = probe.getsockname()[1]
            except OSError:
                probe.close()
                raise
            if port not in self._ports:
                self._ports.add(port)
                return port, probe
            probe.close()  # one given out earlier (its probe is closed): the kernel may reuse it
        raise SearchError(f"no free loopback tcp port after {MAX_PORT_TRIES} tries")

    def cleanup(self) -> None:
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)


class RunFailed(SearchError):
    """A node failed for good (the message names it)."""


@dataclass(frozen=True)
class NodeSpec:
    """How to run and supervise one node."""

    name: str
    argv: tuple[str, ...]
    policy: str = "on-failure"  # never | on-failure | always
    max_restarts: int = 3
    backoff_s: float = 0.5
    final: bool = False  # its clean exit completes the run
    heartbeat: Path | None = None
    heartbeat_timeout_s: float = 30.0
    startup_timeout_s: float = 180.0  # no first heartbeat within this: hung
    service: bool = False  # serves others until stopped: never holds up completion


@dataclass
class NodeState:
    spec: NodeSpec
    proc: subprocess.Popen | None = None
    state: str = "pending"  # pending | running | done | restarting | failed | stopped
    restarts: int = 0
    exit_codes: list[int] = field(default_factory=list)
    restart_at: float = 0.0
    started_at: float = 0.0
    started_wall: float = 0.0  # time.time() at spawn: a heartbeat older than this is a previous run's


def log_tail(path: Path, lines: int = 8) -> str:
    try:
        text = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


class Supervisor:
    """Runs a set of nodes until the final one completes, one fails for good, or a stop signal."""

    def __init__(self, nodes: list[NodeSpec], run_dir: Path, *, env: dict | None = None, grace_s: float = 5.0,
                 poll_s: float = 0.1) -> None:
        names = [n.name for n in nodes]
        if len(set(names)) != len(names):
            raise SearchError(f"node names must be unique: {names}")
        # with no final node the run completes when every non-service node is done: without one
        # it would never complete (the supervisor would wait for ever)
        if not any(n.final or not n.service for n in nodes):
            raise SearchError(f"nothing would complete the run: no node that is final or not a service "
                              f"(nodes: {', '.join(names) or 'none'})")
        self.nodes = [NodeState(n) for n in nodes]
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.grace_s = grace_s
        self.poll_s = poll_s
        self.stop_requested = False
        self.stop_signal: int | None = None  # the first stop signal received
        self.events: list[dict] = []

    # ---- processes ------------------------------------------------------------------------
    def _spawn(self, node: NodeState) -> None:
        logfile = self.log_dir / f"{node.spec.name}.log"
        with open(logfile, "a", encoding="utf-8") as out:
            out.write(f"--- start {node.restarts} at {time.strftime('%H:%M:%S')}: {' '.join(node.spec.argv)}\n")
            out.flush()
            try:
                node.proc = subprocess.Popen(list(node.spec.argv), stdout=out, stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
            except OSError as exc:   # e.g. E2BIG: an argument list over the system's limit
                raise RunFailed(f"node {node.spec.name!r} could not start: {exc}") from exc
        node.state = "running"
        node.started_at = time.monotonic()
        node.started_wall = time.time()
        self._event(node, "started", pid=node.proc.pid)

    def _event(self, node: NodeState, what: str, **extra) -> None:
        entry = {"t_wall": round(time.time(), 3), "node": node.spec.name, "event": what, **extra}
        self.events.append(entry)
        log.info("%s: %s %s", node.spec.name, what, extra or "")

    def status(self) -> dict:
        return {"nodes": {n.spec.name: {"pid": n.proc.pid if n.proc else None, "state": n.state,
                                        "restarts": n.restarts, "exit_codes": n.exit_codes}
                          for n in self.nodes},
                "events": self.events[-200:]}

    def write_status(self) -> None:
        path = self.run_dir / "status.json"
        tmp = path.with_name("status.json.tmp")
        tmp.write_text(json.dumps(self.status(), indent=1))
        os.replace(tmp, path)

    def _stale(self, node: NodeState) -> bool:
        spec = node.spec
        if spec.heartbeat is None:
            return False
        running_s = time.monotonic() - node.started_at
        try:
            beat = spec.heartbeat.stat().st_mtime
        except OSError:
            beat = None
        if beat is None or beat < node.started_wall:  # still starting: no heartbeat of its own yet
            return running_s > spec.startup_timeout_s
        return time.time() - beat > spec.heartbeat_timeout_s

    def stop_all(self) -> None:
        """SIGTERM every live node (in reverse start order), SIGKILL what is left after the grace time.

        Then every node still marked ``running`` gets its real state: ``stopped`` with its exit
        code when it was stopped here; ``done`` or ``failed`` with its exit code when it had
        exited on its own since the last poll (the loop returns as soon as one node completes
        or fails the run, before it has polled the others). A pending restart is cancelled
        (``stopped``).
        """
        live = [n for n in reversed(self.nodes) if n.proc is not None and n.proc.poll() is None]
        for n in live:
            try:
                os.killpg(n.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + self.grace_s
        for n in live:
            try:
                n.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(n.proc.pid, signal.SIGKILL)
                except ProcessLookupError:  # it exited just now
                    pass
                n.proc.wait()
            if n.state == "running":
                n.state = "stopped"
                n.exit_codes.append(n.proc.returncode)
        for n in self.nodes:
            if n.state == "running" and n.proc is not None:
                rc = n.proc.wait()  # not live above: it had already exited, so this returns at once
                n.exit_codes.append(rc)
                n.state = "done" if rc == 0 else "failed"
                self._event(n, "exited", code=rc)
            elif n.state == "restarting":
                n.state = "stopped"
        self.write_status()

    def _complete_without_final(self) -> bool:
        if any(n.spec.final for n in self.nodes):
            return False
        workers = [n for n in self.nodes if not n.spec.service]
        return bool(workers) and all(n.state == "done" for n in workers)

    # ---- the loop -------------------------------------------------------------------------
    def run(self, timeout_s: float | None = None) -> int:
        """Start every node and supervise.

        Returns
        -------
        int
            0 (complete), or the status of a stop signal (``STOP_STATUS``: 130 for SIGINT and
            SIGTERM, 129 for SIGHUP), every node stopped.

        Raises
        ------
        RunFailed
            When a node failed for good or the run timed out (after stopping every node).
        """
        def on_signal(signum, frame):  # noqa: ARG001
            self.stop_requested = True
            if self.stop_signal is None:
                self.stop_signal = signum

        old = {s: signal.signal(s, on_signal) for s in STOP_STATUS}
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        try:
            for node in self.nodes:
                self._spawn(node)
            self.write_status()
            while True:
                if self.stop_requested:
                    log.warning("stop requested: shutting the nodes down")
                    self.stop_all()
                    return STOP_STATUS.get(self.stop_signal, 130)
                if deadline is not None and time.monotonic() > deadline:
                    self.stop_all()
                    raise RunFailed(f"the run did not complete within {timeout_s:g} s")
                now = time.monotonic()
                for node in self.nodes:
                    if node.state == "restarting" and now >= node.restart_at:
                        self._spawn(node)
                        continue
                    if node.state != "running":
                        continue
                    if self._stale(node):
                        self._event(node, "hung", heartbeat=str(node.spec.heartbeat))
                        os.killpg(node.proc.pid, signal.SIGKILL)
                        node.proc.wait()
                    rc = node.proc.poll()
                    if rc is None:
                        continue
                    node.exit_codes.append(rc)
                    self._event(node, "exited", code=rc)
                    if rc == 0 and node.spec.final:
                        node.state = "done"
                        self.write_status()
                        self.stop_all()
                        return 0
                    if rc == 0 and node.spec.policy != "always":
                        node.state = "done"
                        continue
                    allowed = node.spec.policy == "always" or (node.spec.policy == "on-failure" and rc != 0)
                    if allowed and node.restarts < node.spec.max_restarts:
                        node.restarts += 1
                        node.state = "restarting"
                        node.restart_at = now + node.spec.backoff_s
                        self._event(node, "restarting", attempt=node.restarts)
                        continue
                    if rc == 0:  # "always" with no restarts left: a clean exit is still done, not a failure
                        node.state = "done"
                        continue
                    node.state = "failed"
                    self.write_status()
                    self.stop_all()
                    why = f"exit status {rc}" if rc >= 0 else f"killed by signal {-rc}"
                    more = "" if node.restarts == 0 else f" after {node.restarts} restarts"
                    raise RunFailed(f"node {node.spec.name!r} failed for good ({why}{more}); the end of "
                                    f"{self.log_dir / (node.spec.name + '.log')}:\n"
                                    f"{log_tail(self.log_dir / (node.spec.name + '.log'))}")
                if self._complete_without_final():
                    self.write_status()
                    self.stop_all()
                    return 0
                self.write_status()
                time.sleep(self.poll_s)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            if any(n.proc is not None and n.proc.poll() is None for n in self.nodes):
                self.stop_all()
