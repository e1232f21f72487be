"""The strategy node: merges the UAVs' measurements in time order, estimates the rovers, writes the record.

``python -m search.nodes.strategy --pull ipc://.../strategy --poses ipc://.../strategy-poses
--uav uav1 --uav uav2 --rover rover1 --rover rover2 --record run/record.jsonl [--name raise --raise-at 2]``

Determinism across processes: measurements of different UAVs arrive interleaved by chance, so
the node merges them (``MergedStreams``) by ``(t_s, uav)`` and releases a measurement only once
every other UAV has reached that time (or finished) and the UAV's own pose track covers it;
each UAV's stream is in period order already. The record is one JSON object per line, sorted
keys, flushed per line: what was written stays written if the node dies.

Times need not start near 0 (a vehicle clock at GPS or UNIX time, a run joined late): a UAV's
pose track is made from its first pose (see :func:`track_from`), and the estimates, one per
``ESTIMATE_EVERY_S`` of measurement time, are written across a jump in measurement time of more
than ``MAX_REPEATED_ESTIMATES`` of them only at its start and end (they cannot change without a
measurement). The tracks are told the time released (``forget_before``): what is behind it is
forgotten.

Strategies: ``centroid`` (a power-weighted centroid of the UAV positions of the locked
measurements, per rover: a simple, real estimator) and ``raise`` (fault injection: raises
``RuntimeError`` at ``--raise-at`` seconds).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import sys
from pathlib import Path

import zmq

from channel.emulator_poses import MAX_POSE_BYTES, MAX_POSE_T_S, PoseTrackBuffer, parse_pose_message
from channel.errors import InputError
from channel.geometry import Pose

__all__ = ["main", "MergedStreams", "CentroidEstimator", "track_from", "parse_measurement", "ESTIMATE_EVERY_S",
           "MAX_REPEATED_ESTIMATES", "MAX_POWER_DB"]

log = logging.getLogger("search.nodes.strategy")
MAX_MESSAGE_BYTES = 4096
ESTIMATE_EVERY_S = 1.0
# A jump in measurement time needing more repeated estimate lines than this writes two instead
MAX_REPEATED_ESTIMATES = 60
# |power_db| of a measurement at most (10 ** (power_db / 10) overflows a float beyond 3083 dB)
MAX_POWER_DB = 1000.0


def _short(v: object) -> str:
    """*v* for an error message, at most 40 characters (a 400-digit integer is not logged whole)."""
    text = repr(v) if not isinstance(v, int) or abs(v) < 10 ** 30 else f"<an integer of {len(str(abs(v)))} digits>"
    return text if len(text) <= 40 else text[:37] + "..."


def _number(msg: dict, key: str, lo: float, hi: float, optional: bool) -> None:
    """Refuse (``ValueError``) ``msg[key]`` unless it is a finite number in [lo, hi] (or None/absent if *optional*)."""
    v = msg.get(key)
    if v is None:
        if optional:
            return
        raise ValueError(f"'{key}' is missing")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"'{key}'={_short(v)} must be a number")
    try:
        f = float(v)  # an int beyond the float range overflows
    except OverflowError:
        f = math.nan
    ok = math.isfinite(f) and lo <= f <= hi
    if not ok:
        raise ValueError(f"'{key}'={_short(v)} must be a finite number within [{lo:g}, {hi:g}]")


def _count(msg: dict, key: str, optional: bool) -> None:
    """Refuse (``ValueError``) ``msg[key]`` unless it is an integer >= 0 (or absent if *optional*)."""
    if key not in msg:
        if optional:
            return
        raise ValueError(f"'{key}' is missing")
    v = msg[key]
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise ValueError(f"'{key}'={_short(v)} must be an integer >= 0")


def parse_measurement(raw: bytes, uavs, rovers) -> dict | None:
    """Decode and validate one message of a UAV's receiver node (``search.nodes.rx``).

    Returns the message, or None for one that needs nothing done (``progress``). Every field
    the node reads or writes is checked here, on receipt, so that a message queued for release
    can never fail later: ``uav`` one of *uavs*; ``type`` ``m`` (the default), ``gap``, ``done``
    or ``progress``; for ``m`` and ``gap`` a ``t_s`` within [0, ``MAX_POSE_T_S``] (a time no
    pose track can cover would hold the UAV's queue for ever); for ``m`` a ``rover`` of
    *rovers*, ``power_db`` within +-``MAX_POWER_DB`` or None, ``quality_db`` finite or None,
    ``period`` an integer >= 0 or None, ``locked`` a bool or None; for ``gap`` a ``lost_samples``
    integer >= 0; for ``done`` ``samples``, ``lost_samples`` and ``overflows`` integers >= 0
    where present.

    Raises
    ------
    ValueError
        Naming what is wrong: not JSON (nested too deep, too long a number, not UTF-8), not an
        object, an unknown UAV, type or rover, a missing or bad field.
    """
    try:
        msg = json.loads(raw)
    except (ValueError, RecursionError) as exc:  # ValueError: JSONDecodeError, UnicodeDecodeError, int digits
        raise ValueError(f"not JSON: {type(exc).__name__}: {str(exc)[:80]}") from None
    if not isinstance(msg, dict):
        raise ValueError(f"not a JSON object: {type(msg).__name__}")
    uav = msg.get("uav")
    if not isinstance(uav, str) or uav not in uavs:
        raise ValueError(f"not a message of a known UAV: 'uav'={_short(uav)}")
    kind = msg.get("type", "m")
    if kind == "progress":
        return None
    if kind == "done":
        for key in ("samples", "lost_samples", "overflows"):
            _count(msg, key, optional=True)
        return msg
    if kind not in ("m", "gap"):
        raise ValueError(f"unknown message type {_short(kind)}")
    _number(msg, "t_s", 0.0, MAX_POSE_T_S, optional=False)
    if kind == "gap":
        _count(msg, "lost_samples", optional=False)
        return msg
    rover = msg.get("rover")
    if not isinstance(rover, str) or rover not in rovers:
        raise ValueError(f"unknown rover {_short(rover)}")
    _number(msg, "power_db", -MAX_POWER_DB, MAX_POWER_DB, optional=True)
    _number(msg, "quality_db", -math.inf, math.inf, optional=True)
    if msg.get("period") is not None:
        _count(msg, "period", optional=False)
    if msg.get("locked") is not None and not isinstance(msg["locked"], bool):
        raise ValueError(f"'locked'={_short(msg['locked'])} must be true or false")
    return msg


class CentroidEstimator:
    """Per rover: the centroid of the UAV positions weighted by linear received power (locked only)."""

    def __init__(self, rovers: list[str]) -> None:
        self.sums = {r: [0.0, 0.0, 0.0, 0] for r in rovers}

    def add(self, rover: str, pose: Pose, power_db: float | None, locked: bool) -> None:
        if not locked or power_db is None:
            return
        w = 10.0 ** (power_db / 10.0)
        s = self.sums[rover]
        s[0] += w * pose.east_m
        s[1] += w * pose.north_m
        s[2] += w
        s[3] += 1

    def estimate(self, rover: str) -> dict | None:
        e, n, w, count = self.sums[rover]
        if not w > 0:
            return None
        return {"east_m": round(e / w, 6), "north_m": round(n / w, 6), "used": count}


def track_from(first: Pose) -> PoseTrackBuffer:
    """A pose track for a vehicle whose first pose received is *first* (not yet added).

    The track refuses a pose leading its reference time by more than ``MAX_POSE_LEAD_S``; the
    reference is its initial pose's time until it holds poses (the strategy never tells it a
    current time). An initial pose at t = 0 would refuse every pose of a clock that starts more
    than 60 s past 0, before any is accepted: so the reference is the first pose itself.

    Parameters
    ----------
    first : Pose
        The vehicle's first pose received (numbered poses may come out of order: a later one
        first is fine, earlier ones are never 'ahead' of it).

    Returns
    -------
    PoseTrackBuffer
        An empty track; add *first* to it.
    """
    return PoseTrackBuffer(first)


class MergedStreams:
    """Per-UAV FIFO queues released in ``(t_s, uav)`` order once every UAV is past that time."""

    def __init__(self, uavs: list[str]) -> None:
        self.queues = {u: collections.deque() for u in uavs}
        self.done = {u: False for u in uavs}

    def put(self, uav: str, item: dict) -> None:
        self.queues[uav].append(item)

    def pop_ready(self, covered) -> list[dict]:
        """Items every UAV has passed; *covered(uav, t_s)* says whether the pose track covers t."""
        out = []
        while True:
            heads = {u: q[0] for u, q in self.queues.items() if q}
            if not heads:
                return out
            if any(not q and not self.done[u] for u, q in self.queues.items()):
                return out  # a UAV that is still running might yet send something earlier
            uav = min(heads, key=lambda u: (heads[u]["t_s"], u))
            if heads[uav].get("type") != "done" and not covered(uav, heads[uav]["t_s"]):
                return out
            out.append(self.queues[uav].popleft())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m search.nodes.strategy", description=__doc__.splitlines()[0])
    p.add_argument("--pull", required=True, help="bind: measurements from the UAV nodes")
    p.add_argument("--poses", required=True, help="bind: poses from the vehicle nodes")
    p.add_argument("--uav", action="append", required=True)
    p.add_argument("--rover", action="append", required=True)
    p.add_argument("--record", required=True, help="mission record (JSON lines)")
    p.add_argument("--name", choices=("centroid", "raise"), default="centroid")
    p.add_argument("--raise-at", type=float, default=math.inf)
    p.add_argument("--curve", default="", metavar="DIR",
                   help="CURVE keys (python -m vusrp keys DIR): both sockets become CURVE servers")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s strategy %(levelname)s %(message)s",
                        stream=sys.stderr)
    from vusrp.errors import SecurityError, VusrpError
    from vusrp.security import CurveKeys, check_bind_address, remove_ipc_file

    try:
        for addr in (args.pull, args.poses):
            check_bind_address(addr)  # loopback (or ipc) unless the operator allows more
        curve = CurveKeys(args.curve) if args.curve else None
    except VusrpError as exc:   # a refused or malformed address (port 0, 99999), a bad key folder
        print(f"strategy: error: {exc}", file=sys.stderr)
        return 2
    record_path = Path(args.record)
    if not args.record.strip() or record_path.is_dir() or not record_path.parent.is_dir():
        print(f"strategy: error: --record {args.record!r}: need a file path in an existing folder", file=sys.stderr)
        return 2
    # one context per socket: a CURVE server's authenticator owns its context's ZAP endpoint
    contexts = [zmq.Context(), zmq.Context()]
    pull = contexts[0].socket(zmq.PULL)
    poses = contexts[1].socket(zmq.PULL)
    authenticators = []
    bound = []  # ipc socket files this node made: removed when it ends
    try:
        try:
            for sock, addr, limit in ((pull, args.pull, MAX_MESSAGE_BYTES), (poses, args.poses, MAX_POSE_BYTES)):
                sock.linger = 0
                sock.setsockopt(zmq.MAXMSGSIZE, limit)
                if curve is not None:
                    authenticators.append(curve.configure_server(sock))
                sock.bind(addr)
                bound.append(addr)
        except (SecurityError, zmq.ZMQError) as exc:  # a bad key file, an address in use
            print(f"strategy: error: {exc}", file=sys.stderr)
            return 2
        return _serve(args, pull, poses)
    finally:
        pull.close()
        poses.close()
        for addr in bound:
            remove_ipc_file(addr)
        for auth in authenticators:
            auth.stop()
        for ctx in contexts:
            ctx.term()


def _serve(args: argparse.Namespace, pull: zmq.Socket, poses: zmq.Socket) -> int:
    """Merge, estimate and record until every UAV is done; return the exit status."""
    # made on each UAV's first pose (track_from): a track knows no time before it has one
    tracks: dict[str, PoseTrackBuffer | None] = {u: None for u in args.uav}
    merged = MergedStreams(args.uav)
    estimator = CentroidEstimator(args.rover)
    counts = {"measurements": 0, "gaps": 0, "lost_samples": 0, "bad_messages": 0}
    next_estimate = ESTIMATE_EVERY_S
    poller = zmq.Poller()
    poller.register(pull, zmq.POLLIN)
    poller.register(poses, zmq.POLLIN)
    record = open(args.record, "w", encoding="utf-8")  # noqa: SIM115 - closed in finally

    def write(obj: dict) -> None:
        record.write(json.dumps(obj, sort_keys=True, allow_nan=False) + "\n")
        record.flush()

    def write_estimates(t_s: float) -> None:
        for rover in args.rover:
            est = estimator.estimate(rover)
            if est is not None:
                write({"type": "estimate", "t_s": t_s, "rover": rover, **est})

    def covered(uav: str, t_s: float) -> bool:
        track = tracks[uav]
        return track is not None and track.horizon_s >= t_s

    try:
        while True:
            poller.poll(200)
            while True:
                try:
                    raw = poses.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                try:
                    vehicle, pose, final, seq = parse_pose_message(raw)
                except InputError as exc:
                    counts["bad_messages"] += 1
                    log.warning("bad pose message: %s", exc)
                    continue
                if vehicle in tracks:
                    if tracks[vehicle] is None:
                        tracks[vehicle] = track_from(pose)
                    tracks[vehicle].add(pose, seq, final)
            while True:
                try:
                    raw = pull.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                try:
                    msg = parse_measurement(raw, merged.queues, estimator.sums)
                except ValueError as exc:  # never fatal: counted, logged, dropped
                    counts["bad_messages"] += 1
                    log.warning("bad message dropped (%s); %d so far", exc, counts["bad_messages"])
                    continue
                if msg is None:  # progress: nothing to do
                    continue
                if msg.get("type") == "done":  # queued too: it is written in merged order, after the UAV's last
                    merged.put(msg["uav"], {**msg, "t_s": math.inf})
                    merged.done[msg["uav"]] = True
                else:
                    merged.put(msg["uav"], msg)
            for item in merged.pop_ready(covered):
                if item.get("type") == "done":
                    write({"type": "uav_done", **{k: item[k] for k in ("uav", "samples", "lost_samples", "overflows")
                                                  if k in item}})
                    continue
                t = float(item["t_s"])
                for track in tracks.values():  # released in time order: poses before t are no longer needed
                    if track is not None:
                        # and a full track makes room only from what its owner has passed (else it refuses)
                        track.forget_before(t)
                steps = math.floor((t - next_estimate) / ESTIMATE_EVERY_S) + 1 if t >= next_estimate else 0
                if steps > MAX_REPEATED_ESTIMATES:
                    # a jump in measurement time (a first measurement at UNIX time, a clock restarted):
                    # the estimates cannot change without a measurement, so they are written once at
                    # its start and once at its end, not once a second across it (hours, gigabytes)
                    write_estimates(next_estimate)
                    next_estimate += (steps - 1) * ESTIMATE_EVERY_S
                while t >= next_estimate:
                    write_estimates(next_estimate)
                    next_estimate += ESTIMATE_EVERY_S
                if args.name == "raise" and t >= args.raise_at:
                    raise RuntimeError(f"strategy 'raise' raised at t={t:.3f} s, as asked (--raise-at {args.raise_at})")
                if item.get("type") == "gap":
                    counts["gaps"] += 1
                    counts["lost_samples"] += int(item["lost_samples"])
                    write({"type": "gap", "uav": item["uav"], "t_s": t, "lost_samples": int(item["lost_samples"])})
                    continue
                pose = tracks[item["uav"]].at(t)
                estimator.add(item["rover"], pose, item.get("power_db"), bool(item.get("locked")))
                counts["measurements"] += 1
                write({"type": "measurement", "t_s": t, "uav": item["uav"], "rover": item["rover"],
                       "period": item.get("period"), "power_db": item.get("power_db"),
                       "quality_db": item.get("quality_db"), "locked": bool(item.get("locked")),
                       "east_m": round(pose.east_m, 6), "north_m": round(pose.north_m, 6), "up_m": round(pose.up_m, 6)})
            if all(merged.done.values()) and not any(merged.queues.values()):
                break
        final = {r: estimator.estimate(r) for r in args.rover}
        write({"type": "summary", **counts, "estimates": final})
        log.info("done: %s", counts)
        return 0
    finally:
        record.close()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
