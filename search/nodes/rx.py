"""A UAV receiver node: vusrp RX device -> one sounder receiver per rover -> JSON to the strategy.

``python -m search.nodes.rx --device type=zmq,addr=ipc://... --uav uav1 --rover rover1:0
--rover rover2:1 --seconds 6 --push ipc://.../strategy``

Messages (one JSON object per ZeroMQ message, PUSH, lossless):
``{"type": "m", "uav", "rover", "period", "t_s", "power_db", "quality_db", "locked"}`` per PN period and
rover; ``{"type": "gap", "uav", "t_s", "lost_samples"}`` when the stream lost samples (an overflow:
the exact count from the vusrp metadata; the receiver's timeline goes on through the gap, heard
as nothing); ``{"type": "done", "uav", "samples", "lost_samples", "overflows"}`` at the end; with
``--progress``, ``{"type": "progress", "uav", "samples"}`` after each block measured (the samples
consumed so far: a lockstep consumer knows every measurement of those samples has been sent).

When the upstream sender reconnects (a restarted channel emulator), the credit granted to the
old one is gone with it, so the node grants a fresh window (lockstep would stall otherwise).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time

import numpy as np
import zmq
from zmq.utils.monitor import recv_monitor_message

__all__ = ["main"]

log = logging.getLogger("search.nodes.rx")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


class _Reconnects:
    """Watches the RX socket's handshakes; each after the first is a new upstream sender."""

    def __init__(self, source) -> None:
        self.source = source
        events = getattr(zmq, "EVENT_HANDSHAKE_SUCCEEDED", zmq.EVENT_CONNECTED)
        self.monitor = source.socket.get_monitor_socket(events)
        self.handshakes = 0

    def check(self) -> int:
        """Grant a fresh window per new sender; return the number of reconnections seen now."""
        fresh = 0
        while self.monitor.poll(0):
            recv_monitor_message(self.monitor)
            self.handshakes += 1
            if self.handshakes > 1:
                fresh += 1
        if fresh:
            # vusrp has no public re-grant yet: a fresh start() grants the whole window again
            self.source._started = False
            self.source.start()
        return fresh

    def close(self) -> None:
        try:
            self.source.socket.disable_monitor()
        except zmq.ZMQError:
            pass
        self.monitor.close(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m search.nodes.rx", description=__doc__.splitlines()[0])
    p.add_argument("--device", required=True, help="vusrp device args")
    p.add_argument("--uav", required=True)
    p.add_argument("--rover", action="append", required=True, metavar="NAME:GOLD")
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--rate", type=float, default=2e6)
    p.add_argument("--mode", choices=("aerpaw", "fast"), default="aerpaw")
    p.add_argument("--gain-rx", type=float, default=30.0)
    p.add_argument("--push", required=True, help="the strategy's PULL address")
    p.add_argument("--curve", default="", metavar="DIR", help="CURVE keys: the push socket is a CURVE client")
    p.add_argument("--progress", action="store_true",
                   help='after each block, send {"type": "progress", "samples": N} (lockstep batching)')
    p.add_argument("--timeout", type=float, default=60.0, help="give up after this long without samples")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s rx %(levelname)s %(message)s", stream=sys.stderr)
    import vusrp
    from sounder import Receiver, SounderConfig, SounderError, warm_up

    # every argument is checked before a socket exists: each of these had ended in a traceback
    # (and --timeout nan never gave up)
    try:
        rovers = []
        for item in args.rover:
            name, _, gold = item.partition(":")
            if not name or not gold.strip().lstrip("-").isdigit():
                raise ValueError(f"--rover {item!r}: need NAME:GOLD (GOLD a whole number)")
            rovers.append((name, int(gold)))
        if not (math.isfinite(args.seconds) and args.seconds > 0):
            raise ValueError(f"--seconds={args.seconds} must be > 0")
        if not (math.isfinite(args.timeout) and args.timeout > 0):
            raise ValueError(f"--timeout={args.timeout} must be a finite number of seconds > 0")
        if not args.push.strip():
            raise ValueError("--push: an empty address")
        receivers = [(name, Receiver(SounderConfig(sample_rate_hz=args.rate, gold_index=gold), mode=args.mode,
                                     gain_rx_db=args.gain_rx)) for name, gold in rovers]
        # the kernels before the stream, not at the first lock (up to 10 s with an empty numba
        # cache: a realtime stream would hear it as overflows); one receiver warms them for all
        if receivers:
            warm_up(receivers[0][1].config, args.mode)
    except (ValueError, SounderError) as exc:
        print(f"rx: {exc}", file=sys.stderr)
        return 2
    total = int(round(args.seconds * args.rate))
    ctx = zmq.Context()
    push = ctx.socket(zmq.PUSH)
    push.linger = 5000
    try:
        if args.curve:
            from vusrp.security import CurveKeys

            CurveKeys(args.curve).configure_client(push)
        push.connect(args.push)
        device = vusrp.open(args.device)
    except (zmq.ZMQError, vusrp.VusrpError) as exc:
        print(f"rx: {exc}", file=sys.stderr)
        push.close(0)
        ctx.term()
        return 2
    got = lost_total = overflows = 0

    def send(msg: dict) -> None:
        push.send(json.dumps(msg, allow_nan=False).encode())

    def measure(x: np.ndarray) -> None:
        for name, receiver in receivers:
            for m in receiver.process(x):
                send({"type": "m", "uav": args.uav, "rover": name, "period": m.period, "t_s": m.t_s,
                      "power_db": _finite(m.power_db), "quality_db": _finite(m.quality_db),
                      "snr_db": _finite(m.snr_db), "locked": bool(m.locked)})

    reconnects = None
    try:
        device.set_rx_rate(args.rate)
        device.set_rx_gain(args.gain_rx)
        streamer = device.get_rx_stream(vusrp.StreamArgs("fc32", "sc16"))
        reconnects = _Reconnects(streamer.source)
        streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        buffer = np.zeros(65520, np.complex64)
        md = vusrp.RXMetadata()
        idle_since = time.monotonic()
        while got < total:
            if reconnects.check():
                log.warning("upstream sender reconnected: granted a fresh credit window")
            n = streamer.recv(buffer[: min(buffer.size, total - got)], md, 0.2)
            if md.error_code == vusrp.RXMetadataErrorCode.overflow:
                lost = int(md.lost_samples)
                overflows += 1
                lost_total += lost
                log.warning("overflow: %d samples lost at t=%.6f s", lost, got / args.rate)
                send({"type": "gap", "uav": args.uav, "t_s": got / args.rate, "lost_samples": lost})
                fill = min(lost, total - got)
                for start in range(0, fill, buffer.size):  # the receivers' timeline goes on through the gap
                    measure(np.zeros(min(buffer.size, fill - start), np.complex64))
                got += fill
                if args.progress:
                    send({"type": "progress", "uav": args.uav, "samples": got})
                idle_since = time.monotonic()
                continue
            if n == 0:
                if time.monotonic() - idle_since > args.timeout:
                    log.error("no samples for %.1f s; giving up", args.timeout)
                    return 1
                continue
            idle_since = time.monotonic()
            measure(buffer[:n])
            got += n
            if args.progress:
                send({"type": "progress", "uav": args.uav, "samples": got})
        send({"type": "done", "uav": args.uav, "samples": got, "lost_samples": lost_total, "overflows": overflows})
        log.info("%d samples, %d overflows, %d lost", got, overflows, lost_total)
        return 0
    finally:
        # its monitor socket, left open, made ctx.term() below wait for ever (after "giving up")
        if reconnects is not None:
            reconnects.close()
        device.close()
        push.close()
        ctx.term()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
