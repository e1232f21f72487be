"""``foxhunt campaign``: fly every combination of strategies x rovers x profiles x seeds.

Example::

    foxhunt campaign --strategies nyu,unt --rovers spots --profiles twin2023,testbed --seeds 1-2 \\
        --fidelity measurement --workers 2 --out runs/baselines --plot cdf.png

Locally the missions run in this process (``--workers 1``) or on a process pool; with
``--scheduler tcp://HOST:PORT`` on a Dask distributed cluster. The report is a Table-I-style
table (fast and final errors per rover and on average: mean, median, 90th percentile, per
strategy and profile); ``--json`` prints ``{"missions": [records as foxhunt mission --json],
"rovers": [...], "summary": {...}}``; ``--out DIR`` writes ``campaign.json``, ``summary.json``,
``report.txt`` and ``cdf.png``. Every setting, ``--out`` and ``--plot`` included, is checked
before anything flies (exit status 2 and the reason): each output folder must take a file (one is
created and deleted there) and the ``--plot`` format must render here (``.pgf`` needs TeX); a
mission that fails stops the campaign and is named (:class:`~search.campaign.MissionFailed`). If
an output still cannot be written after the campaign, the JSON (``--json``) or the report is
printed first, then the reason (exit status 2): no result is lost.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from .cliargs import nonempty
from .errors import ConfigError, InputError, SearchError
from .output_checks import check_outputs

__all__ = ["build_parser", "main", "report_table"]

MAX_WORKERS = 1024  # processes of the local pool (a larger count overflowed the OS's semaphores)

_MAX_ROVER_COLUMNS = 6


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="foxhunt campaign",
                                description="Run every combination of strategies x rovers x profiles x seeds "
                                            "and report a Table-I-style summary.")
    p.add_argument("--strategies", required=True, help="comma-separated strategy names (or module:Class)")
    p.add_argument("--rovers", default="spots",
                   help="spots | random:N | LAT,LON;LAT,LON;... | FILE (default spots)")
    p.add_argument("--rover-seed", type=int, default=0, help="seed of random:N rover draws (default 0)")
    p.add_argument("--profiles", default="testbed", help="comma-separated channel profiles (default testbed)")
    p.add_argument("--seeds", default="1", help="K (seeds 0..K-1), A-B (inclusive) or A,B,C (default 1: seed 0)")
    p.add_argument("--fidelity", choices=("measurement", "iq"), default="measurement",
                   help="signal chain of every mission (default measurement)")
    p.add_argument("--workers", type=int, default=1, help="local processes (default 1: in this process)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://HOST:PORT): run there")
    p.add_argument("--field", type=nonempty, default=None, help="GeoJSON field (default: the AFAR 2023 field)")
    p.add_argument("--final-deadline", type=float, default=None,
                   help="shorten every mission to this search time in seconds (the fast deadline is min(180, it))")
    p.add_argument("--json", action="store_true", help="print one JSON object (missions + summary)")
    p.add_argument("--out", type=nonempty, default=None, help="folder for campaign.json, summary.json, report.txt, cdf.png")
    p.add_argument("--plot", type=nonempty, default=None, help="save the error CDF plot (PNG) here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.1f}"


def report_table(summary: dict, title: str = "campaign"):
    """The rich Table of a :func:`~search.campaign.summarise` result (Table I of the paper's shape)."""
    from rich.markup import escape
    from rich.table import Table

    labels = [r["label"] for r in summary["rovers"]]
    per_rover = len(labels) <= _MAX_ROVER_COLUMNS
    t = Table(title=title)
    t.add_column("strategy")
    t.add_column("profile")
    t.add_column("n", justify="right")
    for key in ("fast", "final"):
        if per_rover:
            for lab in labels:
                t.add_column(f"{key}\n{escape(lab)}", justify="right")
        for stat in ("mean", "median", "p90"):
            t.add_column(f"{key}\n{stat}", justify="right")
    t.add_column("missing\nfast/final", justify="right")
    t.add_column("viol-\nations", justify="right")
    for g in summary["groups"]:
        # names are the user's text (a profile path may hold brackets): never rich markup
        row = [escape(g["strategy"]), escape(g["profile"]), str(g["missions"])]
        for key in ("fast", "final"):
            if per_rover:
                row += [_fmt(g[key]["per_rover"].get(lab)) for lab in labels]
            row += [_fmt(g[key]["all"][s]) for s in ("mean", "median", "p90")]
        row.append(f"{g['fast']['all']['missing']}/{g['final']['all']['missing']}")
        row.append(str(g["violations"]) if not g["violations"] else f"[red]{g['violations']}[/red]")
        t.add_row(*row)
    return t


def _spec_from_args(args):
    from channel import load_profile

    from .campaign import CampaignSpec, parse_list, parse_rovers, parse_seeds
    from .chain import FIDELITIES
    from .field import Field
    from .registry import load_strategy

    strategies = parse_list(args.strategies, "strategies")
    for s in strategies:
        load_strategy(s)   # refuse an unknown strategy before anything flies
    profiles = parse_list(args.profiles, "profiles")
    for p in profiles:
        try:
            load_profile(p)
        except Exception as exc:  # channel's own errors: name the option
            raise ConfigError(f"--profiles: {p!r}: {exc}") from exc
    if args.fidelity not in FIDELITIES:
        raise ConfigError(f"--fidelity {args.fidelity!r}: choose one of {', '.join(FIDELITIES)}")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise ConfigError(f"--workers {args.workers}: must be in 1-{MAX_WORKERS}")
    if args.rover_seed < 0:
        raise ConfigError(f"--rover-seed {args.rover_seed}: must be >= 0")
    field_ = Field.load(args.field)
    rovers = parse_rovers(args.rovers, field_, args.rover_seed)
    seeds = parse_seeds(args.seeds)
    final = args.final_deadline
    if final is not None and not (0 < final <= 600.0):
        raise ConfigError(f"--final-deadline {final}: must be in (0, 600] s")
    spec = CampaignSpec(strategies=strategies, rovers=rovers, profiles=profiles, seeds=seeds,
                        fidelity=args.fidelity, field_path=args.field,
                        fast_deadline_s=None if final is None else min(180.0, final), final_deadline_s=final)
    return spec, spec.configs()


CAMPAIGN_FILES = ("campaign.json", "summary.json", "report.txt", "cdf.png")


def _check_outputs(args) -> None:
    """Refuse an ``--out`` that cannot be a folder one can write in and a ``--plot`` that cannot
    be written (its folder missing or read-only, or a format matplotlib cannot write here),
    before the campaign flies."""
    check_outputs(args.out, args.plot, CAMPAIGN_FILES)


def _plot(records, path: Path, deadlines, option: str) -> Path:
    from .campaign import plot_error_cdf

    try:
        return plot_error_cdf(records, path, deadlines)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot write the plot ({exc.strerror or exc})") from exc
    except Exception as exc:  # a backend that fails (pgf without TeX, a codec missing): ours, not a traceback
        raise InputError(f"{option} {path}: cannot draw the plot ({type(exc).__name__}: {exc})") from exc


def _refuse(err, exc: SearchError) -> int:
    from rich.markup import escape

    err.print(f"[red]foxhunt campaign: {escape(str(exc))}[/red]", soft_wrap=True, highlight=False)
    return 2


def _write_outputs(args, records, summary, data, title, deadlines, outputs: dict[str, str]) -> None:
    """Write ``--out``'s files and ``--plot``, recording each written path in *outputs*."""
    from rich.console import Console

    if args.out:
        out = Path(args.out)
        text = io.StringIO()
        Console(file=text, width=240, color_system=None).print(report_table(summary, title))
        files = {"campaign": ("campaign.json", json.dumps(data, indent=1) + "\n"),
                 "summary": ("summary.json", json.dumps(summary, indent=2) + "\n"),
                 "report": ("report.txt", text.getvalue())}
        for key, (name, body) in files.items():
            try:
                (out / name).write_text(body, encoding="utf-8")
            except OSError as exc:
                raise InputError(f"--out {out}: cannot write {name} ({exc.strerror or exc})") from exc
            outputs[key] = str(out / name)
        outputs["cdf_plot"] = str(_plot(records, out / "cdf.png", deadlines, "--out"))
    if args.plot:
        outputs["plot"] = str(_plot(records, Path(args.plot), deadlines, "--plot"))


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``foxhunt campaign`` with *argv*; return the exit status (2 on a refused setting).

    An output that cannot be written after the campaign flew exits 2 too, but only after the
    JSON (``--json``) or the report has been printed: the results are never lost.
    """
    args = build_parser().parse_args(argv)
    from rich.console import Console

    err = Console(stderr=True)
    try:
        spec, configs = _spec_from_args(args)
        from .campaign import run_campaign, summarise

        if args.scheduler is not None and not str(args.scheduler).strip():
            raise ConfigError("--scheduler: empty address")
        _check_outputs(args)  # before anything flies: a bad --out or --plot must not waste the campaign
        show = not args.no_progress and err.is_terminal
        if show:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            with Progress(TextColumn("[bold]campaign[/bold]"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("missions"), TimeElapsedColumn(), console=err, transient=True) as bar:
                task = bar.add_task("campaign", total=len(configs))
                records = run_campaign(configs, workers=args.workers, scheduler=args.scheduler,
                                       progress=lambda done, total: bar.update(task, completed=done))
        else:
            records = run_campaign(configs, workers=args.workers, scheduler=args.scheduler)
        summary = summarise(records, spec.rovers)
    except SearchError as exc:
        return _refuse(err, exc)
    data = {"missions": records, "rovers": summary["rovers"], "summary": summary}
    title = (f"campaign: {len(records)} missions | {spec.fidelity} fidelity | seeds "
             f"{','.join(str(s) for s in spec.seeds)} | errors in metres")
    outputs: dict[str, str] = {}
    failure: SearchError | None = None
    try:
        _write_outputs(args, records, summary, data, title, (spec.fast_deadline_s, spec.final_deadline_s), outputs)
    except SearchError as exc:
        failure = exc   # the results go to stdout first: a failed write must not lose them
    if args.json:
        if outputs:
            data["outputs"] = outputs
        print(json.dumps(data), flush=True)
    else:
        out_console = Console()
        if not out_console.is_terminal:
            out_console = Console(width=200)
        out_console.print(report_table(summary, title))
        for name, path in outputs.items():
            print(f"{name}: {path}")
        sys.stdout.flush()
    if failure is not None:
        return _refuse(err, failure)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
