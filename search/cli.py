"""The ``foxhunt`` command: one entry point, a subcommand per job.

Each subcommand lives in its own module as ``main(argv=None) -> int``; this module only
dispatches, so ``foxhunt SUB ...`` and ``python -m PACKAGE SUB ...`` run the same code and
importing the CLI stays cheap (a subcommand's module is imported only when it runs).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["SUBCOMMANDS", "main"]

# name -> ("module:function", one-line help). Modules are imported lazily.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "mission": ("search.mission_cli:main", "fly one search mission in the digital twin (the main job)"),
    "campaign": ("search.campaign_cli:main", "run every combination of strategies x rovers x profiles x seeds"),
    "replay": ("search.replay_cli:main", "run an estimator causally over a recorded real flight"),
    "run": ("search.run_cli:main", "run a scenario TOML as supervised separate processes"),
    "tx": ("search.radio_cli:tx_main", "sounder transmitter: write a waveform file or feed a device"),
    "rx": ("search.radio_cli:rx_main", "sounder receiver: measure power/quality from a file or a device"),
    "channel": ("channel.cli:main", "channel emulator: profiles, emulator process, replay, fit, validate"),
    "bench": ("sounder.benchmark:main", "measure sounder throughput against baselines"),
}


def _resolve(target: str):
    module_name, func_name = target.split(":")
    return getattr(importlib.import_module(module_name), func_name)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="foxhunt",
        description="foxhunt: find a radio transmitter from a drone, in a realistic digital twin.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``foxhunt`` with *argv* (default ``sys.argv[1:]``); return the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    if argv[0] == "--version":
        from importlib.metadata import version

        print(version("foxhunt"))
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        parser.error(f"unknown command {name!r} (choose from {', '.join(SUBCOMMANDS)})")
    result = _resolve(SUBCOMMANDS[name][0])(rest)
    return int(result or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
