"""``foxhunt bench``: sounder throughput against baselines measured in the same run, on the same input.

What is measured (million complex samples per second of 2 MS/s input; ``*_msps`` the best of
``--repeats`` runs by the wall clock, ``*_msps_median`` their median, ``*_cpu_msps`` per CPU-second
of the process, all threads):

* ``rx_fast_msps``: :class:`sounder.rx_fast.FastReceiver` while tracking (steady state: the
  receiver acquires on the first periods, untimed, then the rest is fed in ``--chunk`` chunks).
* ``rx_fast_low_snr_msps``: the same at Es/N0 = -15 dB (the early/late filter pass runs).
* ``rx_fast_search_ms_per_period`` (and ``_cpu_ms_``): the same receiver acquiring on noise alone
  (one search task per period), in milliseconds per 32.76 ms period.
* ``rx_aerpaw_msps``: :class:`sounder.rx_aerpaw.AerpawReceiver` (the faithful chain).
* ``tx_msps``: :class:`sounder.tx.Transmitter` producing the waveform.
* ``scipy_baseline_msps``: the textbook receiver written with ``scipy.signal.oaconvolve``: RRC
  matched filter, keep one sample in 16, correlate with the sequence, per-period peak.
* ``gr_aerpaw_msps`` (when Debian's GNU Radio is installed, unless ``--no-gr``): AERPAW's GNU Radio
  receiver flowgraph (FLL band-edge, RRC, keep-one-in-16, Costas, FFT correlator) run as a
  separate process on the same samples, timed around ``top_block.run()`` only. The per-period
  Python roll/formula block of the original is left out, which can only flatter GNU Radio.

The input is the default waveform with a 1.5 kHz carrier offset and AWGN at Es/N0 = 20 dB (every
receiver locks on it), seeded. The machine's load average is recorded with the numbers: on a
shared 2-core machine, run it a few times.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .config import SounderConfig
from .errors import ConfigError, SounderError

__all__ = ["DEFAULT_SEED", "BenchInput", "Timing", "main", "make_input", "run_benchmarks", "scipy_baseline"]

DEFAULT_SEED = 2023  # the seed of a default run: its input (and so its numbers) are reproducible

GR_PYTHON = os.environ.get("FOXHUNT_GR_PYTHON", "/usr/bin/python3")

_GR_SCRIPT = textwrap.dedent('''
    import os, sys, time
    import numpy as np
    from gnuradio import gr, blocks, digital, filter as grfilter
    from gnuradio.filter import firdes
    path, chips_path, sps, fs, rolloff, ntaps, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3]), \\
        float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]), int(sys.argv[7])
    chips = np.fromfile(chips_path, dtype=np.float32)
    n = os.path.getsize(path) // 8

    def run_once():
        tb = gr.top_block()
        src = blocks.file_source(gr.sizeof_gr_complex, path, False)
        fll = digital.fll_band_edge_cc(sps, rolloff, 33, 2 * np.pi / sps / 100)
        rrc = grfilter.fir_filter_ccf(1, firdes.root_raised_cosine(1.0, fs, fs / sps, rolloff, ntaps))
        keep = blocks.keep_one_in_n(gr.sizeof_gr_complex, sps)
        costas = digital.costas_loop_cc(0.5, 2)
        corr = grfilter.fft_filter_ccc(1, [complex(c) for c in chips[::-1]])
        s2v = blocks.stream_to_vector(gr.sizeof_gr_complex, len(chips))
        sink = blocks.null_sink(gr.sizeof_gr_complex * len(chips))
        tb.connect(src, fll, rrc, keep, costas, corr, s2v, sink)
        t0 = time.perf_counter()
        c0 = time.process_time()  # all of the flowgraph's threads
        tb.run()
        return time.perf_counter() - t0, time.process_time() - c0

    for _ in range(repeats):
        wall, cpu = run_once()
        print("FOXHUNT_BENCH", n, wall, cpu, flush=True)
''')


class BenchInput:
    """The shared input: ``iq`` (complex64), its ``config``, ``warm`` (samples acquired untimed)
    and the ``seed`` it was drawn with."""

    def __init__(self, config: SounderConfig, iq: np.ndarray, warm: int, seed: int = DEFAULT_SEED) -> None:
        self.config = config
        self.iq = iq
        self.warm = warm
        self.seed = seed


def make_input(seconds: float, *, config: SounderConfig = SounderConfig(), cfo_hz: float = 1500.0,
               esn0_db: float = 20.0, seed: int = DEFAULT_SEED) -> BenchInput:
    """*seconds* of the received waveform (carrier offset, AWGN at *esn0_db*), whole periods."""
    from .tx import waveform_period

    if not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"make_input: seconds={seconds!r} must be a positive finite number")
    p = config.period_samples
    warm_periods = 4
    n_periods = max(int(round(seconds * config.sample_rate_hz / p)), 2) + warm_periods
    wave = waveform_period(config)
    x = np.tile(wave, n_periods)
    rng = np.random.default_rng(seed)
    n = np.arange(x.size)
    x = x * np.exp(2j * np.pi * cfo_hz * n / config.sample_rate_hz)
    sigma2 = float(np.mean(np.abs(wave) ** 2)) * config.sps / 10 ** (esn0_db / 10)
    x = x + np.sqrt(sigma2 / 2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    iq = np.ascontiguousarray(x, dtype=np.complex64)
    iq.sum()  # touch every page before anything is timed
    return BenchInput(config, iq, warm_periods * p, seed)


class Timing(NamedTuple):
    """One timed run: wall-clock seconds and the process's CPU seconds (all its threads)."""

    wall_s: float
    cpu_s: float


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(t0: tuple[float, float]) -> Timing:
    return Timing(time.perf_counter() - t0[0], time.process_time() - t0[1])


def _timings(fn: Callable[[], Timing], repeats: int) -> list[Timing]:
    """*repeats* timings (``fn`` returns one)."""
    return [fn() for _ in range(max(1, repeats))]


def _time_rx_fast(inp: BenchInput, chunk: int) -> Timing:
    from .rx_fast import FastReceiver

    rx = FastReceiver(inp.config)
    rx.process(inp.iq[: inp.warm])
    if rx.state != "track":
        raise SounderError("benchmark input did not acquire: check the input generator")
    body = inp.iq[inp.warm:]
    t0 = _clock()
    for i in range(0, body.size, chunk):
        rx.process(body[i: i + chunk])
    return _since(t0)


def _search_rng(seed: int | np.random.Generator) -> np.random.Generator:
    """The generator of the search benchmark's noise: *seed*'s own child stream (so it is not
    the input's noise again), or *seed* itself when it is a ``Generator``."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])


def _time_search(config: SounderConfig, periods: int, seed: int | np.random.Generator = DEFAULT_SEED) -> Timing:
    """Acquisition on noise alone, per period (wall-clock and CPU seconds); the noise is drawn
    from *seed* (the run's seed, or a ``Generator``)."""
    from .rx_fast import FastReceiver

    rng = _search_rng(seed)
    n = (periods + 2) * config.period_samples
    noise = (0.05 * (rng.standard_normal(n) + 1j * rng.standard_normal(n))).astype(np.complex64)
    rx = FastReceiver(config)
    rx.process(noise[: config.period_samples * 2])
    t0 = _clock()
    ms = rx.process(noise[config.period_samples * 2:])
    t = _since(t0)
    return Timing(t.wall_s / max(1, len(ms)), t.cpu_s / max(1, len(ms)))


def _time_rx_aerpaw(inp: BenchInput, chunk: int) -> Timing:
    from .rx_aerpaw import AerpawReceiver

    rx = AerpawReceiver(inp.config)
    rx.process(inp.iq[: inp.config.period_samples])
    body = inp.iq[inp.warm:]
    t0 = _clock()
    for i in range(0, body.size, chunk):
        rx.process(body[i: i + chunk])
    return _since(t0)


def _time_tx(config: SounderConfig, n: int, chunk: int) -> Timing:
    from .tx import Transmitter

    tx = Transmitter(config)
    tx.generate(chunk)
    t0 = _clock()
    done = 0
    while done < n:
        tx.generate(min(chunk, n - done))
        done += chunk
    return _since(t0)


def scipy_baseline(iq: np.ndarray, config: SounderConfig = SounderConfig()) -> np.ndarray:
    """The textbook correlating receiver with ``scipy.signal.oaconvolve``: per-period peak |c|.

    RRC matched filter at the full rate, keep one sample per chip, correlate with the sequence,
    take each period's largest magnitude. No carrier or timing recovery: a throughput baseline.
    """
    from scipy.signal import oaconvolve

    from .rrc import rrc_taps

    taps = rrc_taps(1.0, config.sample_rate_hz, config.chip_rate_hz, config.rolloff, config.ntaps).astype(np.float32)
    y = oaconvolve(iq, taps, mode="full")[taps.size - 1:: config.sps]
    chips = config.chips().astype(np.float32)
    c = oaconvolve(y, chips[::-1], mode="full")[chips.size - 1:]
    n = (c.size // chips.size) * chips.size
    return np.abs(c[:n]).reshape(-1, chips.size).max(axis=1)


def _time_scipy(inp: BenchInput) -> Timing:
    body = inp.iq[inp.warm:]
    t0 = _clock()
    scipy_baseline(body, inp.config)
    return _since(t0)


def gr_available() -> bool:
    """Whether Debian's GNU Radio can be run as the benchmark peer."""
    if not Path(GR_PYTHON).exists():
        return False
    proc = subprocess.run([GR_PYTHON, "-c", "from gnuradio import gr, blocks, digital, filter"],
                          capture_output=True, text=True, timeout=120, env=_gr_env())
    return proc.returncode == 0


def _gr_env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


def _time_gr(inp: BenchInput, repeats: int) -> list[Timing]:
    """GNU Radio's AERPAW flowgraph over the input, per run (timed inside ``run()`` only)."""
    cfg = inp.config
    tmp = Path(tempfile.mkdtemp(prefix="foxhunt-bench-"))
    try:
        data = tmp / "in.cf32"
        chips = tmp / "chips.f32"
        inp.iq[inp.warm:].tofile(data)
        cfg.chips().astype(np.float32).tofile(chips)
        proc = subprocess.run(
            [GR_PYTHON, "-c", _GR_SCRIPT, str(data), str(chips), str(cfg.sps), repr(cfg.sample_rate_hz),
             repr(cfg.rolloff), str(cfg.ntaps), str(repeats)],
            capture_output=True, text=True, timeout=600, env=_gr_env())
        if proc.returncode != 0:
            raise SounderError(f"GNU Radio flowgraph failed: {proc.stderr.strip()[-500:]}")
        runs = [Timing(float(line.split()[2]), float(line.split()[3])) for line in proc.stdout.splitlines()
                if line.startswith("FOXHUNT_BENCH ")]
        if not runs:
            raise SounderError(f"GNU Radio flowgraph printed no timing: {proc.stdout.strip()[-500:]}")
        return runs
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_benchmarks(*, quick: bool = False, seconds: float | None = None, repeats: int | None = None,
                   chunk: int = 1 << 20, with_gr: bool = True, progress: bool = False,
                   seed: int = DEFAULT_SEED) -> dict:
    """Measure everything and return the results (what ``foxhunt bench --json`` prints).

    Each item is timed *repeats* times over the same input; ``*_msps`` is the best run by the
    wall clock (the one least disturbed by other processes on a shared machine), ``*_msps_median``
    the median, ``*_cpu_msps`` samples per CPU-second of the process (all its threads: GNU Radio
    runs a thread per block), which a busy machine disturbs least. Every input (the received
    waveform's noise, and the noise the acquisition search runs on) is drawn from *seed*.
    """
    seconds = (1.0 if quick else 2.0) if seconds is None else float(seconds)
    repeats = (3 if quick else 7) if repeats is None else int(repeats)
    inp = make_input(seconds, seed=seed)
    low = make_input(seconds, esn0_db=-15.0, seed=seed)
    n = inp.iq.size - inp.warm
    cfg = inp.config
    steps: list[tuple[str, Callable[[], list]]] = [
        ("rx_fast", lambda: _timings(lambda: _time_rx_fast(inp, chunk), repeats)),
        ("rx_fast_low_snr", lambda: _timings(lambda: _time_rx_fast(low, chunk), repeats)),
        ("rx_fast_search", lambda: _timings(lambda: _time_search(cfg, 4, seed), 2 if quick else 3)),
        ("rx_aerpaw", lambda: _timings(lambda: _time_rx_aerpaw(inp, chunk), repeats)),
        ("tx", lambda: _timings(lambda: _time_tx(cfg, n, chunk), repeats)),
        ("scipy_baseline", lambda: _timings(lambda: _time_scipy(inp), repeats)),
    ]
    gr_ok = with_gr and gr_available()
    if gr_ok:
        steps.append(("gr_aerpaw", lambda: _time_gr(inp, repeats)))
    load_before = os.getloadavg()[0]
    secs: dict[str, list] = {}
    from rich.progress import Progress

    with Progress(transient=True, disable=not progress) as bar:
        task = bar.add_task("foxhunt bench", total=len(steps))
        for name, fn in steps:
            bar.update(task, description=f"bench {name}")
            secs[name] = fn()
            bar.advance(task)
    out: dict = {}
    for name, runs in secs.items():
        if name == "rx_fast_search":
            out["rx_fast_search_ms_per_period"] = min(r.wall_s for r in runs) * 1e3
            out["rx_fast_search_cpu_ms_per_period"] = min(r.cpu_s for r in runs) * 1e3
            continue
        out[f"{name}_msps"] = n / min(r.wall_s for r in runs) / 1e6
        out[f"{name}_msps_median"] = n / float(np.median([r.wall_s for r in runs])) / 1e6
        out[f"{name}_cpu_msps"] = n / min(r.cpu_s for r in runs) / 1e6
    for key in ("gr_aerpaw_msps", "gr_aerpaw_msps_median", "gr_aerpaw_cpu_msps"):
        out.setdefault(key, None)

    def ratio(a: str, b: str) -> float | None:
        return out[a] / out[b] if out.get(a) and out.get(b) else None

    out.update({
        "rx_fast_over_rx_aerpaw": ratio("rx_fast_msps", "rx_aerpaw_msps"),
        "rx_fast_over_scipy": ratio("rx_fast_msps", "scipy_baseline_msps"),
        "rx_aerpaw_over_scipy": ratio("rx_aerpaw_msps", "scipy_baseline_msps"),
        "rx_fast_over_gr": ratio("rx_fast_msps", "gr_aerpaw_msps"),
        "rx_fast_low_snr_over_gr": ratio("rx_fast_low_snr_msps", "gr_aerpaw_msps"),
        "rx_aerpaw_over_gr": ratio("rx_aerpaw_msps", "gr_aerpaw_msps"),
        "rx_fast_median_over_gr_median": ratio("rx_fast_msps_median", "gr_aerpaw_msps_median"),
        "rx_fast_cpu_over_gr_cpu": ratio("rx_fast_cpu_msps", "gr_aerpaw_cpu_msps"),
        "rx_fast_low_snr_cpu_over_gr_cpu": ratio("rx_fast_low_snr_cpu_msps", "gr_aerpaw_cpu_msps"),
        "rx_aerpaw_cpu_over_gr_cpu": ratio("rx_aerpaw_cpu_msps", "gr_aerpaw_cpu_msps"),
        "rx_fast_realtime_factor": out["rx_fast_msps"] / (cfg.sample_rate_hz / 1e6),
        "input_seconds": n / cfg.sample_rate_hz,
        "input_samples": n,
        "input": "default waveform, +1.5 kHz carrier offset, Es/N0 20 dB (low_snr: -15 dB)",
        "repeats": repeats,
        "seed": seed,
        "chunk_samples": chunk,
        "cpu_count": os.cpu_count(),
        "load_avg_1min_before": load_before,
        "load_avg_1min_after": os.getloadavg()[0],
        "gnuradio": gr_ok,
    })
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt bench", description=(
        "Measure the sounder's throughput (fast receiver, faithful receiver, transmitter) against a "
        "scipy.signal.oaconvolve baseline and, when installed, GNU Radio's AERPAW receiver, on the same input."))
    p.add_argument("--quick", action="store_true", help="1 s of input and 3 repeats (about 15 s)")
    p.add_argument("--seconds", type=float, default=None, help="seconds of 2 MS/s input (default 2, quick 1)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timings per item; the best and the median are reported (default 7, quick 3)")
    p.add_argument("--chunk", type=int, default=1 << 20, help="samples per process() call (default 2^20)")
    p.add_argument("--no-gr", action="store_true", help="skip the GNU Radio flowgraph even if installed")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED,
                   help=f"seed of the input noise (default {DEFAULT_SEED}: a default run is reproducible)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``foxhunt bench [--quick] [--json]``."""
    args = _parser().parse_args(argv)
    # bounded too: inf seconds, or a chunk of 2**70 samples, ended in a traceback
    if not 1 <= args.chunk <= 1 << 26 or (args.repeats is not None and not 1 <= args.repeats <= 1000) or \
            (args.seconds is not None and not 0 < args.seconds <= 3600):
        print("foxhunt bench: error: --chunk must be 1-2**26 samples, --repeats 1-1000 and --seconds in (0, 3600]",
              file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"foxhunt bench: error: --seed {args.seed} must be a non-negative integer", file=sys.stderr)
        return 2
    res = run_benchmarks(quick=args.quick, seconds=args.seconds, repeats=args.repeats, chunk=args.chunk,
                         with_gr=not args.no_gr, progress=sys.stderr.isatty() and not args.json, seed=args.seed)
    if args.json:
        print(json.dumps(res))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"foxhunt sounder throughput ({res['input_seconds']:.1f} s of 2 MS/s input, "
                        f"best of {res['repeats']}, load {res['load_avg_1min_before']:.1f})")
    table.add_column("item")
    table.add_column("best MS/s", justify="right")
    table.add_column("median MS/s", justify="right")
    table.add_column("per CPU-second", justify="right")
    table.add_column("x real time", justify="right")
    for key, label in [("rx_fast", "fast receiver (tracking, Es/N0 20 dB)"),
                       ("rx_fast_low_snr", "fast receiver (tracking, Es/N0 -15 dB)"),
                       ("rx_aerpaw", "faithful receiver"), ("gr_aerpaw", "GNU Radio AERPAW chain"),
                       ("scipy_baseline", "scipy oaconvolve"), ("tx", "transmitter")]:
        if res[f"{key}_msps"] is not None:
            table.add_row(label, f"{res[key + '_msps']:.1f}", f"{res[key + '_msps_median']:.1f}",
                          f"{res[key + '_cpu_msps']:.1f}", f"{res[key + '_msps'] / 2.0:.1f}")
    Console().print(table)
    print(f"fast / faithful {res['rx_fast_over_rx_aerpaw']:.1f}x, fast / scipy {res['rx_fast_over_scipy']:.1f}x"
          + (f", fast / GNU Radio {res['rx_fast_over_gr']:.1f}x "
             f"(per CPU-second {res['rx_fast_cpu_over_gr_cpu']:.1f}x), "
             f"faithful / GNU Radio {res['rx_aerpaw_over_gr']:.1f}x" if res["gnuradio"] else "")
          + f"; acquisition {res['rx_fast_search_ms_per_period']:.1f} ms per 32.76 ms period "
            f"({res['rx_fast_search_cpu_ms_per_period']:.1f} ms of CPU)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
