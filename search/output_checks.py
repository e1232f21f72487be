"""Checks of a command's output paths, made before the work (a mission, a campaign) starts.

Results had been computed for minutes and then lost to an ``--out`` that could not be written
or a ``--plot`` in a format matplotlib cannot write here.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .errors import ConfigError, InputError

__all__ = ["check_outputs", "check_writable", "check_plot_format"]


def check_writable(folder: Path, option: str, target: Path) -> None:
    """InputError unless a file can be created (and is then deleted) in *folder*, and *target*,
    when it exists already, may be overwritten."""
    try:
        fd, name = tempfile.mkstemp(prefix=".foxhunt-check-", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise InputError(f"{option} {target}: cannot write in folder {folder} ({exc.strerror or exc})") from exc
    if target.is_file() and not os.access(target, os.W_OK):
        raise InputError(f"{option} {target}: the file exists and cannot be overwritten")


def check_plot_format(plot: Path) -> None:
    """ConfigError unless matplotlib can save a small figure in *plot*'s format here (``.pgf``
    runs TeX, which may not be installed)."""
    from matplotlib.figure import Figure

    kinds = Figure().canvas.get_supported_filetypes()
    kind = plot.suffix.lstrip(".").lower()
    if kind not in kinds:
        raise ConfigError(f"--plot {plot}: the file name must end in one of "
                          f"{', '.join('.' + k for k in sorted(kinds))}")
    fig = Figure(figsize=(1.0, 1.0))
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="x")
    ax.set_xlabel("error (m)")
    ax.legend()
    try:
        fig.savefig(io.BytesIO(), format=kind)
    except Exception as exc:   # e.g. pgf without TeX: RuntimeError('xelatex' not found)
        raise ConfigError(f"--plot {plot}: matplotlib cannot write .{kind} files here ({type(exc).__name__}: "
                          f"{exc}); choose another format such as .png, .pdf or .svg") from exc


def check_outputs(out: str | Path | None, plot: str | Path | None, out_files: Sequence[str]) -> None:
    """Refuse an *out* folder that cannot be created or written in (or where one of *out_files*
    is a folder or a read-only file), and a *plot* file that cannot be written."""
    if out:
        out = Path(out)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out {out}: cannot create the folder ({exc.strerror or exc})") from exc
        for name in out_files:
            if (out / name).is_dir():
                raise InputError(f"--out {out}: {name} is a folder there; it must be a file")
        check_writable(out, "--out", out)
        for name in out_files:
            if (out / name).is_file() and not os.access(out / name, os.W_OK):
                raise InputError(f"--out {out}: {name} exists there and cannot be overwritten")
    if plot:
        plot = Path(plot)
        if not plot.parent.is_dir():
            raise InputError(f"--plot {plot}: folder {plot.parent} does not exist")
        if plot.is_dir():
            raise InputError(f"--plot {plot}: is a folder")
        check_writable(plot.parent, "--plot", plot)
        check_plot_format(plot)
