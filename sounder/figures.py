"""The sounder's figures: how both receivers read power and quality, and what they correlate.

``python -m sounder.figures --out docs/figures [--periods 12] [--seed 1] [--json]`` writes

* ``sounder-levels.png``: median ``power_db`` and ``quality_db`` of both receiver modes against the
  attenuation of the default waveform (AWGN at a fixed noise level, seeded), with the ideal
  ``37.8 - A`` line, and the fast receiver's ``snr_db``: the quality saturates near 72.2 dB while
  locked and falls to its noise floor (~36-50 dB) when not, as in the real flights;
* ``sounder-cir.png``: the correlation profile (``return_cir=True``) of one period, clean and
  through a two-path channel, for both modes;

and prints the medians (``--json``: as one strict JSON object, an unknown value as ``null``). It needs
matplotlib (the ``plots`` extra).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .config import SounderConfig
from .jsonsafe import finite_or_none
from .rx import Receiver
from .tx import Transmitter

__all__ = ["level_sweep", "main"]

NOISE_DB = -40.0   # per-sample complex noise power (dB full scale) of the sweep
MODES = ("fast", "aerpaw")


def level_sweep(attenuations_db: Sequence[float], periods: int, rng: np.random.Generator,
                config: SounderConfig = SounderConfig()) -> dict:
    """Median readings of both modes per attenuation (the first two periods are settling, skipped)."""
    n = config.period_samples * (periods + 2)
    clean = Transmitter(config).generate(n)
    sigma = np.sqrt(10 ** (NOISE_DB / 10) / 2)
    out: dict = {"attenuation_db": [float(a) for a in attenuations_db], "noise_db": NOISE_DB}
    for mode in MODES:
        out[mode] = {"power_db": [], "quality_db": [], "snr_db": [], "locked_fraction": []}
    for att in attenuations_db:
        noise = sigma * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
        y = (clean * 10 ** (-att / 20) + noise).astype(np.complex64)
        for mode in MODES:
            ms = Receiver(config, mode=mode).process(y)[2:]
            rec = out[mode]
            if not ms:   # nothing measured after the settling periods (a too-short sweep): say so
                for key in rec:
                    rec[key].append(float("nan"))
                continue
            rec["power_db"].append(float(np.median([m.power_db for m in ms])))
            rec["quality_db"].append(float(np.median([m.quality_db for m in ms])))
            rec["snr_db"].append(float(np.median([m.snr_db for m in ms])))
            rec["locked_fraction"].append(float(np.mean([m.locked for m in ms])))
    return out


def _cir(mode: str, x: np.ndarray, config: SounderConfig) -> np.ndarray:
    ms = Receiver(config, mode=mode, return_cir=True).process(x)
    return np.abs(ms[-1].cir)


def _plot(levels: dict, out_dir: Path, config: SounderConfig) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    att = np.asarray(levels["attenuation_db"])
    fig, (ax_p, ax_q) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax_p.plot(att, 37.786 - att, "k:", label="ideal 37.8 - A")
    for mode, style in zip(MODES, ("o-", "s--")):
        ax_p.plot(att, levels[mode]["power_db"], style, label=f"{mode}: power_db", ms=4)
        ax_q.plot(att, levels[mode]["quality_db"], style, label=f"{mode}: quality_db", ms=4)
    ax_p.plot(att, levels["fast"]["snr_db"], "^-", label="fast: snr_db (Ec/N0)", ms=4)
    ax_q.axhline(72.2, color="grey", lw=0.8, ls=":")
    ax_q.text(att[0], 73, "locked: saturates at 72.2 dB", fontsize=8)
    for ax, title in ((ax_p, "power and SNR"), (ax_q, "quality")):
        ax.set_xlabel(f"attenuation A (dB), noise {levels['noise_db']:.0f} dBFS per sample")
        ax.set_ylabel("dB")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths = [out_dir / "sounder-levels.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    n = config.period_samples
    clean = Transmitter(config).generate(n * 4)
    # two paths: the direct ray and a ground echo 3 chips later, 6 dB down
    echo = np.roll(clean, 3 * config.sps) * 10 ** (-6 / 20)
    two_path = (clean + echo).astype(np.complex64)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    for ax, mode in zip(axes, MODES):
        for x, label in ((clean, "clean"), (two_path, "two paths (+3 chips, -6 dB)")):
            c = _cir(mode, x, config)
            ax.plot(np.arange(12), 20 * np.log10(np.maximum(c[:12], 1e-9)), "o-", label=label, ms=4)
        ax.set_title(f"correlation profile, mode={mode}")
        ax.set_xlabel("lag (chips; the peak at index 2)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("|c| (dB)")
    fig.tight_layout()
    paths.append(out_dir / "sounder-cir.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    """Write the figures; return the exit status."""
    p = argparse.ArgumentParser(prog="python -m sounder.figures", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("."), help="folder for the PNG files (default .)")
    p.add_argument("--periods", type=int, default=12, help="periods measured per level (default 12)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the medians as JSON")
    args = p.parse_args(argv)
    if not 1 <= args.periods <= 10_000:
        p.error("--periods must be within [1, 10000]")
    if args.seed < 0:
        p.error("--seed must be >= 0 (a numpy seed)")
    if args.out.exists() and not args.out.is_dir():
        p.error(f"--out {args.out}: is a file, not a folder")
    attenuations = np.arange(0.0, 91.0, 5.0)
    levels = level_sweep(attenuations, args.periods, np.random.default_rng(args.seed))
    args.out.mkdir(parents=True, exist_ok=True)
    paths = _plot(levels, args.out, SounderConfig())
    if args.json:
        print(json.dumps(finite_or_none({**levels, "figures": [str(q) for q in paths]}), allow_nan=False))
    else:
        for i, a in enumerate(levels["attenuation_db"]):
            print(f"A={a:5.1f} dB  " + "  ".join(
                f"{m}: P={levels[m]['power_db'][i]:7.2f} Q={levels[m]['quality_db'][i]:6.2f}" for m in MODES))
        print("wrote", ", ".join(str(q) for q in paths))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
