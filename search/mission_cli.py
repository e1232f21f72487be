"""``foxhunt mission``: fly one AFAR search in the digital twin and report both estimates.

Plain ``foxhunt mission`` flies the default: the AFAR 2023 field, the rover at spot 2, strategy
``foxhunt`` if registered (else the ``aerpaw`` baseline), the ``testbed`` channel profile, IQ
fidelity, seed 0. Every setting is checked before the mission starts (exit status 2 with the
reason); the summary shows both estimates and their errors; ``--json`` prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from sounder.pipes import quiet_on_closed_stdout

from .cliargs import nonempty
from .errors import ConfigError, InputError, SearchError
from .output_checks import check_outputs

__all__ = ["main", "build_parser", "parse_options"]

MAX_SEARCH_S = 86400.0  # the longest --max-seconds: a day of search


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="foxhunt mission",
        description="Fly one 'Find a Rover' search mission in the digital twin (virtual time, deterministic).",
    )
    p.add_argument("--strategy", type=nonempty, default=None,
                   help="registered strategy name or module:Class (default: foxhunt if registered, else aerpaw)")
    p.add_argument("--rover", default="spot2", help="spot1|spot2|spot3 or LAT,LON inside the rover area (default spot2)")
    p.add_argument("--profile", default="testbed", help="channel profile name (free, twin2023, testbed) or TOML path")
    p.add_argument("--seed", type=int, default=0, help="seed for the channel and the strategy (default 0)")
    p.add_argument("--fidelity", choices=("iq", "measurement"), default="iq",
                   help="iq: the real TX->channel->RX sample chain; measurement: the channel's fast model")
    p.add_argument("--receiver", choices=("fast", "aerpaw"), default="fast", help="IQ fidelity's receiver")
    p.add_argument("--front-end", choices=("adc", "float", "none"), default="adc",
                   help="IQ fidelity's UAV radio front end: vusrp's with the 12-bit ADC (default), without it, or none")
    p.add_argument("--processes", action="store_true",
                   help="run the IQ chain's TX, channel emulator and RX as separate processes over ZeroMQ")
    p.add_argument("--transport", choices=("ipc", "tcp"), default="ipc",
                   help="--processes: the nodes' sockets (default ipc; tcp binds loopback ports)")
    p.add_argument("--max-seconds", type=float, default=None, metavar="S",
                   help="end the search at S s instead of 600 (the fast deadline moves to min(180, S))")
    p.add_argument("--realtime", action="store_true", help="pace at the wall clock instead of lockstep")
    p.add_argument("--field", type=nonempty, default=None, help="GeoJSON field file (default: the AFAR 2023 field)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="strategy option (repeatable), e.g. --option alt_m=40")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the summary")
    p.add_argument("--plot", type=nonempty, default=None, metavar="FILE.png", help="save the map + error plot")
    p.add_argument("--out", type=nonempty, default=None, metavar="DIR",
                   help="write mission.json, flight.csv (+ flight.json sidecar), mission.png, error.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--list-strategies", action="store_true", help="list the registered strategies and exit")
    return p


def _deadlines(max_seconds: float | None) -> dict:
    """The deadlines for ``--max-seconds`` (a shortened search, for quick looks and tests)."""
    if max_seconds is None:
        return {}
    # a search beyond a day is a typo (2**70 s ran for ever); the challenge's is 600 s
    if not (0 < max_seconds <= MAX_SEARCH_S):
        raise ConfigError(f"--max-seconds={max_seconds}: must be in (0, {MAX_SEARCH_S:g}] s")
    from .strategy import FAST_DEADLINE_S

    return {"fast_deadline_s": min(FAST_DEADLINE_S, max_seconds), "final_deadline_s": float(max_seconds)}


def parse_options(items: Sequence[str]) -> dict[str, str]:
    """``["k=v", ...]`` -> ``{"k": "v"}`` (raises ConfigError on a malformed item)."""
    from .errors import ConfigError

    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--option {item!r}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def _summary(console, data: dict) -> None:
    from rich.table import Table

    table = Table(title=f"mission: {data['strategy']} | profile {data['profile']} | seed {data['seed']} | "
                        f"{data['fidelity']} | rover {data['rover']['spot']}", show_lines=False)
    for col in ("", "time (s)", "lat", "lon", "radius90 (m)", "error (m)"):
        table.add_column(col, justify="right")
    for key in ("fast", "final"):
        e = data[key]
        if e["missing"]:
            table.add_row(key, "-", "-", "-", "-", "[red]missing[/red]")
        else:
            table.add_row(key, f"{e['t_s']:.1f}", f"{e['lat']:.6f}", f"{e['lon']:.6f}", f"{e['radius90_m']:.1f}",
                          f"{e['error_m']:.1f}")
    console.print(table)
    flag = "[red]FLAGGED[/red] " if data["flagged"] else ""
    t = data["timing_s"]
    console.print(f"{flag}violations {data['violations']} | measurements {data['measurements']} "
                  f"(locked {100 * data['locked_fraction']:.0f}%) | path {data['path_m']:.0f} m | "
                  f"wall {t['total']:.2f} s ({t['realtime_factor']:.1f}x real time)")
    if data["measurements"] < 0.9 * data["periods"]:
        console.print(f"[yellow]the receiver reported only {data['measurements']} measurements in "
                      f"{data['periods']} sounder periods[/yellow]")
    if data["strategy_error"]:
        console.print(f"[yellow]strategy stopped early: {data['strategy_error']}[/yellow]")


#: what ``--out`` holds (``write_outputs``; with ``--processes`` also ``logs/``)
MISSION_FILES = ("mission.json", "flight.csv", "flight.json", "mission.png", "error.png")


@quiet_on_closed_stdout
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``foxhunt mission`` with *argv*; return the exit status (2 on a refused setting)."""
    args = build_parser().parse_args(argv)
    from rich.console import Console

    err = Console(stderr=True)
    try:
        from .registry import default_strategy, list_strategies, load_strategy

        if args.list_strategies:
            for name, target in list_strategies().items():
                print(f"{name}\t{target}")
            return 0
        from .mission import MissionConfig, run_mission

        strategy = args.strategy or default_strategy()
        load_strategy(strategy)   # refuse an unknown strategy before anything starts
        config = MissionConfig(strategy=strategy, rover=args.rover, profile=args.profile, seed=args.seed,
                               fidelity=args.fidelity, realtime=args.realtime, field_path=args.field,
                               options=parse_options(args.option), receiver_mode=args.receiver,
                               front_end=args.front_end, processes=args.processes, transport=args.transport,
                               log_dir=(str(Path(args.out) / "logs") if args.out and args.processes else None),
                               **_deadlines(args.max_seconds))
        config.validate()
        # before the flight: a mission's results had been lost to an --out or --plot that could
        # not be written, found only after it
        check_outputs(args.out, args.plot, MISSION_FILES)
        show_progress = not args.no_progress and err.is_terminal
        if show_progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            with Progress(TextColumn("[bold]mission[/bold]"), BarColumn(),
                          TextColumn("{task.completed:5.0f} / {task.total:.0f} s search time"),
                          TimeElapsedColumn(), console=err, transient=True) as bar:
                task = bar.add_task("mission", total=config.final_deadline_s)
                result = run_mission(config, progress=lambda t, total: bar.update(task, completed=t))
        else:
            result = run_mission(config)
        from .outputs import mission_json, write_outputs

        data = mission_json(result)
        if args.out:
            try:
                data["outputs"] = {k: str(v) for k, v in write_outputs(args.out, result).items()}
            except OSError as exc:
                raise InputError(f"--out {args.out}: cannot write ({exc.strerror or exc})") from exc
        if args.plot:
            from .plots import plot_mission

            try:
                data.setdefault("outputs", {})["plot"] = str(plot_mission(result, args.plot))
            except (OSError, ValueError) as exc:  # ValueError: a format matplotlib does not write
                raise InputError(f"--plot {args.plot}: cannot write the plot ({exc})") from exc
    except SearchError as exc:
        from rich.markup import escape

        # the message quotes the user's text (paths, names), which may hold brackets: not markup
        err.print(f"[red]foxhunt mission: {escape(str(exc))}[/red]", soft_wrap=True, highlight=False)
        return 2
    if args.json:
        print(json.dumps(data))
    else:
        _summary(Console(), data)
        for name, path in data.get("outputs", {}).items():
            print(f"{name}: {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
