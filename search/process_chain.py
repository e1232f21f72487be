"""The IQ signal chain as separate OS processes, behind the mission's chain interface.

``foxhunt mission --processes`` flies the same mission as ``--fidelity iq``, but the rover's
transmitter (``python -m search tx``), the channel emulator (``python -m channel serve``), the
UAV's receiver (``python -m search.nodes.rx``) and the UAV's vehicle emulator
(``python -m search.nodes.vehicle_server``) each run as their own process, wired over ZeroMQ
(``ipc://`` sockets in a private folder, or loopback ``tcp://``). The mission process is the
strategy node: the strategy commands the vehicle node through the usual drone API
(:class:`~search.nodes.vehicle_server.RemoteVehicle`), the vehicle node sends each period's pose
to the emulator, and the receiver node sends its measurements back.

Lockstep across processes: the emulator processes a period (``--block 65520``) only once the
transmitter has delivered it and the vehicle's pose track covers its end; the receiver node
reports, after each block it measured, how many samples it has consumed (``progress``). A batch of
periods is complete when the receiver has consumed all of its samples, so the strategy sees
exactly the measurements the receiver emitted by then, whatever the process timing: the same seed
gives the same mission record (over ``ipc`` and ``tcp`` alike). It is not the in-process IQ
mission's record bit for bit: the emulator draws its links' realisations from its own seed
streams and the receiver node's device adds its noise floor, so the two are alike in every
count (measurements, periods, lock) but their estimates differ by noise (a 20-s mission's final
error 19.8 against 19.7 m).

A node that exits early is a failure naming the node and the tail of its log.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zmq

from channel.geometry import Pose
from sounder import SounderConfig

from .chain import ChainMeasurement
from .errors import ConfigError, SearchError
from .nodes.vehicle_server import RemoteVehicle
from .supervisor import NodeAddresses, log_tail

__all__ = ["ProcessChain", "NodeFailed", "TRANSPORTS"]

TRANSPORTS = ("ipc", "tcp")
_MAX_MESSAGE_BYTES = 4096
_UAV, _ROVER = "uav1", "rover1"

log = logging.getLogger("search.process_chain")


class NodeFailed(SearchError):
    """A node of the process chain exited or stopped answering."""


class ProcessChain:
    """TX, channel emulator and RX as processes; ``process(periods)`` like the in-process chains.

    Parameters
    ----------
    profile : str
        Channel profile name or TOML path (the emulator loads it).
    seed : int
        The emulator's link seed and the receiver front end's seed.
    rover_pose : Pose
        The rover antenna (ENU, m).
    uav_pose : Pose
        The UAV at time 0 (the first pose sent).
    seconds : float
        How long the transmitter and the receiver run at most (the mission's longest duration).
    sounder : SounderConfig
        Waveform (rate, period).
    receiver_mode : {"fast", "aerpaw"}
        The receiver node's algorithm.
    gain_rx_db : float
        The receiver's gain (power scale).
    transport : {"ipc", "tcp"}
        Socket transport between the nodes.
    log_dir : Path, optional
        Where ``NODE.log`` files go (default: a temporary folder, removed on close).
    timeout_s : float
        Wall seconds a batch may wait for the receiver before the chain checks the nodes and fails.
    """

    fidelity = "iq"
    # receiver messages that were not valid (not a JSON object, a missing or malformed field): counted
    # and skipped, like the strategy node's bad_messages; class defaults so a bare instance has them too
    bad_messages: int = 0
    last_bad_message: str | None = None

    def __init__(self, *, profile: str, seed: int, rover_pose: Pose, uav_pose: Pose, seconds: float,
                 sounder: SounderConfig = SounderConfig(), receiver_mode: str = "fast", gain_rx_db: float = 30.0,
                 transport: str = "ipc", log_dir: Path | None = None, timeout_s: float = 120.0,
                 python: str = sys.executable) -> None:
        if transport not in TRANSPORTS:
            raise ConfigError(f"transport={transport!r}: choose one of {', '.join(TRANSPORTS)}")
        if receiver_mode not in ("fast", "aerpaw"):
            raise ConfigError(f"receiver_mode={receiver_mode!r}: choose 'fast' or 'aerpaw'")
        if not (math.isfinite(seconds) and seconds > 0):
            raise ConfigError(f"seconds={seconds!r}: must be > 0")
        self.sounder = sounder
        self.timeout_s = float(timeout_s)
        self.timing_s: dict[str, float] = {"wait_nodes": 0.0}
        self.gaps: list[dict] = []
        self.lost_samples = 0
        self._consumed = 0
        self._closed = False
        self._addresses = NodeAddresses(transport)
        self._folder = Path(tempfile.mkdtemp(prefix="fh-m-")) if log_dir is None else None
        self.log_dir = Path(log_dir) if log_dir is not None else self._folder
        self.log_dir.mkdir(parents=True, exist_ok=True)
        addr = self._addresses
        try:
            tx_addr, rx_addr, poses_addr, meas_addr, vehicle_addr = (addr(name) for name in
                                                                       ("tx", "rx", "poses", "meas", "vehicle"))
        except BaseException:   # e.g. an ipc path too long: leave no folder behind
            self._remove_folders()
            raise
        rate = repr(sounder.sample_rate_hz)
        self._ctx = zmq.Context()
        self._meas = self._ctx.socket(zmq.PULL)
        self._meas.linger = 0
        self._meas.setsockopt(zmq.MAXMSGSIZE, _MAX_MESSAGE_BYTES)
        self._meas.bind(meas_addr)
        run_s = repr(float(seconds) + 2 * sounder.period_s)
        self._argv = {
            "vehicle": [python, "-m", "search.nodes.vehicle_server", "--rep", vehicle_addr, "--push", poses_addr,
                        "--name", _UAV, "--east", repr(uav_pose.east_m), "--north", repr(uav_pose.north_m)],
            "tx": [python, "-m", "search", "tx", "--device", f"type=zmq,addr={tx_addr},clock=lockstep",
                   "--seconds", repr(float(seconds) + 1.0), "--gold", "0", "--sample-rate", rate,
                   "--timeout", "3600"],
            "channel": [python, "-m", "channel", "serve", f"--profile={profile}", "--clock", "lockstep",
                        "--seed", str(int(seed)), "--rate", rate, "--block", str(sounder.period_samples),
                        "--poses", poses_addr, "--rx-timeout", "3600",
                        "--tx", f"name={_ROVER},addr={tx_addr},east={rover_pose.east_m!r},"
                                f"north={rover_pose.north_m!r},up={rover_pose.up_m!r}",
                        "--rx", f"name={_UAV},addr={rx_addr},vehicle={_UAV},east={uav_pose.east_m!r},"
                                f"north={uav_pose.north_m!r},up={uav_pose.up_m!r}"],
            "rx": [python, "-m", "search.nodes.rx", "--device",
                   f"type=zmq,addr={rx_addr},clock=lockstep,seed={int(seed)}", "--uav", _UAV, "--rover",
                   f"{_ROVER}:0", "--seconds", run_s, "--rate", rate, "--mode", receiver_mode,
                   "--gain-rx", repr(float(gain_rx_db)), "--push", meas_addr, "--progress", "--timeout", "3600"],
        }
        self._procs: dict[str, subprocess.Popen] = {}
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            for name, argv in self._argv.items():
                with open(self.log_dir / f"{name}.log", "wb") as log:
                    self._procs[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=log,
                                                         stderr=subprocess.STDOUT, env=env,
                                                         start_new_session=True)
            self.vehicle = RemoteVehicle(vehicle_addr, sounder.period_samples, sounder.sample_rate_hz)
        except BaseException:
            self.close()
            raise

    # ---- the chain interface ------------------------------------------------------------------
    def process(self, periods: list[tuple[int, Pose, Pose]]) -> list[ChainMeasurement]:
        """The measurements the receiver emitted over *periods* (the vehicle node sent their poses)."""
        if not periods:
            return []
        need = (periods[-1][0] + 1) * self.sounder.period_samples
        t0 = time.perf_counter()
        waited_since = time.monotonic()
        out: list[ChainMeasurement] = []
        while self._consumed < need:
            if self._meas.poll(500):
                msg = self._read()
                if msg is not None:
                    waited_since = time.monotonic()
                    self._handle(msg, out)
                continue
            self._check_nodes()
            if time.monotonic() - waited_since > self.timeout_s:
                raise NodeFailed(f"process chain: the receiver node sent nothing for {self.timeout_s:.0f} s "
                                 f"(consumed {self._consumed} of {need} samples); rx log: "
                                 f"{log_tail(self.log_dir / 'rx.log')}")
        self.timing_s["wait_nodes"] += time.perf_counter() - t0
        return out

    def _read(self) -> dict | None:
        raw = self._meas.recv()
        try:
            msg = json.loads(raw)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
            self._bad(f"not JSON: {type(exc).__name__}: {str(exc)[:80]}")
            return None
        if not isinstance(msg, dict):
            self._bad(f"not a JSON object: {type(msg).__name__}")
            return None
        return msg

    def _bad(self, why: str) -> None:
        """Count one bad receiver message and log it (a bad message never ends the mission)."""
        self.bad_messages += 1
        self.last_bad_message = why
        log.warning("process chain: bad receiver message %d: %s", self.bad_messages, why)

    def _handle(self, msg: dict, out: list[ChainMeasurement]) -> None:
        try:
            self._handle_one(msg, out)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:  # OverflowError: int(Infinity)
            self._bad(f"{msg.get('type')!r} message: {type(exc).__name__}: {exc}")

    def _handle_one(self, msg: dict, out: list[ChainMeasurement]) -> None:
        # every field is converted before any state changes: a bad message leaves no trace but its count
        kind = msg.get("type")
        if kind == "m":
            def num(key: str) -> float:
                v = msg.get(key)
                return math.nan if v is None else float(v)

            out.append(ChainMeasurement(int(msg["period"]), num("power_db"), num("quality_db"), num("snr_db"),
                                        bool(msg.get("locked"))))
        elif kind == "progress":
            self._consumed = max(self._consumed, int(msg["samples"]))
        elif kind == "gap":
            lost = int(msg.get("lost_samples", 0))
            self.gaps.append(msg)
            self.lost_samples += lost

    def _check_nodes(self) -> None:
        for name, proc in self._procs.items():
            rc = proc.poll()
            if rc is not None:
                raise NodeFailed(f"process chain: node {name!r} exited with status {rc}; its log "
                                 f"({self.log_dir / (name + '.log')}): {log_tail(self.log_dir / (name + '.log'))}")

    # ---- shutting down ------------------------------------------------------------------------
    def close(self) -> None:
        """Stop every node (SIGTERM, then SIGKILL after 5 s) and remove the sockets (and temporary logs)."""
        if self._closed:
            return
        self._closed = True
        vehicle = getattr(self, "vehicle", None)
        if vehicle is not None:
            vehicle.close()
        for proc in self._procs.values():
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5.0
        for proc in self._procs.values():
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        self._meas.close(0)
        self._ctx.term()
        self._remove_folders()

    def _remove_folders(self) -> None:
        """Remove the ipc sockets' folder and the logs' temporary one (when log_dir was not given)."""
        self._addresses.cleanup()
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)

    def __enter__(self) -> ProcessChain:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
