"""Reader for the shared flight format (one CSV row per sounder period, a JSON sidecar).

Columns: ``t_s,time_local,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,speed_mps,vz_mps,
power_db,quality_db``; ``alt_m`` is above the take-off point. The sidecar (same name, ``.json``)
gives ``rover_lat_deg``, ``rover_lon_deg`` and optionally ``rover_antenna_height_m`` (1.5 m).
``power_db``/``quality_db`` are optional (a planned trajectory has none) and ``time_local``,
``speed_mps``, ``vz_mps`` may be missing (the column, or a value: an empty or ``nan`` cell). A
UTF-8 byte-order mark (a spreadsheet's export) is ignored. Broken files raise :class:`InputError`
naming the file, the line and the column. Consecutive rows may be at most ``MAX_GAP_S`` (10
minutes) apart: a replay draws the receiver's random processes for every sounder period of the
span, so a gap of days (a typo in ``t_s``) would take minutes and gigabytes.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .geometry import EnuFrame, Pose, PoseTrack

__all__ = ["Flight", "read_flight", "read_sidecar", "REQUIRED_COLUMNS", "write_measurements", "flight_keys",
           "MAX_GAP_S", "vertical_velocity"]

REQUIRED_COLUMNS = ("t_s", "lat_deg", "lon_deg", "alt_m", "roll_deg", "pitch_deg", "yaw_deg")
OPTIONAL_COLUMNS = ("speed_mps", "vz_mps", "power_db", "quality_db")
MAY_BE_MISSING = ("speed_mps", "vz_mps")  # values that may be empty or nan (vz_mps then comes from alt_m)
DEFAULT_ROVER_HEIGHT_M = 1.5
ROVER_RANGES = (("rover_lat_deg", -90, 90), ("rover_lon_deg", -180, 360))  # sidecar and rover=(lat, lon)
MEASUREMENT_COLUMNS = ("power_db", "quality_db")
MAX_GAP_S = 600.0  # the longest time between consecutive rows (the recorded flights have < 0.2 s)


@dataclass
class Flight:
    """One flight: the UAV trajectory in the ENU frame of its take-off point, and the rover.

    ``power_db``/``quality_db`` are ``None`` when the file has no measurements.
    """

    path: Path
    frame: EnuFrame
    track: PoseTrack
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    rover_pose: Pose
    power_db: np.ndarray | None = None
    quality_db: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.path.stem

    @property
    def t_s(self) -> np.ndarray:
        return self.track.t_s

    def __len__(self) -> int:
        return len(self.track)

    def subsample(self, step: int) -> "Flight":
        """Every ``step``-th row (a lighter flight for iterative fitting)."""
        tr = self.track
        sub = PoseTrack(tr.t_s[::step], *(getattr(tr, f)[::step] for f in PoseTrack.FIELDS))
        pick = (lambda a: None if a is None else a[::step])
        return Flight(path=self.path, frame=self.frame, track=sub, lat_deg=self.lat_deg[::step],
                      lon_deg=self.lon_deg[::step], rover_pose=self.rover_pose, power_db=pick(self.power_db),
                      quality_db=pick(self.quality_db), meta=self.meta)

    def geometry(self) -> dict[str, np.ndarray]:
        """3-D distance (m) and elevation (deg) of the UAV seen from the rover antenna, per row."""
        d = np.stack([self.track.east_m - self.rover_pose.east_m, self.track.north_m - self.rover_pose.north_m,
                      self.track.up_m - self.rover_pose.up_m], axis=-1)
        horiz = np.hypot(d[:, 0], d[:, 1])
        return {"distance_m": np.linalg.norm(d, axis=-1), "elevation_deg": np.degrees(np.arctan2(d[:, 2], horiz)),
                "horizontal_m": horiz}


def read_sidecar(csv_path: str | Path) -> dict:
    """The JSON sidecar beside a flight CSV (validated: rover position present and numeric)."""
    path = Path(csv_path).with_suffix(".json")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(f"{path}: sidecar with the rover position not found (needed beside {csv_path})") from exc
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the JSON sidecar: {exc}") from exc
    if not isinstance(meta, dict):
        raise InputError(f"{path}: the sidecar must be a JSON object")
    for key, lo, hi in ROVER_RANGES:
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
            raise InputError(f"{path}: {key} = {v!r}: must be a number in [{lo}, {hi}]")
    h = meta.get("rover_antenna_height_m", DEFAULT_ROVER_HEIGHT_M)
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not 0 <= h < 1000:
        raise InputError(f"{path}: rover_antenna_height_m = {h!r}: must be a number in [0, 1000)")
    meta["rover_antenna_height_m"] = float(h)
    return meta


def read_flight(path: str | Path, *, rover: tuple[float, float] | None = None,
                trajectory_only: bool = False) -> Flight:
    """Read a flight CSV (and its sidecar, unless ``rover=(lat, lon)`` is given).

    The ENU frame is anchored at the first row's position (the take-off point); ``up_m`` is
    ``alt_m``. Horizontal velocities come from the positions (central differences), the vertical
    one from ``vz_mps`` when present, its sign convention taken from the data
    (:func:`vertical_velocity`; ``meta["vz_convention"]`` says which).

    Parameters
    ----------
    path : str or Path
        The CSV.
    rover : (lat_deg, lon_deg), optional
        The rover position instead of the sidecar's.
    trajectory_only : bool
        Read the trajectory only (what a replay uses): the ``power_db``/``quality_db`` columns are
        neither parsed nor checked, and the flight has none (``None``).

    Raises
    ------
    InputError
        Naming the file and the line: a missing column, a cell that is not a number, times that do
        not increase or jump by more than ``MAX_GAP_S``, a position out of range, a bad sidecar.
    """
    path = Path(path)
    if rover is not None:
        rover = _check_rover(path, rover)
    try:
        # utf-8-sig: a spreadsheet's byte-order mark would otherwise glue itself to the first column name
        fh = path.open(newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"{path}: cannot open flight file: {exc.strerror or exc}") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError(f"{path}: empty file (expected a header line)") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputError(f"{path}:1: cannot parse the header: {exc}") from exc
        header = [h.strip() for h in header]
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise InputError(f"{path}:1: missing column(s) {', '.join(missing)} (have: {', '.join(header)})")
        wanted = REQUIRED_COLUMNS + tuple(c for c in OPTIONAL_COLUMNS if c in header
                                          and not (trajectory_only and c in MEASUREMENT_COLUMNS))
        index = [header.index(c) for c in wanted]
        rows: list[list[float]] = []
        lines: list[int] = []  # the file line of each kept row: blank lines are skipped
        line = 1
        try:
            for row in reader:
                line = reader.line_num  # the physical line (a record's last), right after blank lines too
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if len(row) != len(header):
                    # an extra field shifts nothing we read, but says the row is not what the header says
                    raise InputError(f"{path}:{line}: {len(row)} fields, expected {len(header)}")
                vals = []
                for col, i in zip(wanted, index):
                    text = row[i].strip()
                    if not text and col in MAY_BE_MISSING:
                        vals.append(math.nan)  # an empty cell is a missing value, as nan is
                        continue
                    try:
                        v = float(text)
                    except ValueError:
                        raise InputError(f"{path}:{line}: column {col}: {text!r} is not a number") from None
                    # vz_mps/speed_mps may be missing values (vz_mps then comes from the altitudes); a
                    # non-finite measurement would count as locked and turn the medians into NaN
                    if not math.isfinite(v) and col not in MAY_BE_MISSING:
                        raise InputError(f"{path}:{line}: column {col}: {text!r} is not finite")
                    vals.append(v)
                rows.append(vals)
                lines.append(line)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise InputError(f"{path}:{line}: cannot parse: {exc}") from exc
    if len(rows) < 2:
        raise InputError(f"{path}: need at least 2 data rows, found {len(rows)}")
    data = np.asarray(rows, dtype=np.float64)
    col = {c: data[:, k] for k, c in enumerate(wanted)}
    t = col["t_s"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError(f"{path}:{lines[bad[0] + 1]}: t_s = {float(t[bad[0] + 1])!r} does not increase "
                         f"(previous {float(t[bad[0]])!r})")
    gap = np.flatnonzero(np.diff(t) > MAX_GAP_S)
    if gap.size:
        k = gap[0]
        raise InputError(f"{path}:{lines[k + 1]}: t_s = {float(t[k + 1])!r} is {float(t[k + 1] - t[k]):.6g} s after "
                         f"the previous row ({float(t[k])!r}): rows may be at most {MAX_GAP_S:g} s apart")
    for c, lo, hi in (("lat_deg", -90, 90), ("lon_deg", -180, 360)):
        out = np.flatnonzero((col[c] < lo) | (col[c] > hi))
        if out.size:
            raise InputError(f"{path}:{lines[out[0]]}: column {c}: {float(col[c][out[0]])!r} out of [{lo}, {hi}]")
    if rover is None:
        meta = read_sidecar(path)
        rover_lat, rover_lon = meta["rover_lat_deg"], meta["rover_lon_deg"]
    else:
        meta = {"rover_lat_deg": rover[0], "rover_lon_deg": rover[1], "rover_antenna_height_m": DEFAULT_ROVER_HEIGHT_M}
        rover_lat, rover_lon = rover
    frame = EnuFrame(float(col["lat_deg"][0]), float(col["lon_deg"][0]), 0.0)
    e, n, _ = frame.to_enu(col["lat_deg"], col["lon_deg"], np.zeros_like(t))
    re_, rn, _ = frame.to_enu(rover_lat, rover_lon, 0.0)
    rover_pose = Pose(t_s=0.0, east_m=float(re_), north_m=float(rn), up_m=meta["rover_antenna_height_m"])
    vu, convention = vertical_velocity(col.get("vz_mps"), col["alt_m"], t)
    meta = {**meta, "vz_convention": convention}
    track = PoseTrack(t, e, n, col["alt_m"], col["roll_deg"], col["pitch_deg"], col["yaw_deg"],
                      ve_mps=_smooth_gradient(e, t), vn_mps=_smooth_gradient(n, t), vu_mps=vu)
    return Flight(path=path, frame=frame, track=track, lat_deg=col["lat_deg"], lon_deg=col["lon_deg"],
                  rover_pose=rover_pose, power_db=col.get("power_db"), quality_db=col.get("quality_db"), meta=meta)


def _check_rover(path: Path, rover) -> tuple[float, float]:
    """``rover=(lat, lon)`` as floats, with the sidecar's checks (NaN fails every comparison).

    Raises
    ------
    InputError
        It is not two numbers, or one is out of the sidecar's range (or not finite).
    """
    try:
        pair = tuple(rover)
    except TypeError:
        pair = ()
    if len(pair) != 2:
        raise InputError(f"{path}: rover = {rover!r}: must be (lat_deg, lon_deg)")
    for v, (key, lo, hi) in zip(pair, ROVER_RANGES):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not lo <= v <= hi:
            raise InputError(f"{path}: rover position (rover= / --rover) {key} = {v!r}: "
                             f"must be a number in [{lo}, {hi}]")
    return float(pair[0]), float(pair[1])


def flight_keys(flights: list[Flight]) -> list[str]:
    """Unique names of ``flights`` for a result table: the file stem, and for a stem that several
    files share, the stem after as many of its (resolved) parent folders as tell them apart
    (``a/flight``, ``b/flight``).

    Parameters
    ----------
    flights : list of Flight
        The flights, in order.

    Returns
    -------
    list of str
        One name per flight, all different (keyed by stem alone, a second ``flight.csv`` replaced the
        first one's results).

    Raises
    ------
    InputError
        The same file is given twice (its results would count twice, or overwrite themselves).
    """
    resolved = [Path(f.path).resolve() for f in flights]
    seen: dict[Path, int] = {}
    for i, r in enumerate(resolved):
        if r in seen:
            raise InputError(f"{flights[i].path}: the same flight file is given twice "
                             f"(flights {seen[r] + 1} and {i + 1})")
        seen[r] = i
    keys = [f.name for f in flights]
    for stem in {k for k in keys if keys.count(k) > 1}:
        group = [i for i, k in enumerate(keys) if k == stem]
        folders = {i: resolved[i].parent.parts[1:] for i in group}  # without the root
        for depth in range(1, max(len(v) for v in folders.values()) + 1):
            names = {i: "/".join([*folders[i][-depth:], stem]) for i in group}
            if len(set(names.values())) == len(group):
                break
        else:  # equal stems in one folder (flight.csv, flight.txt): the full paths
            names = {i: str(resolved[i]) for i in group}
        for i, name in names.items():
            keys[i] = name
    return keys


#: |correlation| of ``vz_mps`` with the altitude's rate from which its sign convention is taken
VZ_SIGN_MIN_CORRELATION = 0.5


def vertical_velocity(vz_mps: np.ndarray | None, alt_m: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, str]:
    """The upward velocity (m/s) of a track and where it came from.

    ``vz_mps`` has no agreed sign: the 2023 testbed logs record ArduPilot's NED vertical
    speed (positive *down*: its correlation with the altitude's rate is -0.83 to -0.99 on all
    eight flights), the digital twin's and foxhunt's own files positive up (+0.995). So the
    column's sign is taken from the data: ``"up"`` when it rises with the altitude (correlation
    above :data:`VZ_SIGN_MIN_CORRELATION`), ``"down"`` (negated) when it falls with it; when
    it is missing, not finite everywhere, or the flight climbs too little to tell,
    ``"from_alt"``: the altitude's smoothed rate. (Before, a testbed flight's climb was read as
    a descent: the line-of-sight Doppler of a replay was off by up to 13.5 Hz.)
    """
    rate = _smooth_gradient(np.asarray(alt_m, dtype=np.float64), t_s)
    if vz_mps is None or not np.all(np.isfinite(vz_mps)):
        return rate, "from_alt"
    vz = np.asarray(vz_mps, dtype=np.float64)
    if np.std(vz) == 0 or np.std(rate) == 0:
        return rate, "from_alt"
    r = float(np.corrcoef(vz, rate)[0, 1])
    if r > VZ_SIGN_MIN_CORRELATION:
        return vz, "up"
    if r < -VZ_SIGN_MIN_CORRELATION:
        return -vz, "down"
    return rate, "from_alt"


def _smooth_gradient(x: np.ndarray, t: np.ndarray, window_s: float = 0.5) -> np.ndarray:
    """Velocity from positions over +-window_s/2 (GPS positions are quantised)."""
    lo = np.searchsorted(t, t - window_s / 2)
    hi = np.minimum(np.searchsorted(t, t + window_s / 2, side="right") - 1, t.size - 1)
    dt = t[hi] - t[lo]
    return np.where(dt > 0, (x[hi] - x[lo]) / np.where(dt > 0, dt, 1.0), 0.0)


def write_measurements(path: str | Path, t_s, power_db, quality_db) -> None:
    """Write ``t_s,power_db,quality_db`` rows (the replay output format)."""
    path = Path(path)
    try:
        with path.open("w", encoding="utf-8", newline="") as fh:
            fh.write("t_s,power_db,quality_db\n")
            for t, p, q in zip(t_s, power_db, quality_db):
                fh.write(f"{t:.6f},{p:.4f},{q:.4f}\n")
    except OSError as exc:
        raise InputError(f"{path}: cannot write: {exc.strerror or exc}") from exc
