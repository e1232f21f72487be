"""Where the real receiver loses the signal, by speed and elevation, against a profile's replays (issue #4).

Two tables from the shared testbed flights:

* ``by_speed``: the lost fraction (``quality_db`` under ``channel.validate.LOST_QUALITY_DB``) of
  the airborne rows in bins of horizontal speed, real and replayed (pooled over the flights).
* ``hover_vs_pass``: per flight and elevation bin, the real lost fraction of hovering rows
  (under ``HOVER_MPS``) and of moving ones (``PASS_MPS`` or more); a cell with fewer than
  ``MIN_ROWS`` rows is ``null``.

Speed is the horizontal speed of the flight's pose track (``ve_mps``, ``vn_mps``), as the fit's
dropout step uses it. The replays are ``channel.validate.simulate_rows`` with seeds 0..n-1.

Run ``python bench/channel_lost_by_speed.py [--profile testbed] [--seeds 2] [--json]``; 20-23 s
with the default two seeds on the eight flights (measured 2026-12-18).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from channel.flights import Flight, read_flight  # noqa: E402
from channel.profile import load_profile  # noqa: E402
from channel.validate import LOST_QUALITY_DB, MIN_ALT_M, simulate_rows  # noqa: E402

__all__ = ["SPEED_BINS_MPS", "ELEVATION_BINS_DEG", "HOVER_MPS", "PASS_MPS", "MIN_ROWS", "FLIGHTS", "lost_by_speed",
           "hover_vs_pass", "main"]

SPEED_BINS_MPS = (0.0, 0.7, 2.0, 4.0, 7.0, 20.0)
ELEVATION_BINS_DEG = (0.0, 10.0, 20.0, 40.0, 60.0, 75.0, 80.0, 90.0)
HOVER_MPS = 0.7
PASS_MPS = 2.0
MIN_ROWS = 50
FLIGHTS = REPO.parent / "shared" / "data" / "afar2023" / "flights"


def _speed_mps(flight: Flight) -> np.ndarray:
    return np.hypot(flight.track.ve_mps, flight.track.vn_mps)


def lost_by_speed(flights: list[Flight], profile, seeds: int) -> list[dict]:
    """Pooled lost fraction per speed bin: real, and the mean over ``seeds`` replays."""
    edges = np.asarray(SPEED_BINS_MPS)
    lost_real = np.zeros(edges.size - 1)
    lost_sim = np.zeros(edges.size - 1)
    rows = np.zeros(edges.size - 1)
    for f in flights:
        air = f.track.up_m >= MIN_ALT_M
        idx = np.digitize(_speed_mps(f), edges) - 1
        sims = [s["quality_db"] < LOST_QUALITY_DB for s in simulate_rows(f, profile, range(seeds))]
        for b in range(edges.size - 1):
            m = air & (idx == b)
            rows[b] += m.sum()
            lost_real[b] += np.sum(f.quality_db[m] < LOST_QUALITY_DB)
            lost_sim[b] += np.mean([s[m].sum() for s in sims])
    return [{"speed_lo_mps": float(edges[b]), "speed_hi_mps": float(edges[b + 1]), "rows": int(rows[b]),
             "lost_real": float(lost_real[b] / rows[b]) if rows[b] else None,
             "lost_sim": float(lost_sim[b] / rows[b]) if rows[b] else None} for b in range(edges.size - 1)]


def hover_vs_pass(flights: list[Flight]) -> dict[str, list[dict]]:
    """Per flight and elevation bin: the real lost fraction hovering and passing, with row counts."""
    edges = np.asarray(ELEVATION_BINS_DEG)
    out = {}
    for f in flights:
        air = f.track.up_m >= MIN_ALT_M
        lost = f.quality_db < LOST_QUALITY_DB
        speed = _speed_mps(f)
        idx = np.digitize(f.geometry()["elevation_deg"], edges) - 1
        cells = []
        for b in range(edges.size - 1):
            cell = {"elevation_lo_deg": float(edges[b]), "elevation_hi_deg": float(edges[b + 1])}
            for name, m in (("hover", air & (idx == b) & (speed < HOVER_MPS)),
                            ("pass", air & (idx == b) & (speed >= PASS_MPS))):
                cell[f"{name}_rows"] = int(m.sum())
                cell[f"{name}_lost"] = float(lost[m].mean()) if m.sum() >= MIN_ROWS else None
            cells.append(cell)
        out[f.name] = cells
    return out


def _pct(v) -> str:
    return "  -  " if v is None else f"{100 * v:5.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", type=Path, help="flight CSVs (default: the shared testbed flights)")
    ap.add_argument("--profile", default="testbed", help="profile name or TOML path (default testbed)")
    ap.add_argument("--seeds", type=int, default=2, help="replays per flight (default 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    paths = args.flights or sorted(FLIGHTS.glob("testbed_*.csv"))
    if not paths:
        ap.error(f"no flights given and none in {FLIGHTS}")
    flights = [read_flight(p) for p in paths]
    profile = load_profile(args.profile)
    result = {"profile": profile.name, "seeds": args.seeds, "by_speed": lost_by_speed(flights, profile, args.seeds),
              "hover_vs_pass": hover_vs_pass(flights)}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"lost fraction by horizontal speed, real / {profile.name} ({args.seeds} replays per flight)")
    for r in result["by_speed"]:
        print(f"  {r['speed_lo_mps']:4.1f}-{r['speed_hi_mps']:4.1f} m/s: {_pct(r['lost_real'])} / "
              f"{_pct(r['lost_sim'])} %  ({r['rows']} rows)")
    print(f"real lost fraction hovering (< {HOVER_MPS} m/s) / passing (>= {PASS_MPS} m/s), % by elevation")
    for name, cells in result["hover_vs_pass"].items():
        print(f"  {name:22s} " + " ".join(f"{c['elevation_lo_deg']:.0f}:{_pct(c['hover_lost'])}/{_pct(c['pass_lost'])}"
                                          for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
