"""``foxhunt replay``: run an estimator causally over a recorded real flight.

Reads the shared flight CSV (with its JSON sidecar), an MPACT-Lab AFAR ``.mat`` file, or an
AERPAW power log (``*_power_log.txt`` with its ``_quality_log.txt`` and ``_vehicle_log.txt``
siblings; the vehicle log may be a CSV or the rover search script's own text log). At each
deadline (180 s and 600 s by default, after the file's first row, or after the take-off when
the sidecar gives ``takeoff_t_s``) the estimator has seen only the data recorded so far, the bin in progress included; with a sidecar giving the true rover
the errors are reported too. What the reader had to do (rows dropped, a time zone assumed) is
printed to stderr as notes and listed in the record's "notes".
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace

from sounder.pipes import quiet_on_closed_stdout

from search.cliargs import nonempty_path
from search.errors import SearchError
from search.jsonsafe import json_safe

__all__ = ["main"]

MIN_CELL_M, MAX_CELL_M = 0.5, 100.0  # posterior grid spacings --cell-m accepts


def _parser() -> argparse.ArgumentParser:
    from search.estimators import ESTIMATORS
    from search.estimators.model import POINT_ESTIMATES

    p = argparse.ArgumentParser(prog="foxhunt replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--flight", type=nonempty_path, required=True, action="append",
                   help="flight file (.csv, .mat or *_power_log.txt); repeat for several")
    p.add_argument("--estimator", default="bayes", choices=ESTIMATORS, help="estimator (default: bayes)")
    p.add_argument("--model", type=nonempty_path, default=None, help="measurement model TOML (default: shipped)")
    p.add_argument("--point-estimate", choices=POINT_ESTIMATES, default=None,
                   help="bayes: report the posterior mean or its spatial median (default: the model's)")
    p.add_argument("--field", type=nonempty_path, default=None, help="field GeoJSON (default: AFAR 2023)")
    p.add_argument("--deadlines", default="180,600",
                   help="comma-separated seconds after the first row (after the take-off when the sidecar gives takeoff_t_s)")
    p.add_argument("--cell-m", type=float, default=4.0, help="posterior grid spacing (m)")
    p.add_argument("--tz", default=None, metavar="ZONE",
                   help="AERPAW logs: time zone of the radio logs' wall-clock stamps (IANA name, UTC or "
                        "+HH:MM), needed only for a vehicle log in UNIX seconds (default: this machine's)")
    p.add_argument("--json", action="store_true", help="print a JSON object")
    return p


MAX_DEADLINE_S = 86400.0   # a day after the first row
MAX_DEADLINES = 100


@quiet_on_closed_stdout
def main(argv: Sequence[str] | None = None) -> int:
    """Run ``foxhunt replay`` with *argv*; return the exit status."""
    args = _parser().parse_args(argv)
    from search.estimators.model import load_model
    from search.estimators.replay import replay_flight
    from search.field import Field
    from search.flightlogs import read_flight

    try:
        try:
            deadlines = tuple(float(x) for x in args.deadlines.split(",") if x.strip())
        except ValueError:
            deadlines = ()
        # NaN fails every comparison, so test for what is allowed rather than against <= 0
        if not deadlines or not all(math.isfinite(d) and 0 < d <= MAX_DEADLINE_S for d in deadlines):
            raise SearchError(f"--deadlines {args.deadlines!r}: need comma-separated seconds in (0, {MAX_DEADLINE_S:g}]")
        if len(deadlines) > MAX_DEADLINES:   # each replays the flight from its start
            raise SearchError(f"--deadlines: {len(deadlines)} deadlines; at most {MAX_DEADLINES}")
        # below 0.5 m the rover area's grid needs GBs (0.05 m: 7.4 GiB), beyond 100 m it has no cell
        if not (math.isfinite(args.cell_m) and MIN_CELL_M <= args.cell_m <= MAX_CELL_M):
            raise SearchError(f"--cell-m {args.cell_m!r}: need a grid spacing of {MIN_CELL_M:g}-{MAX_CELL_M:g} m")
        field = Field.load(args.field)
        model = load_model(args.model)
        if args.point_estimate is not None:
            model = replace(model, point_estimate=args.point_estimate)
        home = (field.home.lat, field.home.lon)
        records = []
        for f in args.flight:
            log = read_flight(f, home=home, tz=args.tz)
            for note in log.notes:
                print(f"foxhunt replay: note: {log.name}: {note}", file=sys.stderr)
            records.append(replay_flight(log, field, args.estimator, model, deadlines, args.cell_m))
    except (SearchError, ValueError) as exc:
        print(f"foxhunt replay: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        doc = records[0] if len(records) == 1 else {"flights": records}
        json.dump(json_safe(doc), sys.stdout, indent=2, allow_nan=False)
        print()
        return 0
    for r in records:
        print(f"{r['flight']}: {r['samples']} samples, {r['duration_s']:.0f} s, estimator {r['estimator']}")
        for e in r["estimates"]:
            line = f"  t={e['deadline_s']:.0f} s: {e['lat_deg']:.7f}, {e['lon_deg']:.7f}"
            if e["radius90_m"] is not None:
                line += f"  (90% within {e['radius90_m']:.0f} m)"
            if "error_m" in e:
                line += f"  error {e['error_m']:.1f} m"
            print(line)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
