"""``python -m vusrp record|replay|bench|keys``: the package's command line.

``record``  receive from any device into a SigMF recording (overflows become annotations).
``replay``  stream a SigMF recording (``type=file``) into any TX device, keeping its timing.
``bench``   transport throughput and latency against raw pyzmq, same run (see ``vusrp.bench``).
``keys``    write CURVE key pairs for ``curve=DIR``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence

import numpy as np

from .errors import ConfigError, StreamTimeout, VusrpError

__all__ = ["main"]


def _nonempty(text: str) -> str:
    """An option's value that must not be empty (``""`` had meant the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def _base_name(text: str) -> str:
    """A recording's base name: not empty, not a folder, not ending in a separator (``""`` and
    ``DIR/`` had recorded into hidden ``.sigmf-meta`` / ``.sigmf-data`` files)."""
    from pathlib import Path

    from .sigmf_io import meta_path

    _nonempty(text)
    if text.endswith(("/", os.sep)) or Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give the recording's base name (DIR/NAME)")
    if meta_path(text).name == ".sigmf-meta":
        raise argparse.ArgumentTypeError(f"{text!r} has no name before its SigMF suffix")
    return text


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m vusrp", description="Virtual USRP tools: SigMF, benchmark, keys.")
    sub = p.add_subparsers(dest="command", required=True)

    rec = sub.add_parser("record", help="record a device's RX stream into a SigMF recording")
    rec.add_argument("--device", required=True, help='device args, e.g. "type=zmq,addr=tcp://127.0.0.1:5555"')
    rec.add_argument("--out", required=True, type=_base_name,
                     help="recording base name (NAME.sigmf-meta / NAME.sigmf-data)")
    rec.add_argument("--samples", type=int, required=True, help="number of samples to record")
    rec.add_argument("--format", choices=("fc32", "sc16"), default="fc32", help="cf32_le or ci16_le (default fc32)")
    rec.add_argument("--rate", type=float, default=None, help="RX sample rate in Hz (default: the device's)")
    rec.add_argument("--freq", type=float, default=None, help="RX centre frequency in Hz (default: the device's)")
    rec.add_argument("--timeout", type=float, default=5.0, help="stop after this many seconds without samples")
    rec.add_argument("--json", action="store_true", help="print a JSON summary")

    rep = sub.add_parser("replay", help="stream a SigMF recording into a TX device")
    rep.add_argument("--in", dest="path", required=True,
                     help="the recording (.sigmf-meta, base name or .sigmf archive)")
    rep.add_argument("--device", required=True, help="TX device args")
    rep.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                     help="read the file as fast as the receiver pulls, or paced at its rate")
    rep.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the receiver")
    rep.add_argument("--json", action="store_true", help="print a JSON summary")

    ben = sub.add_parser("bench", help="throughput/latency of vusrp endpoints against raw pyzmq, same run")
    ben.add_argument("--transports", default="inproc,ipc,tcp", help="comma-separated (default inproc,ipc,tcp)")
    ben.add_argument("--sizes", default="1024,16384,65536,262144", help="samples per frame, comma-separated")
    ben.add_argument("--samples", type=int, default=1 << 25, help="fc32 samples moved per timed run")
    ben.add_argument("--rounds", type=int, default=5, help="interleaved raw/vusrp runs per cell (best kept)")
    ben.add_argument("--json", action="store_true", help="print the rows as JSON")

    keys = sub.add_parser("keys", help="write CURVE server/client key pairs into DIR and authorise the client")
    keys.add_argument("directory", type=_nonempty)
    keys.add_argument("--force", action="store_true", help="replace keys already in DIR (refused otherwise)")
    keys.add_argument("--json", action="store_true", help="print the key paths as JSON")
    return p


def _record(args) -> dict:
    from . import open as open_device
    from .sigmf_io import record

    if args.samples < 1:
        raise ConfigError(f"--samples={args.samples} must be >= 1")
    if not (math.isfinite(args.timeout) and args.timeout >= 0):
        raise ConfigError(f"--timeout={args.timeout!r} must be a non-negative number")
    device = open_device(args.device)
    try:
        if args.rate is not None:
            device.set_rx_rate(args.rate)
        if args.freq is not None:
            from .types import TuneRequest

            device.set_rx_freq(TuneRequest(args.freq))
        result = record(device, args.out, args.samples, cpu_format=args.format, timeout_s=args.timeout)
    finally:
        device.close()
    if not result["samples"]:
        # as foxhunt rx: a recording of nothing is a failed run, not a success
        raise StreamTimeout(f"no samples for {args.timeout} s: recorded nothing into {result['path']}")
    return result


def _replay(args) -> dict:
    from . import open as open_device
    from .sigmf_io import probe
    from .types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec,
                        TuneRequest, TXMetadata)
    from .wire import Format

    # a wait beyond a day is a typo (inf overflowed the socket's poll); NaN fails every comparison
    if not (math.isfinite(args.timeout) and 0 <= args.timeout <= 86400):
        raise ConfigError(f"--timeout={args.timeout!r} must be a number of seconds in 0-86400")
    info = probe(args.path)  # the metadata checked (InputError naming the file and field), the data not read
    fmt = "fc32" if info.fmt == Format.FC32 else "sc16"
    # the file device takes the recording's own rate and frequency (none given here)
    source = open_device(f"type=file,path={args.path},clock={args.clock},noise_dbfs=off,gain_ref_db=0,adc_bits=16")
    rate, freq = source.get_rx_rate(), source.get_rx_freq()
    try:
        sink = open_device(args.device)
    except BaseException:
        source.close()
        raise
    sent = overflows = lost = 0
    try:
        source.set_rx_gain(0)
        sink.set_tx_rate(rate)
        sink.set_tx_freq(TuneRequest(freq))
        rx = source.get_rx_stream(StreamArgs(fmt))
        tx = sink.get_tx_stream(StreamArgs(fmt))
        rx.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
        buffer = np.zeros((65536,) if fmt == "fc32" else (65536, 2), np.complex64 if fmt == "fc32" else np.int16)
        rmd, tmd = RXMetadata(), TXMetadata()
        first = True
        origin = None  # the recording's first tick (its core:global_index): it goes out at tick 0, gaps kept
        while True:
            n = rx.recv(buffer, rmd, 0.5)
            if rmd.error_code == RXMetadataErrorCode.overflow:
                overflows += 1
                lost += rmd.lost_samples
                continue
            if n == 0 and not rmd.end_of_burst:
                break
            tmd.start_of_burst = first
            tmd.end_of_burst = rmd.end_of_burst
            if origin is None:
                origin = rmd.time_spec.to_ticks(rate)
            tmd.has_time_spec = True  # the recording's timeline, gaps included
            tmd.time_spec = TimeSpec.from_ticks(rmd.time_spec.to_ticks(rate) - origin, rate)
            done = tx.send(buffer[:n], tmd, args.timeout)
            sent += done
            if done < n:
                raise VusrpError(f"replay: the receiver took no samples for {args.timeout} s ({sent} sent)")
            first = False
            if rmd.end_of_burst:
                break
    finally:
        source.close()
        sink.close()
    return {"path": info.where, "device": args.device, "samples": sent, "format": fmt,
            "sample_rate_hz": rate, "overflows": overflows, "lost_samples": lost}


def _bench(args) -> list[dict]:
    from .bench import check_suite, run_suite

    transports = tuple(t.strip() for t in args.transports.split(",") if t.strip())
    sizes = []
    for item in args.sizes.split(","):
        if not item.strip():
            continue
        try:
            sizes.append(int(item))
        except ValueError:
            raise ConfigError(f"--sizes: {item.strip()!r} is not a whole number of samples") from None
    check_suite(transports, tuple(sizes), args.samples, args.rounds)
    return run_suite(transports, tuple(sizes), args.samples, rounds=args.rounds)


def _print_bench(rows: list[dict]) -> None:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average (1 min) at the end: {load:.2f}")
    print(f"{'transport':9} {'spp':>6} {'raw MS/s':>9} {'vusrp MS/s':>10} {'ratio':>6} "
          f"{'raw MS/cpu-s':>12} {'vusrp MS/cpu-s':>14} {'ratio':>6} {'lossless':>8}")
    for row in rows:
        if "ratio" in row:
            print(f"{row['transport']:9} {row['spp']:6d} {row['raw_msps']:9.1f} {row['vusrp_msps']:10.1f} "
                  f"{row['ratio']:6.2f} {row['raw_msps_per_cpu_s']:12.1f} {row['vusrp_msps_per_cpu_s']:14.1f} "
                  f"{row['cpu_ratio']:6.2f} {str(row['lossless']):>8}")
    for row in rows:
        if "latency_raw_us" in row:
            print(f"latency {row['transport']:7} {row['spp']} samples: raw {row['latency_raw_us']:.1f} us, "
                  f"vusrp {row['latency_vusrp_us']:.1f} us")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``python -m vusrp``; return the exit status (0 ok, 1 failed, 2 bad arguments).

    ``record`` fails (1) when it recorded nothing (no sender within ``--timeout``) or writing
    failed (the metadata then says the recording is incomplete); a broken recording given to
    ``replay`` is a bad argument (2), with a message naming the file and the field.
    """
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        if args.command == "record":
            result = _record(args)
            print(json.dumps(result) if args.json else
                  f"recorded {result['samples']} samples into {result['path']} "
                  f"({result['overflows']} overflows, {result['lost_samples']} lost)")
        elif args.command == "replay":
            result = _replay(args)
            print(json.dumps(result) if args.json else f"replayed {result['samples']} samples into {args.device}")
        elif args.command == "bench":
            rows = _bench(args)
            if args.json:
                print(json.dumps({"load_average_1min": os.getloadavg()[0], "rows": rows}))
            else:
                _print_bench(rows)
        else:
            from .security import create_keys

            directory = create_keys(args.directory, force=args.force)
            paths = {"directory": str(directory), "server_public": str(directory / "server.key"),
                     "client_secret": str(directory / "client.key_secret"),
                     "authorized": str(directory / "authorized")}
            print(json.dumps(paths) if args.json else f"CURVE keys written to {directory} (use curve={directory})")
    except VusrpError as exc:
        print(f"python -m vusrp {args.command}: error: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    except OSError as exc:  # e.g. a file the command names cannot be opened: a message, not a traceback
        print(f"python -m vusrp {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0
