"""A UAV vehicle node: flies its waypoints and pushes its poses (JSON) to the emulator and the strategy.

``python -m search.nodes.vehicle --name uav1 --waypoints 0,0;150,0 --alt 40 --speed 8 --seconds 6
--push ipc://.../poses --push ipc://.../strategy-poses --clock lockstep``

The trajectory is a function of time only (constant speed along the legs, then hovering at the
last waypoint), so a lockstep run is deterministic whatever the process timing: in lockstep
the poses are sent as fast as the sockets take them (PUSH waits at its high-water mark, but
never past a SIGTERM), in realtime at the wall clock. The poses are numbered (``seq``) and the last is sent with
``"final": true``. The node then stays up and re-sends its whole trajectory now and then
(without blocking), so that a restarted consumer (the channel emulator after a crash) gets
every pose again; consumers ignore the poses they already have. SIGTERM/SIGINT end it (status 0).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

import zmq

from channel.emulator_poses import pose_message
from channel.geometry import Pose

from ._stopping import send_or_stop, sleep_or_stop

__all__ = ["main", "pose_at", "DT_S"]

DT_S = 0.05  # pose period
MAX_SECONDS = 86400.0   # a day of poses (1.7 million messages, made before the first is sent)


def pose_at(waypoints: list[tuple[float, float]], alt_m: float, speed_mps: float, t_s: float) -> Pose:
    """Where the UAV is at *t_s*: along the legs at *speed_mps*, then hovering."""
    travelled = speed_mps * t_s
    for (e0, n0), (e1, n1) in zip(waypoints, waypoints[1:]):
        leg = math.hypot(e1 - e0, n1 - n0)
        if travelled <= leg and leg > 0:
            f = travelled / leg
            ve, vn = speed_mps * (e1 - e0) / leg, speed_mps * (n1 - n0) / leg
            yaw = math.degrees(math.atan2(e1 - e0, n1 - n0)) % 360.0
            return Pose(t_s, e0 + f * (e1 - e0), n0 + f * (n1 - n0), alt_m, 0.0, -3.0, yaw, ve, vn, 0.0)
        travelled -= leg
    e, n = waypoints[-1]
    return Pose(t_s, e, n, alt_m)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m search.nodes.vehicle", description=__doc__.splitlines()[0])
    p.add_argument("--name", required=True)
    p.add_argument("--waypoints", required=True, help="E,N;E,N;... in metres")
    p.add_argument("--alt", type=float, default=40.0)
    p.add_argument("--speed", type=float, default=8.0)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--push", action="append", required=True, help="a pose consumer's PULL address (repeat)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--curve", default="", metavar="DIR", help="CURVE keys: the push sockets are CURVE clients")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        waypoints = [tuple(float(v) for v in item.split(",")) for item in args.waypoints.split(";") if item]
        if not waypoints or any(len(w) != 2 or not all(map(math.isfinite, w)) for w in waypoints):
            raise ValueError("need E,N pairs")
    except ValueError as exc:
        print(f"vehicle: --waypoints {args.waypoints!r}: {exc}", file=sys.stderr)
        return 2
    if len(waypoints) == 1:
        waypoints.append(waypoints[0])
    # the poses are made up front: --seconds 1e300 had grown without bound, -1 sent no final pose
    problems = [f"--seconds {args.seconds!r}: need 0 < S <= {MAX_SECONDS:g}"
                for _ in [0] if not (math.isfinite(args.seconds) and 0 < args.seconds <= MAX_SECONDS)]
    problems += [f"--{k} {v!r}: need a finite number > 0" for k, v in (("alt", args.alt), ("speed", args.speed))
                 if not (math.isfinite(v) and v > 0)]
    if not all(addr.strip() for addr in args.push):
        problems.append("--push: an empty address")
    if problems:
        print(f"vehicle: {'; '.join(problems)}", file=sys.stderr)
        return 2
    ctx = zmq.Context()
    socks = []
    for addr in args.push:
        s = ctx.socket(zmq.PUSH)
        s.linger = 0
        s.sndhwm = 200
        if args.curve:
            from vusrp.security import CurveKeys

            CurveKeys(args.curve).configure_client(s)
        s.connect(addr)
        socks.append(s)
    steps = int(math.ceil(args.seconds / DT_S)) + 2
    messages = [pose_message(args.name, pose_at(waypoints, args.alt, args.speed, k * DT_S), final=k == steps, seq=k)
                for k in range(steps + 1)]
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    start = time.monotonic()
    resend_every_s = max(0.5, len(messages) / 2000.0)
    try:
        for k, msg in enumerate(messages):
            if stopping:
                return 0
            if args.clock == "realtime":
                delay = start + k * DT_S - 0.1 - time.monotonic()  # a pose a little ahead of the samples
                if delay > 0:
                    time.sleep(delay)
            for s in socks:
                # a blocking send would swallow SIGTERM at the high-water mark (consumer missing or gone)
                if not send_or_stop(s, msg, stopping):
                    return 0
        while sleep_or_stop(resend_every_s, stopping):  # sliced: a long run re-sends only every seconds/100
            for s in socks:
                for msg in messages:
                    if stopping:
                        return 0
                    try:
                        s.send(msg, zmq.NOBLOCK)
                    except zmq.Again:  # nobody there or not keeping up: try again next round
                        break
    finally:
        for s in socks:
            s.close()
        ctx.term()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
