"""Vehicle poses for the channel emulator: bounded JSON messages over ZeroMQ, kept as tracks.

A pose message is one ZeroMQ frame holding a JSON object (UTF-8, at most ``MAX_POSE_BYTES``)::

    {"vehicle": "uav1", "t_s": 12.3, "east_m": 10.0, "north_m": -4.0, "up_m": 40.0,
     "roll_deg": 0.0, "pitch_deg": -3.0, "yaw_deg": 90.0, "ve_mps": 5.0, "vn_mps": 0.0, "vu_mps": 0.0}

``t_s`` is the vehicle time, the same timeline as the sample streams (ticks / rate). Optional
``"final": true`` says the vehicle will send nothing more (its last pose holds from then on).
Optional ``"seq": k`` numbers the poses of a vehicle from 0: numbered poses may arrive in any
order and more than once (a vehicle re-sends its trajectory for a restarted emulator), and
the track only covers up to the last pose before the first missing number, so a lockstep run
never interpolates across a pose it has not seen yet.
Every field is validated; a bad message is counted, logged and skipped, never fatal.
A pose more than ``MAX_POSE_LEAD_S`` ahead of both the track's newest pose and the emulator's
current time is refused (counted as ``ahead``; a numbered one keeps its number open for a
re-send), so one stray far-future pose cannot move the horizon and make every real pose stale.
A track that knows no time yet (no pose accepted, the emulator not started: in the emulator the
initial pose's ``t_s`` is a placeholder) refuses nothing for the lead, so a stream whose clock starts
far from 0 (UNIX or GPS time, a restarted emulator) is not refused its every pose; the emulator
tells the tracks its time as soon as it places its first tick.
A pose earlier than the newest one (numbered poses included) is dropped and counted as ``stale``.
A track holds at most ``MAX_TRACK_POSES`` poses: only poses the emulator has passed are forgotten
to make room; a pose that still finds it full is refused and counted as ``full`` (a numbered one
keeps its number open: the vehicle node re-sends its trajectory).
"""

from __future__ import annotations

import bisect
import json
import logging
import math
from dataclasses import dataclass, field, replace

import zmq

from .errors import InputError
from .geometry import Pose, interpolate_pose

__all__ = ["MAX_POSE_BYTES", "POSE_SOCKET_MAX_BYTES", "MAX_POSE_LEAD_S", "MAX_POSE_T_S", "MAX_TRACK_POSES",
           "PoseStats", "PoseTrackBuffer", "PoseInput", "parse_pose_message", "pose_message"]

log = logging.getLogger(__name__)

MAX_POSE_BYTES = 4096  # a pose is ~250 bytes of JSON; the parser refuses larger messages (counted as bad)
# The socket's ZMQ_MAXMSGSIZE, well above MAX_POSE_BYTES: libzmq answers a larger message by dropping
# the connection, and the good poses queued behind it, uncounted; one up to this size reaches the
# parser, which refuses and counts it.
POSE_SOCKET_MAX_BYTES = 1 << 16
MAX_TRACK_POSES = 100_000  # per vehicle; only poses the emulator has passed are forgotten to make room
# A pose may lead the newest pose of its track, or the emulator's current time, by at most this.
# Consecutive poses are ~0.05 s apart (search.nodes.vehicle) and a lockstep window is well under a
# second of samples, so 60 s is generous for a real track and still bounds a stray pose; the
# track cannot know the wall clock (lockstep has none), hence a lead over what it has seen.
MAX_POSE_LEAD_S = 60.0
_REQUIRED = ("t_s", "east_m", "north_m", "up_m")
_OPTIONAL = ("roll_deg", "pitch_deg", "yaw_deg", "ve_mps", "vn_mps", "vu_mps")
_KNOWN = set(_REQUIRED) | set(_OPTIONAL) | {"vehicle", "final", "seq"}
_MAX_SEQ = 1 << 31
# Pose times are stream times: UNIX or GPS seconds (1.7e9 now) must pass; 1e10 s is year 2286.
# (2**53 / 1e9 s, the exact range of float ticks at 1 GS/s, is 104 days: too short for UNIX time.)
MAX_POSE_T_S = 1e10
_LIMIT_M = 1e6  # positions beyond 1000 km are not a field
_LIMIT_DEG = 1e4
_LIMIT_MPS = 1e3


def pose_message(vehicle: str, pose: Pose, final: bool = False, seq: int | None = None) -> bytes:
    """Encode *pose* of *vehicle* as a pose message (what a vehicle node sends)."""
    msg = {"vehicle": vehicle, "t_s": pose.t_s, "east_m": pose.east_m, "north_m": pose.north_m, "up_m": pose.up_m,
           "roll_deg": pose.roll_deg, "pitch_deg": pose.pitch_deg, "yaw_deg": pose.yaw_deg,
           "ve_mps": pose.ve_mps, "vn_mps": pose.vn_mps, "vu_mps": pose.vu_mps}
    if final:
        msg["final"] = True
    if seq is not None:
        msg["seq"] = int(seq)
    return json.dumps(msg, allow_nan=False).encode()


def _short(v: object) -> str:
    """*v* for an error message, at most 40 characters (a 400-digit integer is not logged whole)."""
    text = repr(v) if not isinstance(v, int) or abs(v) < 10 ** 30 else f"<an integer of {len(str(abs(v)))} digits>"
    return text if len(text) <= 40 else text[:37] + "..."


def parse_pose_message(raw: bytes) -> tuple[str, Pose, bool, int | None]:
    """Decode and validate one pose message; return ``(vehicle, pose, final, seq)``.

    Raises
    ------
    InputError
        Naming the field: too large, not JSON, not an object, unknown or missing keys, a
        non-finite or out-of-range number.
    """
    if len(raw) > MAX_POSE_BYTES:
        raise InputError(f"pose message of {len(raw)} bytes exceeds {MAX_POSE_BYTES}")
    try:
        msg = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # ValueError: JSONDecodeError, int digits limit
        raise InputError(f"pose message is not JSON: {exc}") from exc
    if not isinstance(msg, dict):
        raise InputError(f"pose message must be a JSON object, got {type(msg).__name__}")
    unknown = set(msg) - _KNOWN
    if unknown:
        raise InputError(f"pose message: unknown keys {sorted(unknown)}")
    vehicle = msg.get("vehicle")
    if not isinstance(vehicle, str) or not 0 < len(vehicle) <= 64:
        raise InputError("pose message: 'vehicle' must be a name of 1-64 characters")
    values = {}
    for key in _REQUIRED + _OPTIONAL:
        if key not in msg:
            if key in _REQUIRED:
                raise InputError(f"pose message: '{key}' is missing")
            continue
        v = msg[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"pose message: '{key}'={_short(v)} must be a finite number")
        try:
            finite = math.isfinite(v)
        except OverflowError:  # an integer beyond the float range (JSON allows 10**400)
            finite = False
        if not finite:
            raise InputError(f"pose message: '{key}'={_short(v)} must be a finite number")
        if key == "t_s":  # a time, not a distance: the metres limit does not apply
            if not 0.0 <= v <= MAX_POSE_T_S:
                raise InputError(f"pose message: 't_s'={_short(v)} must be within [0, {MAX_POSE_T_S:g}] s")
            values[key] = float(v)
            continue
        limit = _LIMIT_M if key.endswith("_m") else _LIMIT_DEG if key.endswith("_deg") else _LIMIT_MPS
        if abs(v) > limit:
            raise InputError(f"pose message: '{key}'={_short(v)} is out of range (|x| <= {limit:g})")
        values[key] = float(v)
    final = msg.get("final", False)
    if not isinstance(final, bool):
        raise InputError("pose message: 'final' must be true or false")
    seq = msg.get("seq")
    if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < _MAX_SEQ):
        raise InputError(f"pose message: 'seq'={seq!r} must be an integer within [0, 2**31)")
    return vehicle, Pose(**values), final, seq


@dataclass
class PoseTrackBuffer:
    """The received poses of one vehicle, interpolated in time (held beyond both ends).

    ``initial_is_time`` says whether the initial pose's ``t_s`` is a time the track knows (for
    the lead check); the emulator passes False, its initial poses come from the command line
    at ``t_s = 0`` whatever the streams' clock.
    """

    initial: Pose
    initial_is_time: bool = True
    final: bool = False
    times: list[float] = field(default_factory=list)
    poses: list[Pose] = field(default_factory=list)
    next_seq: int = 0  # numbered poses: the first number not seen yet
    final_seq: int | None = None
    _pending: dict = field(default_factory=dict)  # numbered poses that arrived ahead of a gap
    now_s: float = -math.inf  # the emulator's current time (from forget_before), to bound the lead
    ahead: int = 0  # poses refused for leading by more than MAX_POSE_LEAD_S
    non_monotonic: int = 0  # poses dropped for being earlier than the newest one
    full: int = 0  # poses refused because MAX_TRACK_POSES are held and none is passed yet

    def _too_far_ahead(self, pose: Pose) -> bool:
        ref = max(self.initial.t_s if self.initial_is_time else -math.inf, self.now_s,
                  self.times[-1] if self.times else -math.inf)
        if ref == -math.inf:
            return False  # no time known yet: nothing to measure a lead from (a far stream clock)
        if pose.t_s > ref + MAX_POSE_LEAD_S:
            self.ahead += 1
            return True
        return False

    def _append(self, pose: Pose) -> bool:
        """Store *pose* at the end; False (counted in ``full``) when the track is full."""
        if len(self.times) >= MAX_TRACK_POSES:
            # forget only poses the emulator has passed; the one at or before its time stays (interpolation)
            i = bisect.bisect_right(self.times, self.now_s) - 1
            if i > 0:
                del self.times[:i]
                del self.poses[:i]
            if len(self.times) >= MAX_TRACK_POSES:
                self.full += 1  # every pose held is still ahead of the emulator: never drop one of them
                return False
        self.times.append(pose.t_s)
        self.poses.append(pose)
        return True

    def add(self, pose: Pose, seq: int | None = None, final: bool = False) -> bool:
        """Add a pose; False (ignored) when it is older than the last one, already seen, too far
        ahead or the track is full.

        ``ahead``, ``non_monotonic`` and ``full`` count the refusals by reason; a numbered pose
        that waited behind a hole and turns out to be older than the newest, or finds the track
        full, is counted there when reached. A pose refused as ahead or full keeps its number
        open (a re-send fills it).
        """
        if self._too_far_ahead(pose):
            return False  # never stored, never numbered: a re-send of the real pose still fills it
        if seq is None:
            if self.times and pose.t_s < self.times[-1]:
                self.non_monotonic += 1
                return False
            if not self._append(pose):
                return False
            self.final = self.final or final
            return True
        if seq < self.next_seq or seq in self._pending:
            return False
        if final:
            self.final_seq = seq
        if len(self._pending) >= MAX_TRACK_POSES:
            return False
        self._pending[seq] = pose
        stored = True
        while self.next_seq in self._pending:
            p = self._pending.pop(self.next_seq)
            if not self.times or p.t_s >= self.times[-1]:
                if not self._append(p):  # full: dropped, its number stays open for a re-send
                    stored = stored and self.next_seq != seq
                    break
            else:  # its number is used up (a re-send is the same pose), but it is counted
                self.non_monotonic += 1
                stored = stored and self.next_seq != seq
            if self.next_seq == self.final_seq:
                self.final = True
            self.next_seq += 1
        return stored

    @property
    def horizon_s(self) -> float:
        """Latest time the track covers without a hole (infinite once final)."""
        if self.final:
            return math.inf
        return self.times[-1] if self.times else -math.inf

    def at(self, t_s: float) -> Pose:
        """The pose at *t_s* (linear interpolation, angles the short way)."""
        if not self.times:
            return replace(self.initial, t_s=t_s)
        i = bisect.bisect_right(self.times, t_s)
        if i == 0:
            p = self.poses[0]
        elif i == len(self.times):
            p = self.poses[-1]
        else:
            return interpolate_pose(self.poses[i - 1], self.poses[i], t_s)
        return replace(p, t_s=t_s)  # held, not dead-reckoned: a lockstep run must not guess

    def forget_before(self, t_s: float) -> None:
        """Drop poses no longer needed for interpolation at times >= *t_s* (the emulator's current time)."""
        self.now_s = max(self.now_s, t_s)
        i = bisect.bisect_right(self.times, t_s) - 1
        if i > 0:
            del self.times[:i]
            del self.poses[:i]


@dataclass
class PoseStats:
    """Counters of the pose input."""

    received: int = 0
    bad: int = 0
    stale: int = 0  # older than the track's newest pose, or a numbered pose already seen
    ahead: int = 0  # more than MAX_POSE_LEAD_S ahead of the track (refused, see PoseTrackBuffer)
    full: int = 0  # the track held MAX_TRACK_POSES poses still ahead of the emulator (refused)
    unknown_vehicle: int = 0
    last_error: str = ""


class PoseInput:
    """A PULL (bind) or SUB (connect) socket that feeds ``PoseTrackBuffer`` per vehicle.

    Parameters
    ----------
    addr : str
        ZeroMQ endpoint; ``pull`` binds it (loopback unless *allow_wildcard*), ``sub`` connects.
    pattern : str
        ``pull`` or ``sub``.
    tracks : dict
        Vehicle name -> its track buffer (messages for other vehicles are counted and skipped).
    """

    def __init__(self, addr: str, pattern: str, tracks: dict[str, PoseTrackBuffer], *,
                 allow_wildcard: bool = False, curve=None) -> None:
        from vusrp.security import check_bind_address

        if pattern not in ("pull", "sub"):
            raise InputError(f"pose pattern {pattern!r} must be pull or sub")
        self.tracks = tracks
        self.stats = PoseStats()
        self.addr = addr
        self._auth = None
        self.context = zmq.Context()
        sock = self.context.socket(zmq.PULL if pattern == "pull" else zmq.SUB)
        sock.linger = 0
        sock.setsockopt(zmq.MAXMSGSIZE, POSE_SOCKET_MAX_BYTES)
        sock.rcvhwm = 10000
        try:
            if pattern == "pull":
                if curve is not None:
                    self._auth = curve.configure_server(sock)
                check_bind_address(addr, allow_wildcard)
                sock.bind(addr)
            else:
                if curve is not None:
                    curve.configure_client(sock)
                sock.setsockopt(zmq.SUBSCRIBE, b"")
                sock.connect(addr)
        except (zmq.ZMQError, Exception):
            sock.close(0)
            if self._auth is not None:
                self._auth.stop()
            self.context.term()
            raise
        self.socket = sock
        self._bound = pattern == "pull"

    def _bad(self, what: str) -> None:
        self.stats.bad += 1
        self.stats.last_error = what
        log.warning("poses %s: dropped a bad message (%s); %d so far", self.addr, what, self.stats.bad)

    def drain(self) -> int:
        """Read every queued message; return how many were accepted."""
        accepted = 0
        while True:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return accepted
            if len(parts) != 1:
                self._bad(f"{len(parts)} parts, expected 1")
                continue
            try:
                vehicle, pose, final, seq = parse_pose_message(parts[0])
            except (InputError, ValueError, OverflowError) as exc:  # the parser raises InputError; never fatal
                self._bad(str(exc))
                continue
            track = self.tracks.get(vehicle)
            if track is None:
                self.stats.unknown_vehicle += 1
                self.stats.last_error = f"pose of unknown vehicle {vehicle!r} (known: {sorted(self.tracks)})"
                n = self.stats.unknown_vehicle
                if n & (n - 1) == 0:  # 1, 2, 4, ...: a flood logs a few lines
                    log.warning("poses %s: %s; skipped %d so far", self.addr, self.stats.last_error, n)
                continue
            ahead, back, full = track.ahead, track.non_monotonic, track.full
            ok = track.add(pose, seq, final)
            self.stats.ahead += track.ahead - ahead
            # back in time: this pose, or numbered ones that waited behind it (accepted before)
            self.stats.stale += track.non_monotonic - back
            self.stats.full += track.full - full
            if track.full != full:
                self.stats.last_error = f"track of {vehicle} full ({MAX_TRACK_POSES} poses ahead of the emulator)"
                if self.stats.full & (self.stats.full - 1) == 0:  # 1, 2, 4, ...: a flood logs a few lines
                    log.warning("poses %s: %s; refused %d so far (numbered ones can be re-sent)", self.addr,
                                self.stats.last_error, self.stats.full)
            if not ok:
                if track.ahead == ahead and track.non_monotonic == back and track.full == full:
                    self.stats.stale += 1  # already seen, or the pending store is full
                elif track.full == full:
                    self.stats.last_error = f"pose of {vehicle} at t_s={pose.t_s:g} refused"
                continue
            self.stats.received += 1
            accepted += 1

    def close(self) -> None:
        """Close the socket (and remove the socket file of an ``ipc://`` address it bound)."""
        if not self.socket.closed:
            self.socket.close(0)
            if self._bound:
                from vusrp.security import remove_ipc_file

                remove_ipc_file(self.addr)  # libzmq leaves it behind: whoever binds cleans up
            if self._auth is not None:
                self._auth.stop()
            self.context.term()
