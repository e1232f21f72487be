"""Command lines of the sounder: ``tx_main`` (write a waveform file) and ``rx_main`` (measure a file).

Both are ``main(argv=None) -> int`` functions; ``foxhunt tx|rx`` and ``python -m sounder tx|rx``
run them. ``rx --json`` prints one JSON object per PN period (JSON lines), for machines.

A recording with gaps (samples its recorder lost; see ``sounder.fileio``) is read with each
gap as zeros, so later periods keep their sample indices; ``rx`` says so on stderr, and each
JSON object then carries ``lost_samples``, the zero-filled samples within that period.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

from .config import SounderConfig
from .errors import SounderError
from .fileio import FORMATS, IqWriter, format_of, open_iq
from .jsonsafe import finite_or_none
from .pipes import stdout_gone

__all__ = ["rx_main", "tx_main", "check_radio_options", "check_room"]

MAX_CENTER_FREQ_HZ = 1e12  # the largest --center-freq (SigMF's schema bound)


def check_radio_options(sample_rate: float | None = None, gain_rx: float | None = None,
                        amplitude: float | None = None, gold: int | None = None) -> None:
    """Refuse a ``--sample-rate``, ``--gain-rx``, ``--amplitude`` or ``--gold`` the sounder cannot
    take, naming the option (the bounds :class:`SounderConfig` and :class:`~sounder.rx.Receiver`
    enforce, said in the user's terms)."""
    from .config import MAX_AMPLITUDE, MAX_SAMPLE_RATE_HZ
    from .rx import MAX_GAIN_RX_DB

    n_gold = (1 << SounderConfig.pn_degree) + 1   # Gold codes of the default degree-12 code
    if gold is not None and not 0 <= gold < n_gold:
        raise SounderError(f"--gold={gold!r} must be a Gold code index in 0..{n_gold - 1}")
    if amplitude is not None and not (math.isfinite(amplitude) and 0 < amplitude <= MAX_AMPLITUDE):
        raise SounderError(f"--amplitude={amplitude!r} must be a linear scale in (0, {MAX_AMPLITUDE:g}]")
    if sample_rate is not None and not (math.isfinite(sample_rate) and 0 < sample_rate <= MAX_SAMPLE_RATE_HZ):
        raise SounderError(f"--sample-rate={sample_rate!r} must be a rate in (0, {MAX_SAMPLE_RATE_HZ:g}] Hz")
    if gain_rx is not None and not (math.isfinite(gain_rx) and abs(gain_rx) <= MAX_GAIN_RX_DB):
        raise SounderError(f"--gain-rx={gain_rx!r} must be a gain within +-{MAX_GAIN_RX_DB:g} dB")


def _sample_type(args) -> str:
    """The sample type ``foxhunt tx`` will write: sc16 for ``.sc16`` files and ci16 SigMF."""
    fmt = args.format or format_of(args.out)
    return "sc16" if fmt == "sc16" or (fmt == "sigmf" and args.sigmf_datatype == "sc16") else "cf32"


def check_room(out: str, nbytes: int) -> None:
    """Refuse a write larger than the free space of *out*'s file system (``--seconds 1e300``
    had filled the disk at 1 GB/s)."""
    import shutil
    from pathlib import Path

    folder = Path(out).resolve().parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return   # the writer names the folder's problem
    if nbytes > free:
        raise SounderError(f"{out}: {nbytes / 1e9:.3g} GB of samples do not fit in the {free / 1e9:.3g} GB free "
                           f"on its file system (shorten --seconds)")


def _progress(description: str, enabled: bool):
    """A rich progress bar on stderr (shown only for long work on a terminal)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn(description), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                    TimeRemainingColumn(), transient=True, disable=not enabled, console=Console(stderr=True))


def _tx_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt tx", description=(
        "Write the PN sounder waveform (AERPAW's TX chain: GNU Radio glfsr m-sequence, RRC pulses) to a "
        "file: raw .cf32/.sc16 by extension, or SigMF (.sigmf-meta)."))
    p.add_argument("--seconds", type=float, required=True, help="duration to write, in seconds")
    p.add_argument("--out", required=True, help="output file (.cf32, .sc16, .sigmf-meta)")
    p.add_argument("--format", choices=FORMATS, default=None, help="override the format given by the extension")
    p.add_argument("--sigmf-datatype", choices=("cf32", "sc16"), default="cf32",
                   help="sample type inside a SigMF recording (default cf32)")
    p.add_argument("--gold", type=int, default=None, metavar="K",
                   help="transmit Gold code K instead of the m-sequence (several rovers)")
    p.add_argument("--amplitude", type=float, default=SounderConfig.amplitude, help="linear scale (default 0.6)")
    p.add_argument("--sample-rate", type=float, default=SounderConfig.sample_rate_hz,
                   help="sample rate in Hz (default 2e6)")
    p.add_argument("--center-freq", type=float, default=3.4e9, help="centre frequency recorded in SigMF (Hz)")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of a sentence")
    return p


def tx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt tx``: write *seconds* of the sounder waveform to a file."""
    args = _tx_parser().parse_args(argv)
    from .tx import Transmitter

    try:
        if not (math.isfinite(args.seconds) and args.seconds >= 0):
            raise SounderError(f"--seconds={args.seconds!r} must be a non-negative number")
        # SigMF's core:frequency is a finite number (NaN wrote invalid JSON; inf and 1e21 failed
        # the schema with a traceback); 0-1e12 Hz covers every radio and SigMF's own bound
        if not (math.isfinite(args.center_freq) and 0.0 <= args.center_freq <= MAX_CENTER_FREQ_HZ):
            raise SounderError(f"--center-freq={args.center_freq!r} must be a frequency in 0-{MAX_CENTER_FREQ_HZ:g} Hz")
        check_radio_options(sample_rate=args.sample_rate, amplitude=args.amplitude, gold=args.gold)
        config = SounderConfig(sample_rate_hz=args.sample_rate, gold_index=args.gold, amplitude=args.amplitude)
        total = int(round(args.seconds * config.sample_rate_hz))
        if total < 1:
            raise SounderError(f"--seconds={args.seconds!r} at {config.sample_rate_hz:g} Hz is no sample")
        check_room(args.out, total * (4 if _sample_type(args) == "sc16" else 8))
        tx = Transmitter(config)
        writer = IqWriter(args.out, args.format, sample_rate_hz=config.sample_rate_hz,
                          center_freq_hz=args.center_freq, sigmf_datatype=args.sigmf_datatype,
                          description=f"foxhunt PN sounder, degree {config.pn_degree}"
                                      + (f", Gold code {args.gold}" if args.gold is not None else ""))
        chunk = config.period_samples * 16
        with writer, _progress("tx", sys.stderr.isatty() and total > 50 * chunk) as bar:
            task = bar.add_task("tx", total=total)
            while tx.sample_index < total:
                n = min(chunk, total - tx.sample_index)
                writer.write(tx.generate(n))
                bar.advance(task, n)
    except SounderError as exc:
        print(f"foxhunt tx: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the disk is full, the file cannot be written: say so, no traceback
        print(f"foxhunt tx: error: cannot write {args.out}: {exc}", file=sys.stderr)
        return 1
    summary = {"out": str(writer.data_path), "format": writer.format, "samples": writer.samples_written,
               "seconds": writer.samples_written / config.sample_rate_hz, "sample_rate_hz": config.sample_rate_hz,
               "gold_index": args.gold}
    try:
        if args.json:
            print(json.dumps(summary), flush=True)
        else:
            print(f"wrote {summary['samples']} samples ({summary['seconds']:.3f} s) to {summary['out']}",
                  flush=True)
    except BrokenPipeError:
        stdout_gone()  # the file is written: the summary's reader left, not an error
    return 0


def _rx_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt rx", description=(
        "Measure power_db / quality_db per PN period from an IQ recording (.cf32, .sc16, SigMF)."))
    p.add_argument("--in", dest="inp", required=True, help="input recording")
    p.add_argument("--format", choices=FORMATS, default=None, help="override the format given by the extension")
    p.add_argument("--mode", choices=("fast", "aerpaw"), default="fast",
                   help="fast: foxhunt's acquisition+tracking receiver; aerpaw: the GNU Radio chain replica")
    p.add_argument("--gain-rx", type=float, default=30.0, metavar="DB",
                   help="receiver gain subtracted from the correlation peak (default 30)")
    p.add_argument("--gold", type=int, default=None, metavar="K", help="receive Gold code K")
    p.add_argument("--sample-rate", type=float, default=None,
                   help="sample rate in Hz (default: from SigMF metadata, else 2e6)")
    p.add_argument("--max-cfo", type=float, default=None, metavar="HZ",
                   help="--mode fast: carrier offsets searched, +-HZ (default min(12e3, 0.95*chip_rate/4); "
                        "must be below chip_rate/4)")
    p.add_argument("--cir", action="store_true", help="include the correlation profile (cir_re, cir_im) in JSON")
    p.add_argument("--json", action="store_true", help="print one JSON object per period (JSON lines)")
    return p


def rx_main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt rx``: run a receiver over a recording and print its measurements."""
    args = _rx_parser().parse_args(argv)
    from .rx import Receiver

    try:
        check_radio_options(sample_rate=args.sample_rate, gain_rx=args.gain_rx, gold=args.gold)
        iq = open_iq(args.inp, args.format)
        # `is None`, not falsiness: --sample-rate 0 (or a SigMF rate of 0) is an error, not "not given"
        rate = args.sample_rate if args.sample_rate is not None else iq.sample_rate_hz
        if rate is None:
            rate = SounderConfig.sample_rate_hz
        config = SounderConfig(sample_rate_hz=float(rate), gold_index=args.gold)
        options = {}
        if args.max_cfo is not None:
            if args.mode != "fast":
                raise SounderError("--max-cfo applies to --mode fast only (the aerpaw chain has no search)")
            options["max_cfo_hz"] = args.max_cfo
        rx = Receiver(config, mode=args.mode, gain_rx_db=args.gain_rx, return_cir=args.cir, **options)
        for note in iq.notes:  # samples the recorder lost: said, not silently skipped
            print(f"foxhunt rx: warning: {note}", file=sys.stderr)
        chunk = config.period_samples * 8
        total = len(iq) + iq.lost_samples
        if total < config.period_samples:   # said, not an empty output without a word
            print(f"foxhunt rx: note: {args.inp} holds {total} samples, less than one sounder period "
                  f"({config.period_samples}): no measurement", file=sys.stderr)
        with _progress("rx", sys.stderr.isatty() and not args.json and total > 50 * chunk) as bar:
            task = bar.add_task("rx", total=total)
            # gaps read as zeros: the periods after one keep the recording's sample indices
            for part in iq.timeline(chunk):
                for m in rx.process(part):
                    lost = iq.lost_in(m.sample_index, config.period_samples) if iq.gaps else 0
                    if args.json:
                        record = m.to_dict(include_cir=args.cir)
                        if iq.gaps:
                            record["lost_samples"] = lost  # zero-filled samples in this period
                        print(json.dumps(finite_or_none(record), allow_nan=False))
                    else:
                        print(f"{m.period:6d} t={m.t_s:9.4f}s power={m.power_db:7.2f} dB "
                              f"quality={m.quality_db:6.2f} dB snr={m.snr_db:6.2f} dB "
                              f"cfo={m.cfo_hz:9.1f} Hz {'locked' if m.locked else 'lost'}"
                              + (f" ({lost} samples lost)" if lost else ""))
                bar.advance(task, part.size)
            sys.stdout.flush()  # here, where a closed pipe is caught, not at the interpreter's exit
    except BrokenPipeError:
        # the reader went away (``foxhunt rx ... --json | head -1``): it took what it wanted, so
        # stop quietly with status 0, as the device mode does
        stdout_gone()
        return 0
    except SounderError as exc:
        print(f"foxhunt rx: error: {exc}", file=sys.stderr)
        return 2
    return 0
