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
import contextlib
import io
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from sounder.pipes import stdout_gone

from search.cliargs import nonempty
from search.jsonsafe import json_safe

__all__ = ["tx_main", "rx_main", "PUB_MAX_SUBSCRIPTION_BYTES"]

PUB_MAX_SUBSCRIPTION_BYTES = 4096  # the largest subscription message ``--pub`` accepts from a peer

_CHUNK_PERIODS = 4


def _device_requested(argv: Sequence[str]) -> bool:
    return any(a == "--device" or a.startswith("--device=") for a in argv)


def _file_mode(file_main, device_parser, argv: list[str]) -> int:
    """Run the sounder's file command line; its ``--help`` is followed by the device mode's.

    Without this, ``foxhunt tx --help`` showed only the file options, and the device ones
    (``--device``, ``--gain``, ``--pub``, ...) only after ``--device X --help``.
    """
    if "-h" not in argv and "--help" not in argv:
        return file_main(argv)
    # the whole help is written at once, and a reader that leaves early (``foxhunt tx --help |
    # head -3``) ends it quietly: printing the device part after argparse's exit raised
    # BrokenPipeError with a traceback
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            status = file_main(argv)
    except SystemExit as exc:
        if exc.code not in (0, None):
            _write_stdout(captured.getvalue())
            raise
    else:  # "--help" was an option's value, not a request for help: what it printed goes out as is
        _write_stdout(captured.getvalue())
        return status
    _write_stdout(captured.getvalue() + "\nWith --device ARGS (a radio device instead of a file):\n\n"
                  + device_parser().format_help() + "\n")
    return 0


def _write_stdout(text: str) -> None:
    """Write *text* to stdout in one write and flush it; a closed pipe ends it quietly."""
    if not text:
        return
    try:
        sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        stdout_gone()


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


def _check_seconds(option: str, value: float) -> None:
    """Refuse a duration that is not a finite number >= 0 (the caller reports it: exit 2)."""
    from search.errors import ConfigError

    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{option}={value!r} must be a non-negative number")


def _status(exc: BaseException) -> int:
    """The exit status for an error met while running: 2 for bad arguments or input, 1 for a runtime failure.

    ``ConfigError``/``InputError`` (of any package: they are ``ValueError``) and ``DeviceNotFound``
    (a ``LookupError``) say the arguments were wrong, even when found only once the stream opens;
    a timeout or a lost peer is a failure of the run.
    """
    return 2 if isinstance(exc, (ValueError, LookupError)) else 1


class _Stop(Exception):
    """SIGTERM asked the command to stop (SIGINT comes as ``KeyboardInterrupt``)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _StopRequest:
    """The signal that asked the command to stop (``signum``; None while none did)."""

    signum: int | None = None


@contextlib.contextmanager
def _stop_on_signals(signals: tuple[int, ...], raise_at_once: bool):
    """While running, the first of *signals* stops the command cleanly (files closed, sockets too).

    With *raise_at_once* the handler raises ``_Stop`` wherever the command is (``tx``: a send may
    wait ``--timeout`` s for the receiver); otherwise it only records the signal in the yielded
    ``_StopRequest`` and the command's loop ends at its next turn (``rx``: within one 0.2 s
    receive, never between a measurement printed and the same one logged). Each handler is
    one-shot: a second signal during the clean-up acts as before (SIGTERM kills, SIGINT raises
    ``KeyboardInterrupt``). An ignored signal stays ignored; outside the main thread (no signal
    handlers there) nothing changes.
    """
    request = _StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    # an ignored signal stays ignored (a background job's SIGINT)
    previous = {signum: signal.getsignal(signum) or signal.SIG_DFL for signum in signals}
    previous = {signum: old for signum, old in previous.items() if old is not signal.SIG_IGN}

    def handler(signum, frame):
        signal.signal(signum, previous[signum])
        if raise_at_once:
            raise _Stop(signum)
        request.signum = signum

    for signum in previous:
        signal.signal(signum, handler)
    try:
        yield request
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def _stop_signal(exc: BaseException) -> int:
    """The signal number a ``KeyboardInterrupt`` or ``_Stop`` stands for."""
    return exc.signum if isinstance(exc, _Stop) else int(signal.SIGINT)


def tx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt tx``: to a file (sounder) or to a device (vusrp).

    Returns 0 when every sample went out, 1 when the run failed (the receiver took no samples
    for ``--timeout`` s), 2 for bad arguments (found at once or when the stream opens), and
    128 + the signal number after SIGINT/SIGTERM (one summary line, no traceback).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _device_requested(argv):
        from sounder.cli import tx_main as file_tx_main

        return _file_mode(file_tx_main, _tx_parser, argv)
    args = _tx_parser().parse_args(argv)
    with _stop_on_signals((signal.SIGTERM,), raise_at_once=True):
        try:
            return _tx_device(args)
        except (KeyboardInterrupt, _Stop) as exc:  # during the set-up or the clean-up
            signum = _stop_signal(exc)
            print(f"foxhunt tx: stopped by {signal.Signals(signum).name}", file=sys.stderr)
            return 128 + signum


def _tx_device(args) -> int:
    import vusrp
    from sounder import SounderConfig, SounderError, Transmitter
    from sounder.cli import check_radio_options, check_room

    from search.errors import SearchError

    try:
        _check_seconds("--seconds", args.seconds)
        _check_seconds("--timeout", args.timeout)
        check_radio_options(sample_rate=args.sample_rate, amplitude=args.amplitude, gold=args.gold)
        options = {"sample_rate_hz": args.sample_rate, "gold_index": args.gold}
        if args.amplitude is not None:
            options["amplitude"] = args.amplitude
        config = SounderConfig(**options)
        total = int(round(args.seconds * config.sample_rate_hz))
        device = vusrp.open(args.device)
        if getattr(device, "device_type", None) == "file":   # a recording: it must fit on the disk
            from vusrp.sigmf_io import data_path

            try:
                check_room(str(data_path(device.args.str("path"))), total * 8)
            except SounderError:
                device.close()
                raise
    except (vusrp.VusrpError, SounderError, SearchError) as exc:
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
            # returns early once the receiver takes nothing for --timeout s, gone or not
            done = streamer.send(samples, md, args.timeout)
            sent += done
            if done < n:
                raise vusrp.StreamTimeout(f"the receiver took no samples for {args.timeout} s ({sent} sent)")
    except (KeyboardInterrupt, _Stop) as exc:
        signum = _stop_signal(exc)
        print(f"foxhunt tx: stopped by {signal.Signals(signum).name} after {sent} samples "
              f"({sent / config.sample_rate_hz:.3f} s)", file=sys.stderr)
        return 128 + signum
    except (vusrp.VusrpError, SounderError, SearchError) as exc:
        print(f"foxhunt tx: error: {exc}", file=sys.stderr)
        return _status(exc)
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
    p.add_argument("--pub", type=nonempty, metavar="ADDR", default=None, help="publish measurements (JSON) on a ZeroMQ PUB socket")
    p.add_argument("--log", type=nonempty, metavar="DIR", default=None, help="write power_log.csv / quality_log.csv into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object per period (JSON lines)")
    return p


class _Outputs:
    """Where measurements go: stdout, a PUB socket, AERPAW-style log files.

    Raises
    ------
    search.errors.ConfigError
        ``--pub`` cannot bind (a port in use, a malformed address) or ``--log`` cannot be a
        directory (an existing file, no permission).
    vusrp.SecurityError
        ``--pub`` on every interface or on an unknown transport.
    """

    def __init__(self, args) -> None:
        self.json = args.json
        self.stdout_closed = False  # the reader went away (``foxhunt rx ... | head``)
        self._pub = None
        self._pub_addr = args.pub
        self._logs: list = []
        try:
            if args.pub:
                self._open_pub(args.pub)
            if args.log:
                self._open_logs(Path(args.log))
        except BaseException:
            self.close()
            raise

    def _open_pub(self, addr: str) -> None:
        import zmq

        from search.errors import ConfigError
        from vusrp.security import check_bind_address

        from vusrp.errors import ConfigError as VusrpConfigError

        try:
            check_bind_address(addr)  # loopback unless told, a port in 1-65535
        except VusrpConfigError as exc:
            raise ConfigError(f"--pub {addr}: cannot bind: {exc}") from exc
        if not addr.startswith(("tcp://", "ipc://")):   # no other process can subscribe to inproc://
            raise ConfigError(f"--pub {addr}: subscribers are other processes: use tcp:// or ipc://")
        self._pub = zmq.Context.instance().socket(zmq.PUB)
        self._pub.linger = 1000
        # a PUB socket reads its subscribers' subscriptions: bounded, as every receiving socket is
        # (one 32 MiB subscription took 1.5 GiB of the publisher's memory in libzmq's trie)
        self._pub.setsockopt(zmq.MAXMSGSIZE, PUB_MAX_SUBSCRIPTION_BYTES)
        try:
            self._pub.bind(addr)
        except zmq.ZMQError as exc:
            self._pub.close(0)
            self._pub = None
            raise ConfigError(f"--pub {addr}: cannot bind: {exc}") from exc

    def _open_logs(self, folder: Path) -> None:
        from search.errors import ConfigError

        try:
            folder.mkdir(parents=True, exist_ok=True)
            # line-buffered: every measurement is on disk at once (``tail -f``; nothing lost on a kill)
            self._power = open(folder / "power_log.csv", "w", encoding="utf-8", buffering=1)  # noqa: SIM115
            self._logs.append(self._power)
            self._quality = open(folder / "quality_log.csv", "w", encoding="utf-8", buffering=1)  # noqa: SIM115
            self._logs.append(self._quality)
            self._power.write("timestamp_unix_s,t_s,period,power_db,locked\n")
            self._quality.write("timestamp_unix_s,t_s,period,quality_db,locked\n")
        except OSError as exc:
            raise ConfigError(f"--log {folder}: cannot write the logs there: {exc}") from exc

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
                stdout_gone()
        if self._pub is not None:
            self._pub.send_string(line)
        if self._logs:
            stamp = time.time()
            try:
                self._power.write(f"{stamp:.6f},{m.t_s:.6f},{m.period},{m.power_db:.3f},{int(m.locked)}\n")
                self._quality.write(f"{stamp:.6f},{m.t_s:.6f},{m.period},{m.quality_db:.3f},{int(m.locked)}\n")
            except OSError as exc:  # a full disk: an error, not measurements silently missing
                from search.errors import SearchError

                raise SearchError(f"--log: cannot write {self._power.name}: {exc}") from exc

    @property
    def has_sinks(self) -> bool:
        """Whether measurements still go somewhere besides stdout (PUB socket, log files)."""
        return self._pub is not None or bool(self._logs)

    def close(self) -> None:
        if self._pub is not None:
            from vusrp.security import remove_ipc_file

            self._pub.close()
            self._pub = None
            remove_ipc_file(self._pub_addr)  # an ipc:// bind leaves its socket file behind
        for f in self._logs:
            f.close()
        self._logs = []


def rx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt rx``: from a file (sounder) or from a device (vusrp).

    Returns 0 when samples were received, 1 when none were (or the run failed), 2 for bad
    arguments (found at once or when the stream opens), and 128 + the signal number after
    SIGINT/SIGTERM (the logs closed, one summary line, no traceback).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not _device_requested(argv):
        from sounder.cli import rx_main as file_rx_main

        return _file_mode(file_rx_main, _rx_parser, argv)
    args = _rx_parser().parse_args(argv)
    with _stop_on_signals((signal.SIGTERM, signal.SIGINT), raise_at_once=False) as stop:
        try:
            return _rx_device(args, stop)
        except (KeyboardInterrupt, _Stop) as exc:  # during the set-up or the clean-up
            signum = _stop_signal(exc)
            print(f"foxhunt rx: stopped by {signal.Signals(signum).name}", file=sys.stderr)
            return 128 + signum


def _rx_device(args, stop: _StopRequest) -> int:
    import vusrp
    from sounder import Receiver, SounderConfig, SounderError, warm_up
    from sounder.cli import check_radio_options

    from search.errors import SearchError

    errors = (vusrp.VusrpError, SounderError, SearchError)
    device = outputs = None
    try:
        _check_seconds("--seconds", args.seconds)
        _check_seconds("--timeout", args.timeout)
        check_radio_options(sample_rate=args.sample_rate, gain_rx=args.gain_rx, gold=args.gold)
        config = SounderConfig(sample_rate_hz=args.sample_rate, gold_index=args.gold)
        total = int(round(args.seconds * config.sample_rate_hz))
        # the kernels now, not at the first lock: a realtime stream would hear that stall (up to
        # 10 s with an empty numba cache) as overflows, and a realtime recording ran on under it
        warm_up(config, args.mode)
        device = vusrp.open(args.device)
        outputs = _Outputs(args)
    except errors as exc:
        if device is not None:
            device.close()
        print(f"foxhunt rx: error: {exc}", file=sys.stderr)
        return 2
    got = overflows = lost = measurements = 0
    stopped = None
    ended = False
    # a file device's end of burst is the end of the recording; a network TX may start another
    file_device = getattr(device, "device_type", None) == "file"
    try:
        device.set_rx_rate(config.sample_rate_hz)
        device.set_rx_freq(vusrp.TuneRequest(args.center_freq))
        device.set_rx_gain(args.gain_rx)
        # the gain the device really set (it coerces to its 1 dB steps and range, as UHD does)
        receiver = Receiver(config, mode=args.mode, gain_rx_db=device.get_rx_gain())
        streamer = device.get_rx_stream(vusrp.StreamArgs("fc32", "sc16"))
        streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        buffer = np.zeros(config.period_samples, np.complex64)
        md = vusrp.RXMetadata()
        idle_since = time.monotonic()
        while got < total and stop.signum is None:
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
            if n:
                idle_since = time.monotonic()
                for m in receiver.process(buffer[:n]):
                    outputs.emit(m)
                    measurements += 1
                got += n
            if file_device and md.end_of_burst:
                ended = True  # nothing more will come: no need to wait out --timeout
                break
            if n == 0:
                if time.monotonic() - idle_since > args.timeout:
                    print(f"foxhunt rx: no samples for {args.timeout} s; stopping", file=sys.stderr)
                    break
                continue
            if outputs.stdout_closed and not outputs.has_sinks:
                break  # nobody is listening any more
        streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.stop_cont))
    except (KeyboardInterrupt, _Stop) as exc:  # a second SIGINT, or one outside the loop
        stopped = _stop_signal(exc)
    except errors as exc:
        print(f"foxhunt rx: error: {exc}", file=sys.stderr)
        return _status(exc)
    finally:
        outputs.close()
        device.close()
    if stopped is None:
        stopped = stop.signum
    if ended and got < total:
        print(f"foxhunt rx: the recording ended after {got} of {total} samples", file=sys.stderr)
    head = f"stopped by {signal.Signals(stopped).name}; " if stopped is not None else ""
    print(f"foxhunt rx: {head}{got} samples, {measurements} measurements, {overflows} overflows, {lost} lost",
          file=sys.stderr)
    if stopped is not None:
        return 128 + stopped
    return 0 if got else 1
