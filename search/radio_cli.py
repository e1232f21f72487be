"""``foxhunt tx`` and ``foxhunt rx``: the sounder on a file or on a radio device.

Without ``--device`` both delegate to the sounder's file command lines
(``sounder.cli.tx_main``/``rx_main``). With ``--device ARGS`` (vusrp device args, e.g.
``type=zmq,addr=tcp://127.0.0.1:5555`` or ``type=gr,addr=...,pattern=pull`` or
``type=b200``) the transmitter streams the sounder waveform into the device and the
receiver measures what the device receives, printing JSON lines (``--json``), publishing
them on a ZeroMQ PUB socket (``--pub ADDR``) and writing AERPAW-style power/quality logs
(``--log DIR``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from search.jsonsafe import json_safe

__all__ = ["tx_main", "rx_main"]

_CHUNK_PERIODS = 4


def _device_requested(argv: Sequence[str]) -> bool:
    return any(a == "--device" or a.startswith("--device=") for a in argv)


def _tx_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt tx", description=(
        "Stream the PN sounder waveform into a radio device (vusrp device args). Without --device, "
        "write it to a file (see `foxhunt tx --out FILE --seconds S --help`)."))
    p.add_argument("--device", required=True, help='device args, e.g. "type=zmq,addr=tcp://127.0.0.1:5555"')
    p.add_argument("--seconds", type=float, required=True, help="duration to transmit, in seconds")
    p.add_argument("--gold", type=int, default=None, metavar="K", help="transmit Gold code K")
    p.add_argument("--amplitude", type=float, default=None, help="linear scale (default: the sounder's 0.6)")
    p.add_argument("--sample-rate", type=float, default=2e6, help="sample rate in Hz (default 2e6)")
    p.add_argument("--center-freq", type=float, default=3.4e9, help="centre frequency in Hz (default 3.4e9)")
    p.add_argument("--gain", type=float, default=None, metavar="DB", help="TX gain (default: the device's)")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for the receiver to take samples before giving up (default 30)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    return p


def tx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt tx``: to a file (sounder) or to a device (vusrp)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _device_requested(argv):
        from sounder.cli import tx_main as file_tx_main

        return file_tx_main(argv)
    args = _tx_parser().parse_args(argv)
    import vusrp
    from sounder import SounderConfig, SounderError, Transmitter

    try:
        if not (math.isfinite(args.seconds) and args.seconds >= 0):
            raise vusrp.ConfigError(f"--seconds={args.seconds!r} must be a non-negative number")
        options = {"sample_rate_hz": args.sample_rate, "gold_index": args.gold}
        if args.amplitude is not None:
            options["amplitude"] = args.amplitude
        config = SounderConfig(**options)
        total = int(round(args.seconds * config.sample_rate_hz))
        device = vusrp.open(args.device)
    except (vusrp.VusrpError, SounderError) as exc:
        print(f"foxhunt tx: error: {exc}", file=sys.stderr)
        return 2
    sent = 0
    try:
        device.set_tx_rate(config.sample_rate_hz)
        device.set_tx_freq(vusrp.TuneRequest(args.center_freq))
        if args.gain is not None:
            device.set_tx_gain(args.gain)
        streamer = device.get_tx_stream(vusrp.StreamArgs("fc32", "sc16"))
        tx = Transmitter(config)
        chunk = config.period_samples * _CHUNK_PERIODS
        md = vusrp.TXMetadata()
        while sent < total:
            n = min(chunk, total - sent)
            samples = tx.generate(n)
            md.start_of_burst = sent == 0
            md.end_of_burst = sent + n >= total
            done = streamer.send(samples, md, args.timeout)
            sent += done
            if done < n:
                raise vusrp.StreamTimeout(f"the receiver took no samples for {args.timeout} s ({sent} sent)")
    except vusrp.VusrpError as exc:
        print(f"foxhunt tx: error: {exc}", file=sys.stderr)
        return 1
    finally:
        device.close()
    summary = {"device": args.device, "samples": sent, "seconds": sent / config.sample_rate_hz,
               "sample_rate_hz": config.sample_rate_hz, "gold_index": args.gold}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"sent {sent} samples ({summary['seconds']:.3f} s) to {args.device}", file=sys.stderr)
    return 0


def _rx_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt rx", description=(
        "Measure power/quality per PN period from a radio device (vusrp device args). Without --device, "
        "measure a file (see `foxhunt rx --in FILE --help`)."))
    p.add_argument("--device", required=True, help='device args, e.g. "type=gr,addr=tcp://127.0.0.1:5555,pattern=pull"')
    p.add_argument("--seconds", type=float, required=True, help="duration to receive, in seconds of samples")
    p.add_argument("--mode", choices=("fast", "aerpaw"), default="fast", help="sounder receiver (default fast)")
    p.add_argument("--gain-rx", type=float, default=30.0, metavar="DB",
                   help="RX gain set on the device and subtracted from the correlation peak (default 30)")
    p.add_argument("--gold", type=int, default=None, metavar="K", help="receive Gold code K")
    p.add_argument("--sample-rate", type=float, default=2e6, help="sample rate in Hz (default 2e6)")
    p.add_argument("--center-freq", type=float, default=3.4e9, help="centre frequency in Hz (default 3.4e9)")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="stop after this many seconds without samples (default 10)")
    p.add_argument("--pub", metavar="ADDR", default=None, help="publish measurements (JSON) on a ZeroMQ PUB socket")
    p.add_argument("--log", metavar="DIR", default=None, help="write power_log.csv / quality_log.csv into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object per period (JSON lines)")
    return p


class _Outputs:
    """Where measurements go: stdout, a PUB socket, AERPAW-style log files."""

    def __init__(self, args) -> None:
        self.json = args.json
        self.stdout_closed = False  # the reader went away (``foxhunt rx ... | head``)
        self._pub = None
        self._logs: list = []
        if args.pub:
            import zmq

            from vusrp.security import check_bind_address

            check_bind_address(args.pub)
            self._pub = zmq.Context.instance().socket(zmq.PUB)
            self._pub.linger = 1000
            self._pub.bind(args.pub)
        if args.log:
            folder = Path(args.log)
            folder.mkdir(parents=True, exist_ok=True)
            self._power = open(folder / "power_log.csv", "w", encoding="utf-8")  # noqa: SIM115
            self._quality = open(folder / "quality_log.csv", "w", encoding="utf-8")  # noqa: SIM115
            self._power.write("timestamp_unix_s,t_s,period,power_db,locked\n")
            self._quality.write("timestamp_unix_s,t_s,period,quality_db,locked\n")
            self._logs = [self._power, self._quality]

    def emit(self, m) -> None:
        record = json_safe(m.to_dict())
        line = json.dumps(record, allow_nan=False)
        if not self.stdout_closed:
            text = line if self.json else (f"{m.period:6d} t={m.t_s:9.4f}s power={m.power_db:7.2f} dB "
                                           f"quality={m.quality_db:6.2f} dB {'locked' if m.locked else 'lost'}")
            try:
                print(text, flush=True)
            except BrokenPipeError:
                # stop printing, and keep the interpreter's final flush from failing too
                self.stdout_closed = True
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, sys.stdout.fileno())
                os.close(devnull)
        if self._pub is not None:
            self._pub.send_string(line)
        if self._logs:
            stamp = time.time()
            self._power.write(f"{stamp:.6f},{m.t_s:.6f},{m.period},{m.power_db:.3f},{int(m.locked)}\n")
            self._quality.write(f"{stamp:.6f},{m.t_s:.6f},{m.period},{m.quality_db:.3f},{int(m.locked)}\n")

    @property
    def has_sinks(self) -> bool:
        """Whether measurements still go somewhere besides stdout (PUB socket, log files)."""
        return self._pub is not None or bool(self._logs)

    def close(self) -> None:
        if self._pub is not None:
            self._pub.close()
        for f in self._logs:
            f.close()


def rx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt rx``: from a file (sounder) or from a device (vusrp)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _device_requested(argv):
        from sounder.cli import rx_main as file_rx_main

        return file_rx_main(argv)
    args = _rx_parser().parse_args(argv)
    import vusrp
    from sounder import Receiver, SounderConfig, SounderError

    try:
        config = SounderConfig(sample_rate_hz=args.sample_rate, gold_index=args.gold)
        receiver = Receiver(config, mode=args.mode, gain_rx_db=args.gain_rx)
        total = int(round(args.seconds * config.sample_rate_hz))
        device = vusrp.open(args.device)
        outputs = _Outputs(args)
    except (vusrp.VusrpError, SounderError) as exc:
        print(f"foxhunt rx: error: {exc}", file=sys.stderr)
        return 2
    got = overflows = lost = measurements = 0
    try:
        device.set_rx_rate(config.sample_rate_hz)
        device.set_rx_freq(vusrp.TuneRequest(args.center_freq))
        device.set_rx_gain(args.gain_rx)
        streamer = device.get_rx_stream(vusrp.StreamArgs("fc32", "sc16"))
        streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        buffer = np.zeros(config.period_samples, np.complex64)
        md = vusrp.RXMetadata()
        idle_since = time.monotonic()
        while got < total:
            n = streamer.recv(buffer[: min(buffer.size, total - got)], md, 0.2)
            if md.error_code == vusrp.RXMetadataErrorCode.overflow:
                overflows += 1
                lost += md.lost_samples
                print(f"foxhunt rx: overflow, {md.lost_samples} samples lost", file=sys.stderr)
                # keep the receiver's timeline: the lost samples are heard as nothing
                fill = min(md.lost_samples, total - got)
                for m in receiver.process(np.zeros(fill, np.complex64)):
                    outputs.emit(m)
                    measurements += 1
                got += fill
                continue
            if n == 0:
                if time.monotonic() - idle_since > args.timeout:
                    print(f"foxhunt rx: no samples for {args.timeout} s; stopping", file=sys.stderr)
                    break
                continue
            idle_since = time.monotonic()
            for m in receiver.process(buffer[:n]):
                outputs.emit(m)
                measurements += 1
            got += n
            if outputs.stdout_closed and not outputs.has_sinks:
                break  # nobody is listening any more
        streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.stop_cont))
    except (vusrp.VusrpError, SounderError) as exc:
        print(f"foxhunt rx: error: {exc}", file=sys.stderr)
        return 1
    finally:
        outputs.close()
        device.close()
    print(f"foxhunt rx: {got} samples, {measurements} measurements, {overflows} overflows, {lost} lost",
          file=sys.stderr)
    return 0 if got else 1
