"""What a mission leaves on disk: the record (JSON), the flight log (CSV + JSON sidecar), plots.

The flight CSV has exactly the columns of the shared real flights (``t_s, time_local, lat_deg,
lon_deg, alt_m, roll_deg, pitch_deg, yaw_deg, speed_mps, vz_mps, power_db, quality_db``), one row
per sounder measurement, and its sidecar (same stem, ``.json``) gives ``rover_lat_deg`` /
``rover_lon_deg`` like theirs, so a simulated flight replays and validates like a real one.
``time_local`` is a synthetic clock (a fixed start plus ``t_s``) so files are reproducible.
"""

from __future__ import annotations

import csv
import json
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from .errors import InputError
from .mission import ROVER_ANTENNA_HEIGHT_M, MissionResult

__all__ = ["FLIGHT_COLUMNS", "flight_columns", "mission_json", "write_record", "write_flight", "write_outputs"]

FLIGHT_COLUMNS = ("t_s", "time_local", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg",
                  "speed_mps", "vz_mps", "power_db", "quality_db")

_EPOCH = datetime(2023, 12, 13, 12, 0, 0)


def mission_json(result: MissionResult) -> dict:
    """The record plus the (non-deterministic) wall-clock timings, as printed by ``--json``."""
    return {**result.record, "timing_s": {k: round(float(v), 6) for k, v in result.timing_s.items()}}


def write_record(path: str | Path, result: MissionResult) -> Path:
    """Write :func:`mission_json` to *path* (pretty JSON)."""
    path = Path(path)
    path.write_text(json.dumps(mission_json(result), indent=2) + "\n", encoding="utf-8")
    return path


def flight_columns(result: MissionResult) -> dict[str, np.ndarray]:
    """The flight log as the shared files' columns (``time_local`` as strings)."""
    a = result.log.arrays()
    if a["t_s"].size == 0:
        raise InputError("mission has no measurements to write")
    lat, lon, _ = result.field.frame.to_geodetic(a["east_m"], a["north_m"], a["up_m"])
    t = a["t_s"] - a["t_s"][0]
    return {
        "t_s": t,
        "time_local": np.array([(_EPOCH + timedelta(seconds=float(x))).isoformat(timespec="microseconds") for x in a["t_s"]]),
        "lat_deg": np.asarray(lat, dtype=np.float64), "lon_deg": np.asarray(lon, dtype=np.float64),
        "alt_m": a["up_m"], "roll_deg": a["roll_deg"], "pitch_deg": a["pitch_deg"],
        "yaw_deg": a["yaw_deg"], "speed_mps": np.hypot(a["ve_mps"], a["vn_mps"]), "vz_mps": a["vu_mps"],
        "power_db": a["power_db"], "quality_db": a["quality_db"],
    }


def write_flight(path: str | Path, result: MissionResult) -> tuple[Path, Path]:
    """Write the flight CSV at *path* and its JSON sidecar beside it; return both paths."""
    path = Path(path)
    cols = flight_columns(result)
    formats = {"t_s": "{:.6f}", "lat_deg": "{:.8f}", "lon_deg": "{:.8f}", "alt_m": "{:.3f}", "roll_deg": "{:.3f}",
               "pitch_deg": "{:.3f}", "yaw_deg": "{:.3f}", "speed_mps": "{:.3f}", "vz_mps": "{:.3f}",
               "power_db": "{:.4f}", "quality_db": "{:.4f}"}
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(FLIGHT_COLUMNS)
        n = cols["t_s"].size
        for i in range(n):
            writer.writerow([cols[c][i] if c == "time_local" else formats[c].format(float(cols[c][i]))
                             for c in FLIGHT_COLUMNS])
    rec = result.record
    spot = rec["rover"]["spot"]
    sidecar = {
        "kind": "simulated",
        "strategy": rec["strategy"],
        "profile": rec["profile"],
        "seed": rec["seed"],
        "fidelity": rec["fidelity"],
        "rover_spot": int(spot[4:]) if spot.startswith("spot") and spot[4:].isdigit() else None,
        "rover_lat_deg": rec["rover"]["lat"],
        "rover_lon_deg": rec["rover"]["lon"],
        "rover_antenna_height_m": ROVER_ANTENNA_HEIGHT_M,
        "samples": int(cols["t_s"].size),
        "takeoff_t_s": None if rec["takeoff_at_s"] is None else rec["takeoff_at_s"] - float(result.log.t_s[0]),
        "source": "foxhunt mission (digital twin)",
    }
    side = path.with_suffix(".json")
    side.write_text(json.dumps(sidecar, indent=2) + "\n", encoding="utf-8")
    return path, side


def write_outputs(out_dir: str | Path, result: MissionResult, *, plots: bool = True) -> dict[str, Path]:
    """Write everything into *out_dir* (created): ``mission.json``, ``flight.csv`` + ``flight.json``,
    and with *plots* ``mission.png`` (map) and ``error.png`` (error against time)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot create the folder ({exc.strerror or exc})") from exc
    paths = {"record": write_record(out / "mission.json", result)}
    paths["flight_csv"], paths["flight_sidecar"] = write_flight(out / "flight.csv", result)
    if plots:
        from .plots import plot_error, plot_mission

        paths["plot"] = plot_mission(result, out / "mission.png")
        paths["error_plot"] = plot_error(result, out / "error.png")
    return paths
