"""The UAV vehicle emulator as its own process, commanded by a strategy's process (closed loop).

``python -m search.nodes.vehicle_server --rep ipc://.../vehicle --name uav1 --push ipc://.../poses``

The node owns the emulated multicopter (:class:`search.vehicle.Vehicle`): it answers commands on
a REP socket, one JSON object per message (``{"op": "step", "dt_s": 0.03276, "stamp_s": 3.276}``,
``{"op": "goto", "args": [e, n, u, yaw]}``, ``takeoff``, ``hold``, ``set_velocity``,
``set_heading``, ``land``, ``set_speed``, ``state``, ``stop``), replies with the vehicle's whole
state, and after every ``step`` pushes the new pose (``channel.emulator_poses.pose_message``,
numbered, stamped ``stamp_s``) to the channel emulator, as a vehicle does. A bad request gets
``{"error": ...}`` and the node goes on.

:class:`RemoteVehicle` is the strategy side: a :class:`~search.vehicle.Vehicle` whose commands
and steps run in the node and whose state is the node's last reply, so the drone API, the safety
checker and the mission loop use it unchanged. JSON carries floats exactly (shortest repr), so
the node's kinematics are bit for bit those of an in-process vehicle.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import signal
import sys
from collections.abc import Sized

import zmq

from channel.emulator_poses import pose_message

from ..errors import SearchError
from ..vehicle import Vehicle
from ._stopping import send_or_stop

__all__ = ["RemoteVehicle", "VehicleNodeError", "main", "STATE_FIELDS"]

log = logging.getLogger("search.nodes.vehicle_server")

STATE_FIELDS = ("t_s", "e", "n", "u", "ve", "vn", "vu", "yaw_deg", "roll_deg", "pitch_deg", "_tilt_e", "_tilt_n",
                "mode", "target", "cmd_velocity", "speed_mps", "yaw_target_deg", "path_m")
_TUPLES = ("target", "cmd_velocity")
_COMMANDS = ("takeoff", "goto", "hold", "set_velocity", "set_heading", "land")
MAX_REQUEST_BYTES = 4096


class VehicleNodeError(SearchError):
    """The vehicle node refused a command or did not answer."""


class _Stopped(Exception):
    """A signal asked the node to end while it waited to push a pose (the emulator gone, queue full)."""


def state_of(vehicle: Vehicle) -> dict:
    """The vehicle's state as a JSON-ready dict (every field that :meth:`Vehicle.step` reads or writes)."""
    return {name: getattr(vehicle, name) for name in STATE_FIELDS}


def load_state(vehicle: Vehicle, state: dict) -> None:
    """Set *vehicle*'s fields from :func:`state_of` output (lists back to tuples)."""
    for name in STATE_FIELDS:
        value = state[name]
        object.__setattr__(vehicle, name, tuple(value) if name in _TUPLES else value)


def _finite(value, what: str) -> float:
    """*value* as a finite float; ``ValueError`` (``OverflowError`` for an int beyond the float range) if not."""
    if isinstance(value, bool):
        raise TypeError(f"{what}={value!r} must be a number")
    f = float(value)
    if not math.isfinite(f):
        raise ValueError(f"{what}={f!r} must be finite")
    return f


def _args(request: dict) -> list:
    args = request.get("args", [])
    if not isinstance(args, list):
        raise TypeError(f"'args' must be a list, got {type(args).__name__}")
    return args


def _handle(vehicle: Vehicle, request: dict, push: zmq.Socket, seq: list[int], name: str,
            stopping: Sized = ()) -> dict:
    """Run one request on *vehicle*; raise :class:`_Stopped` if *stopping* is set while a pose waits.

    Every argument is checked before the vehicle changes: a non-finite one would leave it in a
    state no later step could send a pose of.
    """
    op = request.get("op")
    if op == "step":
        dt_s = _finite(request["dt_s"], "dt_s")
        if not 0 < dt_s <= 1.0:
            raise ValueError(f"dt_s={dt_s!r} must be in (0, 1] s")
        stamp = request.get("stamp_s")
        if stamp is not None:
            stamp = _finite(stamp, "stamp_s")
        vehicle.step(dt_s)
        pose = vehicle.pose()
        if stamp is not None:   # the period's exact end in samples: the emulator's block boundary
            pose = dataclasses.replace(pose, t_s=stamp)
        # lossless, so it waits at the high-water mark, but a blocking send would swallow SIGTERM
        if not send_or_stop(push, pose_message(name, pose, seq=seq[0]), stopping):
            raise _Stopped
        seq[0] += 1
    elif isinstance(op, str) and op in _COMMANDS:
        getattr(vehicle, op)(*[_finite(a, f"{op} argument") if a is not None else None for a in _args(request)])
    elif op == "set_speed":
        vehicle.speed_mps = _finite(_args(request)[0], "set_speed argument")
    elif op not in ("state", "stop"):
        raise ValueError(f"unknown op {op!r}")
    return {"state": state_of(vehicle)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m search.nodes.vehicle_server", description=__doc__.splitlines()[0])
    p.add_argument("--rep", required=True, help="address to bind for commands (REP)")
    p.add_argument("--push", required=True, help="the channel emulator's pose address (PUSH connects)")
    p.add_argument("--name", default="uav1", help="vehicle name in the pose messages")
    p.add_argument("--east", type=float, default=0.0, help="start east of home (m)")
    p.add_argument("--north", type=float, default=0.0, help="start north of home (m)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Serve one vehicle until ``stop``, SIGTERM or SIGINT; return the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s vehicle %(levelname)s %(message)s", stream=sys.stderr)
    from vusrp.security import check_bind_address, remove_ipc_file

    try:
        check_bind_address(args.rep, False)
    except Exception as exc:
        print(f"vehicle_server: --rep {args.rep}: {exc}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.east) and math.isfinite(args.north)):
        # a NaN start position ended in a traceback at the first pose's JSON
        print(f"vehicle_server: --east {args.east!r} --north {args.north!r}: need finite metres", file=sys.stderr)
        return 2
    vehicle = Vehicle(east_m=args.east, north_m=args.north)
    ctx = zmq.Context()
    rep = ctx.socket(zmq.REP)
    rep.linger = 0
    rep.setsockopt(zmq.MAXMSGSIZE, MAX_REQUEST_BYTES)
    rep.rcvtimeo = 200
    try:
        rep.bind(args.rep)
    except zmq.ZMQError as exc:
        print(f"vehicle_server: --rep {args.rep}: {exc}", file=sys.stderr)
        rep.close(0)
        ctx.term()
        return 2
    push = ctx.socket(zmq.PUSH)
    push.linger = 2000
    try:
        push.connect(args.push)
    except zmq.ZMQError as exc:
        print(f"vehicle_server: --push {args.push}: {exc}", file=sys.stderr)
        push.close(0)
        rep.close(0)
        remove_ipc_file(args.rep)
        ctx.term()
        return 2
    seq = [0]
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(True))
    served = bad = 0
    try:
        if send_or_stop(push, pose_message(args.name, vehicle.pose(), seq=seq[0]), stopping):  # its pose at t = 0
            seq[0] += 1
        while not stopping:
            try:
                raw = rep.recv()
            except zmq.Again:
                continue
            op = None
            try:
                request = json.loads(raw)
                if not isinstance(request, dict):
                    raise ValueError("a request is a JSON object")
                op = request.get("op")
                reply = _handle(vehicle, request, push, seq, args.name, stopping)
            except _Stopped:
                break
            except (ValueError, KeyError, TypeError, IndexError, OverflowError, RecursionError) as exc:
                # OverflowError: float() of an int beyond the float range (JSON allows 10**400);
                # RecursionError: JSON nested too deep for the decoder; never fatal
                bad += 1
                log.warning("bad request dropped (%s); %d so far", exc, bad)
                reply = {"error": f"{type(exc).__name__}: {str(exc)[:200]}"}
            rep.send(json.dumps(reply).encode())
            served += 1
            if op == "stop":
                break
    finally:
        log.info("%d requests served, %d bad, %d poses sent", served, bad, seq[0])
        rep.close(0)
        remove_ipc_file(args.rep)  # an ipc:// bind leaves its socket file behind
        push.close()
        ctx.term()
    return 0


class RemoteVehicle(Vehicle):
    """A :class:`Vehicle` whose every command and step runs in a vehicle node (see the module doc).

    Parameters
    ----------
    addr : str
        The node's REP address.
    samples_per_step, rate_hz : int, float
        Each step is one sounder period: its pose is stamped at ``steps * samples_per_step /
        rate_hz``, the period's exact end in samples (the emulator's block boundary).
    timeout_s : float
        How long one request may wait for the node before :class:`VehicleNodeError`.
    """

    def __init__(self, addr: str, samples_per_step: int, rate_hz: float, timeout_s: float = 30.0) -> None:
        object.__setattr__(self, "_sock", None)
        super().__init__()
        self._steps = 0
        self._samples_per_step = int(samples_per_step)
        self._rate_hz = float(rate_hz)
        self._ctx = zmq.Context()
        sock = self._ctx.socket(zmq.REQ)
        sock.linger = 0
        sock.rcvtimeo = int(timeout_s * 1000)
        sock.sndtimeo = int(timeout_s * 1000)
        sock.connect(addr)
        object.__setattr__(self, "_sock", sock)
        self._addr = addr
        self._call("state")

    def __setattr__(self, name: str, value) -> None:
        # the drone sets the goto speed as an attribute: the node's vehicle must get it too
        if name == "speed_mps" and self.__dict__.get("_sock") is not None:
            self._call("set_speed", float(value))
            return
        object.__setattr__(self, name, value)

    def _call(self, op: str, *args, **extra) -> None:
        request = {"op": op, **extra}
        if args:
            request["args"] = list(args)
        try:
            self._sock.send(json.dumps(request).encode())
            reply = json.loads(self._sock.recv())
        except zmq.Again as exc:
            raise VehicleNodeError(f"vehicle node at {self._addr} did not answer {op!r}") from exc
        if "error" in reply:
            raise VehicleNodeError(f"vehicle node at {self._addr} refused {op!r}: {reply['error']}")
        load_state(self, reply["state"])

    def step(self, dt_s: float) -> None:
        self._steps += 1
        self._call("step", dt_s=float(dt_s), stamp_s=self._steps * self._samples_per_step / self._rate_hz)

    def takeoff(self, alt_m: float) -> None:
        self._call("takeoff", float(alt_m))

    def goto(self, east_m: float, north_m: float, up_m: float, yaw_deg: float | None = None) -> None:
        self._call("goto", float(east_m), float(north_m), float(up_m), None if yaw_deg is None else float(yaw_deg))

    def hold(self) -> None:
        self._call("hold")

    def set_velocity(self, ve_mps: float, vn_mps: float, vu_mps: float) -> None:
        self._call("set_velocity", float(ve_mps), float(vn_mps), float(vu_mps))

    def set_heading(self, yaw_deg: float) -> None:
        self._call("set_heading", float(yaw_deg))

    def land(self) -> None:
        self._call("land")

    def close(self) -> None:
        """Ask the node to stop and close the socket (the node may already be gone)."""
        if self._sock is None:
            return
        try:
            self._sock.rcvtimeo = 1000
            self._call("stop")
        except VehicleNodeError:
            pass
        self._sock.close(0)
        object.__setattr__(self, "_sock", None)
        self._ctx.term()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
