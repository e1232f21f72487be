"""``foxhunt channel``: profiles, show, replay, fit, validate (and ``serve``, the emulator process).

``foxhunt channel serve ...`` and ``foxhunt channel --profile P ...`` (options first) run the
emulator process, ``channel.emulator:main``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import sys
import tempfile
from pathlib import Path

import numpy as np
from sounder.pipes import stdout_gone

from .cliargs import nonempty_path
from .errors import ChannelError, ConfigError, InputError

__all__ = ["main", "build_parser"]

SUBCOMMANDS = ("profiles", "show", "replay", "fit", "validate")
FIT_DEFAULTS = {"seed": 0, "iterations": 3, "name": "testbed"}  # the parser's, and what the recorded command leaves out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``foxhunt channel``."""
    ap = argparse.ArgumentParser(prog="foxhunt channel", description=(
        "3.4 GHz air-to-ground channel: list and show profiles, replay a recorded flight, fit a profile to "
        "real flights, validate a profile against them. `foxhunt channel serve ...` (or options first, "
        "e.g. `foxhunt channel --profile testbed ...`) runs the emulator process."))
    sub = ap.add_subparsers(dest="command", metavar="{profiles,show,replay,fit,validate,serve}")
    p = sub.add_parser("profiles", help="list the shipped profiles")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p = sub.add_parser("show", help="print a profile (a shipped name or a TOML path)")
    p.add_argument("profile", help="a shipped name, or a file: a path ending in .toml or holding a /, or an "
                                   "existing file in the working folder (refused as ambiguous when it is also "
                                   "a shipped name: write ./NAME)")
    p.add_argument("--json", action="store_true", help="print as JSON instead of TOML")
    p = sub.add_parser("replay", help="simulate measurements along a recorded trajectory")
    p.add_argument("--flight", required=True, type=nonempty_path,
                   help="flight CSV (rover position from its .json sidecar); only the trajectory is read: "
                        "power_db/quality_db, if present, are ignored")
    p.add_argument("--profile", required=True, help="profile name or TOML path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, type=nonempty_path, help="output CSV: t_s,power_db,quality_db")
    p.add_argument("--rover", nargs=2, type=float, metavar=("LAT", "LON"), help="rover position (instead of the sidecar)")
    p = sub.add_parser("fit", help="fit a profile to real flights")
    p.add_argument("--flights", required=True, nargs="+", type=nonempty_path,
                   help="flight CSVs with power_db/quality_db (each file once)")
    p.add_argument("--out", required=True, type=nonempty_path,
                   help="profile file to write; must end in .toml (a name without it would read back as a "
                        "shipped profile)")
    p.add_argument("--seed", type=int, default=FIT_DEFAULTS["seed"], help="0 .. 2**63 - 1 (default 0)")
    p.add_argument("--iterations", type=int, default=FIT_DEFAULTS["iterations"],
                   help="censoring-correction iterations")
    p.add_argument("--name", default=FIT_DEFAULTS["name"], help="the profile's [profile] name")
    p.add_argument("--json", action="store_true", help="print the fitted profile as JSON")
    p = sub.add_parser("validate", help="real against simulated on recorded flights")
    p.add_argument("--flights", required=True, nargs="+", type=nonempty_path)
    p.add_argument("--profile", default="testbed", help="profile name or TOML path")
    p.add_argument("--loo", "--leave-one-out", dest="leave_one_out", action="store_true",
                   help="for each flight: fit on the others, validate on it, with a free-space baseline "
                        "fitted the same way (ignores --profile)")
    p.add_argument("--iterations", type=int, default=3, help="censoring-correction iterations of the --loo fits")
    p.add_argument("--seed", type=int, default=0, help="0 or more (with --loo at most 2**63 - 1: the fits record it)")
    p.add_argument("--n-seeds", type=int, default=3,
                   help="replays per flight (default 3); pooled figures are Monte Carlo estimates: on the "
                        "testbed leave-one-out the elevation RMSE's sd is 0.76 dB from 3, 0.31 dB from 20")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--plot", type=nonempty_path, metavar="DIR", help="write comparison plots (PNG) here")
    # `serve` is dispatched by main() before parsing; listed so a wrong command's choices name it
    sub.add_parser("serve", help="run the emulator process (`foxhunt channel serve --help`)", add_help=False)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input or configuration)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and (argv[0] == "serve" or (argv[0].startswith("-") and argv[0] not in ("-h", "--help"))):
        from . import (
            emulator,  # the emulator process is another module's; imported only when asked for
        )

        return emulator.main(argv[1:] if argv[0] == "serve" else argv)
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    try:
        _check_counts(args)
        rc = {"profiles": _profiles, "show": _show, "replay": _replay, "fit": _fit,
              "validate": _validate}[args.command](args)
        sys.stdout.flush()  # inside the try: a reader gone before the final flush is handled here
        return rc
    except BrokenPipeError:
        # the reader of stdout went away (``show testbed | head -1``): it took what it wanted
        stdout_gone()
        return 0
    except ChannelError as exc:
        print(f"foxhunt channel {args.command}: error: {exc}", file=sys.stderr)
        return 2


def _check_counts(args: argparse.Namespace) -> None:
    """Refuse a negative ``--seed`` or ``--iterations``, or ``--n-seeds`` below 1, before any flight is read or fitted;
    and for ``fit`` and ``validate --loo``, a ``--seed`` beyond 2**63 - 1 (the fits record it in ``[fit] seed``).

    numpy would raise a bare ``ValueError`` (a traceback) at the first replay, minutes into a fit.
    """
    for attr, option, lo in (("seed", "--seed", 0), ("n_seeds", "--n-seeds", 1), ("iterations", "--iterations", 0)):
        value = getattr(args, attr, None)
        if value is not None and value < lo:
            raise ConfigError(f"{option} = {value}: must be an integer >= {lo}")
    # replays per flight and censoring iterations cost minutes each: 2**70 was a MemoryError after 33 s
    for attr, option, hi in (("n_seeds", "--n-seeds", 1000), ("iterations", "--iterations", 1000)):
        value = getattr(args, attr, None)
        if value is not None and value > hi:
            raise ConfigError(f"{option} = {value}: must be at most {hi}")
    if args.command == "fit" or (args.command == "validate" and args.leave_one_out):
        from .fit import check_fit_seed

        check_fit_seed(args.seed, "--seed")
    elif getattr(args, "seed", None) is not None and args.seed > 2**63 - 1:
        # the bound `fit`, `serve` and a mission with --processes have (4.6e21 had been accepted here)
        raise ConfigError(f"--seed = {args.seed}: must be at most 2**63 - 1")


def _jsonable(o):
    """``o`` as plain JSON data: NaN and inf become None (``null``), numpy values Python ones."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def _json_text(o) -> str:
    """Strict JSON (``NaN`` is no JSON token: a metric without data is written ``null``)."""
    return json.dumps(_jsonable(o), indent=2, allow_nan=False)


def _check_output_file(path: Path, option: str) -> None:
    """Refuse an output file that cannot be written, before the work that produces it.

    Raises
    ------
    InputError
        ``path`` is a folder, its folder does not exist, or a file cannot be created there (tried
        with a probe file, removed again) or ``path`` itself is read-only.
    """
    if path.is_dir():
        raise InputError(f"{path}: cannot write {option}: it is a folder")
    folder = path.parent
    if not folder.is_dir():
        raise InputError(f"{path}: cannot write {option}: folder {folder} does not exist")
    _probe(folder, f"{path}: cannot write {option}")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"{path}: cannot write {option}: the file is read-only")


def _check_plot_folder(folder: Path) -> None:
    """Create the ``--plot`` folder and check a file can be written in it, before any replay.

    Raises
    ------
    InputError
        The folder cannot be created or written to.
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create plot folder: {exc.strerror or exc}") from exc
    _probe(folder, f"{folder}: cannot write plots (--plot)")


def _probe(folder: Path, what: str) -> None:
    """Create and remove a file in ``folder`` (permissions alone miss read-only mounts, /proc...)."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".foxhunt-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        raise InputError(f"{what}: {exc.strerror or exc}") from exc


def _profiles(args) -> int:
    from .profile import list_profiles, load_profile

    rows = [(name, load_profile(name).description) for name in list_profiles()]
    if args.json:
        print(_json_text([{"name": n, "description": d} for n, d in rows]))
    else:
        width = max(len(n) for n, _ in rows)
        for n, d in rows:
            print(f"{n:<{width}}  {d}")
    return 0


def _show(args) -> int:
    from .profile import load_profile, profile_to_toml

    prof = load_profile(args.profile)
    if args.json:
        print(_json_text(prof.to_dict()))
    else:
        sys.stdout.write(profile_to_toml(prof))
    return 0


def _replay(args) -> int:
    from .flights import read_flight, write_measurements
    from .replay import replay_flight

    _check_output_file(args.out, "--out")
    # the trajectory only: the flight's own measurements are not used, so not checked either
    flight = read_flight(args.flight, rover=tuple(args.rover) if args.rover else None, trajectory_only=True)
    sim = replay_flight(flight, args.profile, args.seed)
    write_measurements(args.out, flight.t_s, sim["power_db"], sim["quality_db"])
    print(f"wrote {len(flight)} rows to {args.out}", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _progress(args, label: str, unit: str):
    """``(log, tick)`` for long work: ``log(msg)`` prints a timestamped line on stderr,
    ``tick(done, total)`` moves a progress bar, drawn (on stderr) only when stderr is a terminal
    and ``--json`` is not given (``tick`` is then a no-op), as ``foxhunt mission``/``campaign`` do."""
    from rich.console import Console

    err = Console(stderr=True)

    def log(msg: str) -> None:
        err.log(msg, markup=False)  # the text quotes file names, which may hold brackets

    if not err.is_terminal or getattr(args, "json", False):
        yield log, (lambda done, total: None)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn(f"[bold]{label}[/bold]"), BarColumn(), MofNCompleteColumn(), TextColumn(unit),
                  TimeElapsedColumn(), console=err, transient=True) as bar:
        task = bar.add_task(label, total=None)
        yield log, (lambda done, total: bar.update(task, completed=done, total=total))


def _fit_command(args) -> str:
    """The command that was run, as a shell line (each word quoted where it must be)."""
    words = ["foxhunt", "channel", "fit", "--flights", *(str(p) for p in args.flights), "--out", str(args.out)]
    for key in ("seed", "iterations", "name"):
        value = getattr(args, key)
        if value != FIT_DEFAULTS[key]:
            words += [f"--{key}", str(value)]
    if args.json:
        words.append("--json")
    return shlex.join(words)


def _fit(args) -> int:
    from .fit import check_fit_flights, fit_profile, fit_steps
    from .flights import read_flight
    from .profile import profile_to_toml

    # the fit takes minutes: an --out that cannot be written is refused first
    _check_output_file(args.out, "--out")
    if args.out.suffix != ".toml":
        # `--out myfit` wrote ./myfit, which `show myfit` took for a shipped name
        raise ConfigError(f"--out {args.out}: the profile file's name must end in .toml "
                          f"(e.g. --out {args.out}.toml)")
    flights = [read_flight(p) for p in args.flights]
    check_fit_flights(flights)  # the same file twice, too few lost rows...: before any work
    with _progress(args, "fit", "steps") as (log, tick):
        tick(0, fit_steps(args.iterations))
        prof = fit_profile(flights, seed=args.seed, iterations=args.iterations, name=args.name,
                           progress=log, tick=tick)
    cmd = _fit_command(args)
    prof = prof.replace(source=cmd)
    header = ("Fitted by `foxhunt channel fit` (channel/fit.py) to real flights; do not edit by hand.\n"
              f"Command: {cmd}")
    try:
        args.out.write_text(profile_to_toml(prof, header=header), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{args.out}: cannot write: {exc.strerror or exc}") from exc
    if args.json:
        print(_json_text(prof.to_dict()))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _fmt(v, spec=".2f"):
    return "nan" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def _validate(args) -> int:
    from .flights import read_flight
    from .loo import summarize
    from .validate import validate_flights

    if args.plot:
        _check_plot_folder(args.plot)  # before the replays, not after them
    flights = [read_flight(p) for p in args.flights]
    if args.leave_one_out:
        from .loo import leave_one_out

        with _progress(args, "leave-one-out", "steps (fits and replays)") as (log, tick):
            result = leave_one_out(flights, seed=args.seed, n_seeds=args.n_seeds, iterations=args.iterations,
                                   progress=log, tick=tick)
    else:
        with _progress(args, "validate", "flights replayed") as (log, tick):
            done = 0
            tick(0, len(flights))

            def replayed(name: str) -> None:
                nonlocal done
                done += 1
                log(f"replayed {name}")
                tick(done, len(flights))

            result = validate_flights(flights, args.profile, seed=args.seed, n_seeds=args.n_seeds,
                                      progress=replayed)
        result["mode"] = "profile"
        result["summary"] = summarize(result["flights"])
    if args.plot:
        _plots(result, args.plot)
    if args.json:
        print(_json_text(result))
    else:
        _print_table(result)
    return 0


def _print_rows(result: dict, title: str) -> None:
    head = (f"{'flight':<26} {'rows':>6} {'RMSE el':>8} {'RMSE d':>7} {'el lock':>7} {'d lock':>6} "
            f"{'lost real':>9} {'lost sim':>8} {'fluct real':>10} {'fluct sim':>9} {'q KS':>5}")
    print(title)
    print(head)
    print("-" * len(head))
    rows = list(result["flights"].items()) + [("(pooled)", result["overall"])]
    for name, m in rows:
        print(f"{name:<26} {m['rows']:>6} {_fmt(m['rmse_elevation_db']):>8} {_fmt(m['rmse_distance_db']):>7} "
              f"{_fmt(m['rmse_elevation_locked_db']):>7} {_fmt(m['rmse_distance_locked_db']):>6} "
              f"{_fmt(100 * m['lost_fraction_real'], '.1f'):>8}% {_fmt(100 * m['lost_fraction_sim'], '.1f'):>7}% "
              f"{_fmt(m['fluctuation_1s_real_db']):>10} {_fmt(m['fluctuation_1s_sim_db']):>9} {_fmt(m['quality_ks']):>5}")
    summ = result["summary"]
    print(f"mean over flights: RMSE el {summ['mean_rmse_elevation_db']:.2f} dB, RMSE d "
          f"{summ['mean_rmse_distance_db']:.2f} dB (locked rows: el {summ['mean_rmse_elevation_locked_db']:.2f}, "
          f"d {summ['mean_rmse_distance_locked_db']:.2f}), |lost error| {summ['mean_abs_lost_fraction_error_pts']:.1f} pts, "
          f"|fluct error| {summ['mean_abs_fluctuation_1s_error_db']:.2f} dB, quality KS {summ['mean_quality_ks']:.2f}")


def _print_table(result: dict) -> None:
    if result.get("mode") == "leave-one-out":
        _print_rows(result, "leave-one-out: each flight replayed with the profile fitted on the others")
        print()
        _print_rows(result["free_space"], "free-space baseline, fitted the same way")
    else:
        _print_rows(result, f"profile replays ({result.get('mode', 'profile')})")


def _plot_file(folder: Path, name: str) -> Path:
    """The PNG of flight ``name`` (``a/flight`` where stems repeat: ``a__flight.png``, no sub-folder)."""
    return folder / (name.replace("/", "__").replace("\\", "__") + ".png")


def _plots(result: dict, folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _check_plot_folder(folder)
    for name, m in result["flights"].items():
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        for ax, key, label in ((axes[0], "elevation_table", "elevation (deg)"),
                               (axes[1], "distance_table", "3-D distance (m)")):
            rows = m[key]
            x = [r["bin_lo"] for r in rows]
            ax.plot(x, [r["real_db"] for r in rows], "o-", label="real")
            ax.plot(x, [r["sim_db"] for r in rows], "s--", label="simulated")
            ax.set_xlabel(f"{label}, bin start")
            ax.set_ylabel("median power_db")
            ax.grid(True, alpha=0.3)
            ax.legend()
        fig.suptitle(f"{name}: RMSE el {m['rmse_elevation_db']:.1f} dB, d {m['rmse_distance_db']:.1f} dB; "
                     f"lost {100 * m['lost_fraction_real']:.1f}% real / {100 * m['lost_fraction_sim']:.1f}% sim")
        fig.tight_layout()
        out = _plot_file(folder, name)
        try:
            fig.savefig(out, dpi=90)
        except OSError as exc:
            raise InputError(f"{out}: cannot write plot: {exc.strerror or exc}") from exc
        finally:
            plt.close(fig)
