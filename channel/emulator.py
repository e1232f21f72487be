"""The channel emulator process: N transmitters x M receivers between vusrp endpoints.

``foxhunt channel serve --profile P --tx name=rover1,addr=tcp://127.0.0.1:5000,east=100,north=20,up=1.5
--rx name=uav1,addr=tcp://127.0.0.1:5100,vehicle=uav1 --poses tcp://127.0.0.1:5200 --clock lockstep``

Each transmitter binds its vusrp TX address (as ``foxhunt tx --device type=zmq,addr=...``
does); the emulator connects a receiver to it. Each receiver connects to an address the
emulator binds (``foxhunt rx --device type=zmq,addr=...``). Every receiver gets, per block of
samples, the sum over transmitters of each link's output (``channel.Link.apply_iq``, one
realisation per link from ``--seed``); only the first link of each receiver adds thermal
noise, so the noise is counted once.

Clocks (``--clock``):

``lockstep``
    Deterministic and lossless: a block is processed only when every live transmitter has
    delivered it and (with ``--poses``) every receiver's vehicle has sent a pose at or after its
    end; the emulator is as fast as the slowest end. A receiver that grants no credit for
    ``--rx-timeout`` s is detached (its samples dropped and counted, the GAP reported when it
    returns), so a dead receiver never stops the transmitters.
``realtime``
    Paced by the transmitters (which pace by the wall clock); the latest pose is used; a
    transmitter that has not delivered the block due for ``--slack`` s (measured from when it
    first fell behind, so the others then flow at the sample rate) contributes silence
    (``late_samples``) until it delivers a due block again; its samples that arrive after the
    emulator passed their ticks are counted as ``skipped_samples``; the outputs drop at the
    high-water mark, counted and reported with ``GAP`` and the exact count.

The emulator starts at the earliest first tick of the transmitters it has heard (in lockstep:
all of them), so a transmitter whose first burst is timed later contributes silence until then
and takes nothing from the others.

Frequencies: a receiver is tuned to its ``freq=`` (Hz; default: the centre frequency of the first
transmitter heard, in ``--tx`` order, when the emulator starts) and its frames carry it. Each link
shifts its transmitter's samples by ``f_tx - f_rx`` (folded into the link's fixed carrier
offset); a link whose shift lies beyond +-rate/2 is out of the receiver's band: it contributes
nothing (logged once per link, counted in ``out_of_band_samples``) and its noise, if it carries
the receiver's, still goes out.

Silence: a transmitter's forward time jump is not stored (``emulator_io``: ``take`` reads
zeros there). A silence of up to ``NEW_TIMELINE_SAMPLES`` samples and ``NEW_TIMELINE_S`` s on
every transmitter is sent as blocks, as before: the receivers hear the channel's thermal noise
through it. A longer one (a transmitter whose clock was set to UNIX time after streaming from
0) is a new timeline: the tick jumps to the next received sample and every link starts again,
with the same seeds, as an emulator started there would (a link's draws of the skipped time
would take hours); the receivers see the jump in frame time (vusrp's RX streamer, too, takes a
jump beyond 2**26 samples as a new timeline). ``--max-seconds`` counts the samples processed,
not a skipped silence; the last block is cut to it and carries ``EOB``. Counters:
``new_timelines`` (in the stats also ``silence_skips``: every skip is a new timeline) and
``silence_skipped_samples``.

Counters go to ``--stats FILE`` (JSON, rewritten every second and at exit) and to stderr at exit.
SIGINT/SIGTERM stop it cleanly. Exit status: 0 done, 2 bad configuration, 1 runtime failure.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zmq

from sounder.config import SounderConfig

from .cliargs import nonempty_path
from .emulator_io import RxOutput, TxInput
from .emulator_poses import PoseInput, PoseTrackBuffer
from .errors import ChannelError, ConfigError
from .geometry import Pose
from .link import Link
from .profile import Profile, load_profile
from .warmup import warm_up

__all__ = ["TxSpec", "RxSpec", "EmulatorConfig", "Emulator", "parse_endpoint_spec", "build_parser", "main",
           "NEW_TIMELINE_SAMPLES", "NEW_TIMELINE_S"]

log = logging.getLogger("channel.emulator")

MAX_BLOCK = 1 << 20
# A silence jump beyond either bound is a new timeline (links started again): vusrp's RX streamer
# fills at most 2**26 samples of silence (vusrp.rx._MAX_SILENCE), and a link's dropout and
# loss-of-lock draws for an hour of skipped time still take well under a second.
NEW_TIMELINE_SAMPLES = 1 << 26
NEW_TIMELINE_S = 3600.0
_SPEC_KEYS_TX = {"name", "addr", "east", "north", "up", "ve", "vn", "vu"}
_SPEC_KEYS_RX = _SPEC_KEYS_TX | {"vehicle", "roll", "pitch", "yaw", "freq"}
_MAX_FREQ_HZ = 1e12


@dataclass(frozen=True)
class TxSpec:
    """One transmitter: its name, the address it binds, its (fixed) antenna pose."""

    name: str
    addr: str
    pose: Pose


@dataclass(frozen=True)
class RxSpec:
    """One receiver: its name, the address the emulator binds for it, its vehicle and initial pose.

    ``center_freq_hz`` is the frequency it is tuned to (None: the first transmitter's, see the
    module docstring).
    """

    name: str
    addr: str
    pose: Pose
    vehicle: str = ""
    center_freq_hz: float | None = None


@dataclass
class EmulatorConfig:
    """Everything the emulator process needs (validated in ``__post_init__``)."""

    profile: Profile
    txs: list[TxSpec]
    rxs: list[RxSpec]
    clock: str = "lockstep"
    seed: int = 0
    rate_hz: float = 2e6
    block: int = 16384
    poses_addr: str = ""
    poses_pattern: str = "pull"
    rx_timeout_s: float = 5.0
    slack_s: float = 0.2
    window: int = 1 << 20
    stats_path: Path | None = None
    curve_dir: str = ""
    allow_wildcard: bool = False
    max_seconds: float = math.inf
    geometry_step_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.txs:
            raise ConfigError("the emulator needs at least one --tx")
        if not self.rxs:
            raise ConfigError("the emulator needs at least one --rx")
        for kind, specs in (("tx", self.txs), ("rx", self.rxs)):
            names = [s.name for s in specs]
            if len(set(names)) != len(names):
                raise ConfigError(f"--{kind}: names must be unique, got {names}")
        addrs = [s.addr for s in self.txs + self.rxs] + ([self.poses_addr] if self.poses_addr else [])
        if len(set(addrs)) != len(addrs):
            raise ConfigError(f"every endpoint needs its own address, got {addrs}")
        if self.clock not in ("lockstep", "realtime"):
            raise ConfigError(f"--clock={self.clock!r} must be lockstep or realtime")
        if not (math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 1e9):
            raise ConfigError(f"--rate={self.rate_hz!r} must be within [1, 1e9] Hz")
        if not 1 <= self.block <= MAX_BLOCK:
            raise ConfigError(f"--block={self.block} must be within [1, {MAX_BLOCK}] samples")
        if not 0 < self.rx_timeout_s <= 3600:
            raise ConfigError(f"--rx-timeout={self.rx_timeout_s} must be within (0, 3600] s")
        if not 0 < self.slack_s <= 60:
            raise ConfigError(f"--slack={self.slack_s} must be within (0, 60] s")
        if not self.block <= self.window <= 1 << 26:
            raise ConfigError(f"--window={self.window} must be within [block, 2**26]")
        if self.poses_pattern not in ("pull", "sub"):
            raise ConfigError(f"--poses-pattern={self.poses_pattern!r} must be pull or sub")
        if self.poses_addr:   # as for the endpoints: another process's vehicle can reach no inproc://
            _check_transport(self.poses_addr, f"--poses {self.poses_addr!r}")
        if not 0 <= self.seed < 2 ** 63:
            raise ConfigError(f"--seed={self.seed} must be within [0, 2**63)")
        if not self.max_seconds > 0:
            raise ConfigError(f"--max-seconds={self.max_seconds} must be > 0")
        if not 0.0 <= self.geometry_step_s <= 10.0:
            raise ConfigError(f"--geometry-step={self.geometry_step_s} must be within [0, 10] s")
        first: dict[str, RxSpec] = {}
        for rx in self.rxs:
            # receivers on one vehicle share its pose track: one initial pose, or one of them is not used
            other = first.setdefault(rx.vehicle, rx) if rx.vehicle else rx
            if other.pose != rx.pose:
                raise ConfigError(f"--rx {other.name} and --rx {rx.name} are on vehicle {rx.vehicle!r} with "
                                  f"different initial poses ({other.pose} and {rx.pose}): give them the same one")
            if rx.center_freq_hz is not None and not (math.isfinite(rx.center_freq_hz)
                                                      and abs(rx.center_freq_hz) <= _MAX_FREQ_HZ):
                raise ConfigError(f"--rx {rx.name}: freq={rx.center_freq_hz!r} must be finite and within "
                                  f"+-{_MAX_FREQ_HZ:g} Hz")


def _num(args, key: str, default: float, where: str) -> float:
    raw = args.get(key)
    if raw is None:
        return default
    try:
        value = float(raw)
    except ValueError as exc:
        raise ConfigError(f"{where}: {key}={raw!r} is not a number") from exc
    if not math.isfinite(value) or abs(value) > 1e6:
        raise ConfigError(f"{where}: {key}={raw!r} must be finite and within +-1e6")
    return value


def _check_transport(addr: str, where: str) -> None:
    """ConfigError unless *addr* is tcp:// or ipc://: the emulator's peers are other processes."""
    if not addr.startswith(("tcp://", "ipc://")):
        raise ConfigError(f"{where}: the emulator's endpoints are tcp:// or ipc://")


def parse_endpoint_spec(text: str, kind: str) -> TxSpec | RxSpec:
    """Parse ``name=rover1,addr=tcp://127.0.0.1:5000,east=1,north=2,up=1.5`` (``--tx``/``--rx``)."""
    from vusrp.args import parse_args
    from vusrp.errors import ConfigError as VusrpConfigError
    from vusrp.security import check_tcp_port

    where = f"--{kind} {text!r}"
    try:
        args = parse_args(text)
    except VusrpConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    known = _SPEC_KEYS_TX if kind == "tx" else _SPEC_KEYS_RX
    unknown = set(args) - known
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    if "addr" not in args or "://" not in args["addr"]:
        raise ConfigError(f"{where}: addr=tcp://HOST:PORT or ipc://PATH is required")
    try:
        # a transmitter's address is connected to: a tcp port out of 1-65535 (libzmq takes 70000
        # as another port), or a transport that is not tcp/ipc, would be waited on for ever
        check_tcp_port(args["addr"])
    except VusrpConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc
    _check_transport(args["addr"], f"{where}: addr={args['addr']!r}")
    name = args.get("name") or args["addr"]
    pose = Pose(0.0, _num(args, "east", 0.0, where), _num(args, "north", 0.0, where), _num(args, "up", 0.0, where),
                _num(args, "roll", 0.0, where), _num(args, "pitch", 0.0, where), _num(args, "yaw", 0.0, where),
                _num(args, "ve", 0.0, where), _num(args, "vn", 0.0, where), _num(args, "vu", 0.0, where))
    if kind == "tx":
        return TxSpec(name, args["addr"], pose)
    freq = args.get("freq")
    if freq is not None:
        try:
            freq = float(freq)
        except ValueError as exc:
            raise ConfigError(f"{where}: freq={args['freq']!r} is not a number") from exc
        if not (math.isfinite(freq) and abs(freq) <= _MAX_FREQ_HZ):
            raise ConfigError(f"{where}: freq={args['freq']!r} must be finite and within +-{_MAX_FREQ_HZ:g} Hz")
    return RxSpec(name, args["addr"], pose, args.get("vehicle", ""), freq)


class Emulator:
    """The running emulator: inputs, links, outputs, poses, counters."""

    def __init__(self, config: EmulatorConfig) -> None:
        from vusrp.endpoint import EndpointOptions
        from vusrp.security import CurveKeys

        self.config = c = config
        self.stopping = False  # read by the outputs' waits (SIGTERM)
        self.sounder = SounderConfig(sample_rate_hz=c.rate_hz)
        self.links = self._make_links()
        # the kernels now, before any endpoint opens: compiled at the first block they stalled a
        # realtime emulator 0.5 s (25 s with an empty numba cache), and its inputs' samples fell behind
        warm_up(c.profile, sounder=self.sounder, geometry_step_s=c.geometry_step_s)
        # receivers' centre frequencies; None: the first transmitter's, fixed at the first block
        self._rx_freq_hz: list[float | None] = [rx.center_freq_hz for rx in c.rxs]
        self._out_of_band_logged: set[tuple[int, int]] = set()
        self.out_of_band_samples = 0
        # realtime: when each input first failed to deliver a due block (None: it is not behind)
        self._behind_since_s: list[float | None] = [None] * len(c.txs)
        curve = CurveKeys(c.curve_dir) if c.curve_dir else None
        self._opened: list = []
        try:
            in_opts = EndpointOptions(bind=False, clock=c.clock, curve=curve, linger_ms=0,
                                      max_samps=max(c.block, 1 << 21))
            for tx in c.txs:
                self._opened.append(TxInput(tx.name, tx.addr, in_opts, c.rate_hz, c.window))
            self.inputs: list[TxInput] = list(self._opened)
            out_opts = EndpointOptions(bind=True, clock=c.clock, curve=curve, allow_wildcard=c.allow_wildcard,
                                       linger_ms=200)
            self.outputs: list[RxOutput] = []
            for rx in c.rxs:
                out = RxOutput(rx.name, rx.addr, out_opts, c.rate_hz, c.block, c.rx_timeout_s,
                               stop_requested=lambda: self.stopping)
                self._opened.append(out)
                self.outputs.append(out)
            # the command line's poses are at t_s = 0 whatever the streams' clock: not a time for the lead check
            self.tracks = {rx.name: PoseTrackBuffer(rx.pose, initial_is_time=False) for rx in c.rxs}
            self._vehicle_tracks: dict[str, PoseTrackBuffer] = {}
            for rx in c.rxs:
                if rx.vehicle:
                    self._vehicle_tracks.setdefault(rx.vehicle, self.tracks[rx.name])
                    self.tracks[rx.name] = self._vehicle_tracks[rx.vehicle]
            self.poses: PoseInput | None = None
            if c.poses_addr:
                self.poses = PoseInput(c.poses_addr, c.poses_pattern, self._vehicle_tracks,
                                       allow_wildcard=c.allow_wildcard, curve=curve)
                self._opened.append(self.poses)
        except BaseException:
            self.close()
            raise
        self.tick: int | None = None
        self.start_tick: int | None = None
        self.blocks = 0
        self.late_samples = 0
        self.pose_waits = 0
        self.silence_skipped_samples = 0
        self.new_timelines = 0
        self.finished = False
        self.stats_write_errors = 0
        self._started_wall = time.monotonic()
        self._last_stats = 0.0
        self.busy_s = 0.0

    def _make_links(self) -> list[list[Link]]:
        """Every link, from ``--seed`` (the same realisations each time it is called)."""
        c = self.config
        rngs = np.random.default_rng(c.seed).spawn(len(c.txs) * len(c.rxs))
        quiet = c.profile.replace(noise={"enabled": False})
        # links[j][i]: TX i -> RX j; only the first link of a receiver carries its thermal noise
        links = [[Link(c.profile if i == 0 else quiet, tx.pose, rngs[j * len(c.txs) + i], sounder=self.sounder,
                       geometry_step_s=c.geometry_step_s)
                  for i, tx in enumerate(c.txs)] for j in range(len(c.rxs))]
        # each link's own carrier offset, and the frequency shift folded into it (_tune)
        self._base_cfo_hz = [[link.cfo_hz for link in row] for row in links]
        self._shift_hz = [[0.0] * len(row) for row in links]
        return links

    def _tune(self, j: int, i: int, shift_hz: float) -> None:
        """Shift link ``links[j][i]`` by *shift_hz* (``f_tx - f_rx``) on top of its own carrier offset."""
        if shift_hz == self._shift_hz[j][i]:
            return
        link = self.links[j][i]
        link.set_cfo_hz(self._base_cfo_hz[j][i] + shift_hz)  # the kernel's phase carries on: no phase jump
        self._shift_hz[j][i] = shift_hz

    # ---- the loop -------------------------------------------------------------------------
    def _service(self, timeout_ms: int) -> None:
        limit = self.config.window
        if timeout_ms > 0:
            poller = zmq.Poller()  # wait only on what can be taken now (full inputs would spin)
            for inp in self.inputs:
                if inp.buffered() < limit:
                    poller.register(inp.socket, zmq.POLLIN)
            if self.poses is not None:
                poller.register(self.poses.socket, zmq.POLLIN)
            poller.poll(timeout_ms)
        for inp in self.inputs:
            inp.poll(limit)
        if self.poses is not None:
            self.poses.drain()

    def _need_poses(self, t_end_s: float) -> bool:
        if self.poses is None or self.config.clock != "lockstep":
            return False
        return any(track.horizon_s < t_end_s for track in self._vehicle_tracks.values())

    def _ready(self, now_s: float) -> tuple[bool, int, bool]:
        """(process now?, samples in the block, end of stream?); *now_s* is ``time.monotonic()``."""
        c = self.config
        live = [i for i in self.inputs if i.end_tick is not None]
        if self.tick is None:
            if c.clock == "lockstep" and len(live) < len(self.inputs):
                return False, 0, False
            if not live:
                return False, 0, False
            # a (re)started emulator joins the streams where they are now, at the earliest: a
            # transmitter whose first burst is timed later is silent until then, and the others'
            # samples before it are not dropped
            self.tick = self.start_tick = min(i.first_tick for i in live)
            self._tell_tracks()
        self._skip_silence()
        need = self.tick + c.block
        if all(i.ended for i in self.inputs) and len(live) == len(self.inputs):
            last = max(i.end_tick for i in self.inputs)
            n = min(c.block, last - self.tick)
            if n <= 0:
                return True, 0, True
            return not self._need_poses((self.tick + n) / c.rate_hz), n, last <= self.tick + n
        have = [i.end_tick is not None and (i.end_tick >= need or i.ended) for i in self.inputs]
        if c.clock == "lockstep":
            return all(have) and not self._need_poses(need / c.rate_hz), c.block, False
        # realtime: an input is late once it has been behind for --slack since it *first* fell
        # behind (a wait that restarted with every block held the others to one block per slack)
        behind = self._behind_since_s
        for k, has in enumerate(have):
            if has:
                behind[k] = None
            elif behind[k] is None:
                behind[k] = now_s
        if all(have):
            return True, c.block, False
        if any(have) and all(since is None or now_s - since >= c.slack_s for since in behind):
            return True, c.block, False
        return False, 0, False

    def _tell_tracks(self) -> None:
        """Give the pose tracks the emulator's time (the reference of their lead check)."""
        t_s = self.tick / self.config.rate_hz
        for track in self._vehicle_tracks.values():
            track.forget_before(t_s)

    def _silent_until(self) -> int | None:
        """The tick every input is known to be silent until from ``self.tick``; None: not known."""
        t0, until = self.tick, None
        for inp in self.inputs:
            if inp.end_tick is None:
                if self.config.clock == "lockstep":
                    return None
                continue  # realtime: a transmitter not heard yet contributes silence
            nxt = inp.next_sample_tick(t0)
            if nxt is None:
                if inp.ended:
                    continue  # its burst is over (lockstep does not wait for an ended input either)
                nxt = inp.end_tick  # silent up to what it has sent (an empty frame may end later)
            until = nxt if until is None else min(until, nxt)
        if until is None:  # nothing held anywhere and every input ended: silence up to the last end
            ends = [i.end_tick for i in self.inputs if i.end_tick is not None]
            if not ends:
                return None
            until = max(ends) - self.config.block  # the last block still goes out, with its EOB
        return until

    def _skip_silence(self) -> None:
        """Jump the tick over a silence on every input beyond the new-timeline bound (module docstring)."""
        c = self.config
        until = self._silent_until()
        if until is None:
            return
        jump = until - self.tick
        jump_s = jump / c.rate_hz
        if jump <= NEW_TIMELINE_SAMPLES and jump_s <= NEW_TIMELINE_S:
            return  # sent as blocks: the receivers hear the channel's noise through it
        for inp in self.inputs:
            inp.skip_to(until, self.tick)
        if c.clock == "realtime":  # the outputs pace from the new tick, not across the jump
            for out in self.outputs:
                out.sender.anchor_pacing(until)
        self.links = self._make_links()  # as an emulator started at the new tick
        self.new_timelines += 1
        log.warning("every transmitter silent from tick %d to %d (%.6g s): a new timeline, links started "
                    "again there (the receivers see the time jump)", self.tick, until, jump_s)
        self.silence_skipped_samples += jump
        self.tick = until
        self._behind_since_s = [None] * len(self.inputs)  # a new timeline: nobody is behind in it yet
        self._tell_tracks()

    def step(self, n: int, eob: bool) -> None:
        """Process and send one block of *n* samples at ``self.tick``."""
        c = self.config
        t0 = self.tick
        xs = []
        for inp in self.inputs:
            if c.clock == "realtime" and inp.end_tick is not None and inp.end_tick < t0 + n and not inp.ended:
                self.late_samples += t0 + n - max(inp.end_tick, t0)
            xs.append(inp.take(t0, n))
        t0_s, t1_s = t0 / c.rate_hz, (t0 + n) / c.rate_hz
        for j, out in enumerate(self.outputs):
            track = self.tracks[c.rxs[j].name]
            p0, p1 = track.at(t0_s), track.at(t1_s)
            freq = self._rx_freq(j)
            t = time.perf_counter()
            y = self.links[j][0].apply_iq(self._in_band(j, 0, xs[0], freq), p0, p1)
            for i in range(1, len(xs)):
                y += self.links[j][i].apply_iq(self._in_band(j, i, xs[i], freq), p0, p1)
            self.busy_s += time.perf_counter() - t  # channel work only (not waiting, not pacing)
            out.send(y, t0, freq, eob=eob)
        for track in self._vehicle_tracks.values():
            track.forget_before(t0_s)
        self.tick = t0 + n
        self.blocks += 1

    def _rx_freq(self, j: int) -> float:
        """Receiver *j*'s centre frequency (fixed at its first block unless ``freq=`` gave it)."""
        freq = self._rx_freq_hz[j]
        if freq is None:
            freq = next((i.center_freq_hz for i in self.inputs if i.center_freq_hz is not None), 0.0)
            self._rx_freq_hz[j] = freq
            log.info("RX %s: tuned to %.9g Hz (the first transmitter's; freq= sets it)", self.config.rxs[j].name,
                     freq)
        return freq

    def _in_band(self, j: int, i: int, x: np.ndarray, rx_freq_hz: float) -> np.ndarray:
        """TX *i*'s samples *x* as receiver *j* hears them: its link tuned to ``f_tx - f_rx``, zeros
        out of band (the link still runs: it may carry the receiver's noise)."""
        f_tx = self.inputs[i].center_freq_hz
        shift_hz = 0.0 if f_tx is None else f_tx - rx_freq_hz
        if abs(shift_hz) > self.config.rate_hz / 2:
            self.out_of_band_samples += x.size
            if (j, i) not in self._out_of_band_logged:
                self._out_of_band_logged.add((j, i))
                log.warning("TX %s at %.9g Hz is %.6g Hz from RX %s at %.9g Hz, beyond +-rate/2: not heard "
                            "there (logged once per link; out_of_band_samples)", self.config.txs[i].name, f_tx,
                            shift_hz, self.config.rxs[j].name, rx_freq_hz)
            return np.zeros_like(x)
        self._tune(j, i, shift_hz)
        return x

    def _max_samples(self) -> int | None:
        """``--max-seconds`` in samples (None: no limit); at least one."""
        c = self.config
        if not math.isfinite(c.max_seconds):
            return None
        return max(1, math.ceil(round(c.max_seconds * c.rate_hz, 6)))  # 0.01 s at 2 MS/s: 20000, not 20001

    def run(self) -> int:
        """Run until every transmitter has ended (EOB), ``max_seconds`` of samples, or a stop signal."""
        max_samples = self._max_samples()
        last_wait_log = time.monotonic()
        while not self.stopping:
            self._service(0)
            ready, n, eob = self._ready(time.monotonic())
            if ready:
                at_limit = False
                if max_samples is not None and self.start_tick is not None:
                    # samples processed: a skipped silence is not counted; the last block is cut to the
                    # limit and ends the burst, so the receivers see where the stream stops
                    left = max_samples - (self.tick - self.start_tick - self.silence_skipped_samples)
                    if left <= 0:
                        break
                    if n >= left:
                        n, eob, at_limit = left, True, True
                if n == 0:
                    self.finished = True
                    break
                self.step(n, eob)
                if at_limit:
                    break
                if eob:
                    self.finished = True
                    break
            else:
                self._service(20)
                now = time.monotonic()
                if now - last_wait_log > 10.0:
                    last_wait_log = now
                    self.pose_waits += 1
                    log.info("waiting at tick %s: inputs %s, poses %s", self.tick,
                             {i.name: i.end_tick for i in self.inputs},
                             {v: t.horizon_s for v, t in self._vehicle_tracks.items()})
            if time.monotonic() - self._last_stats >= 1.0:
                self.write_stats()
        self.write_stats()
        return 0

    # ---- counters -------------------------------------------------------------------------
    def stats(self) -> dict:
        """Every counter, JSON-ready."""
        c = self.config
        return {
            "clock": c.clock, "rate_hz": c.rate_hz, "block": c.block, "seed": c.seed, "profile": c.profile.name,
            "pid": os.getpid(), "tick": self.tick, "start_tick": self.start_tick, "blocks": self.blocks,
            "finished": self.finished, "late_samples": self.late_samples, "busy_s": round(self.busy_s, 6),
            "silence_skips": self.new_timelines, "silence_skipped_samples": self.silence_skipped_samples,
            "new_timelines": self.new_timelines, "out_of_band_samples": self.out_of_band_samples,
            "stats_write_errors": self.stats_write_errors,
            "wall_s": round(time.monotonic() - self._started_wall, 6),
            "tx": {i.name: {**dataclasses.asdict(i.stats), "bad_frames": i.receiver.stats.bad_frames,
                            "end_tick": i.end_tick} for i in self.inputs},
            "rx": {o.name: {**dataclasses.asdict(o.stats), "bad_frames": o.sender.stats.bad_frames,
                            "detached": o.detached} for o in self.outputs},
            "poses": dataclasses.asdict(self.poses.stats) if self.poses is not None else None,
        }

    def write_stats(self) -> None:
        self._last_stats = time.monotonic()
        path = self.config.stats_path
        if path is None:
            return
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(self.stats(), indent=1))
            os.replace(tmp, path)
        except OSError as exc:  # a full disk or a removed folder must not stop the channel
            self.stats_write_errors += 1
            n = self.stats_write_errors
            if n & (n - 1) == 0:  # 1, 2, 4, ...: once a second would flood the log
                log.warning("--stats %s: cannot write (%s); %d failed writes so far", path, exc, n)

    def close(self) -> None:
        for thing in reversed(self._opened):
            try:
                thing.close()
            except Exception:  # noqa: BLE001 - closing must not mask the real error
                log.exception("closing %s", thing)
        self._opened.clear()


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``foxhunt channel serve``."""
    ap = argparse.ArgumentParser(prog="foxhunt channel serve", description=(
        "The channel emulator process between vusrp endpoints: N transmitters x M receivers, "
        "poses over ZeroMQ, lockstep or realtime."))
    ap.add_argument("--profile", default="free", help="profile name or TOML path (default free)")
    ap.add_argument("--tx", action="append", default=[], metavar="SPEC", required=True,
                    help="a transmitter: name=N,addr=ADDR[,east=E,north=N,up=U] (the TX binds ADDR); repeat")
    ap.add_argument("--rx", action="append", default=[], metavar="SPEC", required=True,
                    help="a receiver: name=N,addr=ADDR[,vehicle=V,east=..,north=..,up=..,freq=HZ] (the emulator "
                         "binds ADDR; freq: its centre frequency, default the first transmitter's); repeat")
    ap.add_argument("--poses", default="", metavar="ADDR", help="vehicle poses (JSON messages) on this address")
    ap.add_argument("--poses-pattern", choices=("pull", "sub"), default="pull",
                    help="pull: bind a PULL socket (default); sub: connect a SUB socket to a vehicle's PUB")
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--seed", type=int, default=0, help="seed of every link realisation (default 0)")
    ap.add_argument("--rate", type=float, default=2e6, help="sample rate in Hz (default 2e6)")
    ap.add_argument("--block", type=int, default=16384, help="samples per processing block (default 16384)")
    ap.add_argument("--geometry-step", type=float, default=0.0, metavar="S",
                    help="evaluate the geometry every S seconds of pose time instead of at every block "
                         "(faster; follows a change of velocity up to S late); 0 = every block (default)")
    ap.add_argument("--rx-timeout", type=float, default=5.0,
                    help="lockstep: seconds without credit before a receiver is detached (default 5)")
    ap.add_argument("--slack", type=float, default=0.2,
                    help="realtime: seconds a late transmitter is waited for (default 0.2)")
    ap.add_argument("--window", type=int, default=1 << 20, help="credit window per transmitter, samples")
    ap.add_argument("--max-seconds", type=float, default=math.inf,
                    help="stop after this many seconds of samples processed (skipped silence not counted)")
    ap.add_argument("--stats", type=nonempty_path, default=None, metavar="FILE", help="write counters (JSON) here")
    ap.add_argument("--curve", default="", metavar="DIR", help="CURVE keys (python -m vusrp keys DIR)")
    ap.add_argument("--allow-wildcard", action="store_true", help="permit binding every interface")
    ap.add_argument("--json", action="store_true", help="print the final counters as JSON on stdout")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def _check_stats_path(path: Path | None) -> None:
    """Refuse a ``--stats`` file that cannot be written (``ConfigError``), before anything starts."""
    if path is None:
        return
    folder = path.parent
    if path.is_dir():
        raise ConfigError(f"--stats {path}: is a directory, not a file")
    if not folder.is_dir():
        raise ConfigError(f"--stats {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"--stats {path}: folder {folder} is not writable")


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    """Validate the command line into an ``EmulatorConfig`` (raises ``ConfigError``)."""
    _check_stats_path(args.stats)
    txs = [parse_endpoint_spec(s, "tx") for s in args.tx]
    rxs = [parse_endpoint_spec(s, "rx") for s in args.rx]
    return EmulatorConfig(profile=load_profile(args.profile), txs=txs, rxs=rxs, clock=args.clock, seed=args.seed,
                          rate_hz=args.rate, block=args.block, poses_addr=args.poses,
                          poses_pattern=args.poses_pattern, rx_timeout_s=args.rx_timeout, slack_s=args.slack,
                          window=args.window, stats_path=args.stats, curve_dir=args.curve,
                          allow_wildcard=args.allow_wildcard, max_seconds=args.max_seconds,
                          geometry_step_s=args.geometry_step)


def main(argv: list[str] | None = None) -> int:
    """``foxhunt channel serve``: run the emulator process; return the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s channel %(levelname)s %(message)s", stream=sys.stderr)
    from vusrp.errors import VusrpError

    try:
        emulator = Emulator(config_from_args(args))
    except (ChannelError, VusrpError, zmq.ZMQError) as exc:
        print(f"foxhunt channel serve: error: {exc}", file=sys.stderr)
        return 2

    def stop(signum, frame):  # noqa: ARG001 - signal handler signature
        emulator.stopping = True

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        status = emulator.run()
    except (ChannelError, VusrpError) as exc:
        print(f"foxhunt channel serve: error: {exc}", file=sys.stderr)
        status = 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        final = emulator.stats()
        emulator.write_stats()
        emulator.close()
    if args.json:
        print(json.dumps(final))
    drops = sum(r["dropped_samples"] for r in final["rx"].values())
    lost = sum(t["lost_samples"] for t in final["tx"].values())
    print(f"foxhunt channel serve: {final['blocks']} blocks, {lost} samples lost upstream, {drops} dropped "
          f"towards receivers, {final['late_samples']} late", file=sys.stderr)
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
