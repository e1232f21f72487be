"""Reader of AERPAW logs as the testbed writes them: the radio's power and quality logs (``od``
output stamped with the local wall-clock time) and the vehicle log (a CSV, or the rover search
script's own text log), into a :class:`~search.flightlog.FlightLog` (see :func:`read_aerpaw_logs`)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone, tzinfo
from pathlib import Path

import numpy as np

from search.errors import ConfigError, InputError
from search.flightlog import _POSE, _SOUNDER_PERIOD_S, FlightLog, VehicleTrack, _with_truth, read_sidecar

__all__ = ["read_aerpaw_logs"]

#: A vehicle log whose positions pause longer than this many median spacings (and 5 s) inside
#: the flight gets a note: the radio rows in the pause have poses interpolated across it.
_GAP_FACTOR, _GAP_MIN_S = 10.0, 5.0


_TS_LINE = re.compile(r"^\[(?P<ts>[^\]]+)\]\s*(?P<rest>.*)$")
#: od's default address: an octal byte offset of at least 7 digits
_OD_OFFSET = re.compile(r"^[0-7]{7,}$")
#: bytes per line when a log never shows two consecutive offsets (od -f -w4: one float32 a line)
_OD_DEFAULT_STEP = 4
_EPOCH = datetime(1970, 1, 1)


def _zone(tz: str | tzinfo | None) -> tzinfo | None:
    """The time zone named by *tz* (IANA name, ``UTC`` or ``+HH:MM``); None: this machine's."""
    if tz is None or isinstance(tz, tzinfo):
        return tz
    text = str(tz).strip()
    if text.upper() in ("UTC", "Z"):
        return timezone.utc
    m = re.fullmatch(r"([+-])(\d{2}):?(\d{2})", text)
    if m:
        hours, minutes = int(m.group(2)), int(m.group(3))
        if hours > 23 or minutes > 59:   # timezone() refuses it with Python's raw timedelta message
            raise ConfigError(f"tz {tz!r}: an offset is +-HH:MM with HH at most 23 and MM at most 59")
        off = timedelta(hours=hours, minutes=minutes)
        return timezone(off if m.group(1) == "+" else -off)
    try:
        from zoneinfo import ZoneInfo

        return ZoneInfo(text)
    except (ValueError, KeyError, OSError) as exc:  # ZoneInfoNotFoundError is a KeyError
        raise ConfigError(f"tz {tz!r}: unknown time zone (an IANA name such as America/New_York, "
                          "UTC or +HH:MM)") from exc


class _Clock:
    """Puts every AERPAW stamp on one scale: seconds of the radio logs' wall clock.

    AERPAW stamps (``[YYYY-mm-dd HH:MM:SS.ffffff]``) are local wall-clock time without a zone;
    they are used as they read (no time zone, no daylight-saving jump), so two such logs
    compare the same on every machine. An instant (UNIX seconds, or ISO 8601 with an offset) is
    turned into the wall-clock time of *tz*; without *tz* this machine's zone is assumed, and
    when a log mixes the two kinds the reader says so in a note.
    """

    def __init__(self, tz: str | tzinfo | None) -> None:
        self.tz = tz
        self.zone = _zone(tz)
        self.naive: set[str] = set()
        self.absolute: set[str] = set()

    def iso(self, text: str, path: Path, where: str) -> float:
        try:
            dt = datetime.fromisoformat(text.strip())
        except ValueError as exc:
            raise InputError(f"{where}: bad timestamp {text!r}") from exc
        if dt.tzinfo is None:
            self.naive.add(path.name)
            return (dt - _EPOCH).total_seconds()
        self.absolute.add(path.name)
        return self._instant(dt.timestamp(), where)

    def unix(self, seconds: float, path: Path, where: str) -> float:
        self.absolute.add(path.name)
        return self._instant(seconds, where)

    def _instant(self, seconds: float, where: str) -> float:
        try:
            if self.zone is None:
                dt = datetime.fromtimestamp(seconds)
            else:
                dt = datetime.fromtimestamp(seconds, self.zone).replace(tzinfo=None)
        except (OverflowError, OSError, ValueError) as exc:
            raise InputError(f"{where}: timestamp {seconds!r} is no UNIX time ({exc})") from exc
        return (dt - _EPOCH).total_seconds()

    def note(self) -> str | None:
        """A note when wall-clock stamps were related to instants through an assumed zone."""
        if not (self.naive and self.absolute) or self.zone is not None:
            return None
        off = datetime.now().astimezone().strftime("%z")
        return (f"{', '.join(sorted(self.absolute))} is stamped with absolute times (UNIX seconds or ISO "
                f"with an offset) and {', '.join(sorted(self.naive))} with wall-clock times without a zone: "
                f"the wall clock was taken as this machine's time zone (UTC{off[:3]}:{off[3:]}); "
                "pass tz (foxhunt replay --tz ZONE) if the logs were stamped elsewhere")


@dataclass
class _Radio:
    """One radio log's readings (wall-clock seconds)."""

    t: np.ndarray        # when each reading was logged (suppressed repeats: interpolated)
    known: np.ndarray    # when the log showed it (a repeat run's length shows with the next line)
    v: np.ndarray
    index: np.ndarray | None   # reading number from od's byte offset; None: counters are not od's
    lost: tuple[int, int] = (0, 0)   # od offsets skipped without '*': (readings, first line)


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read {what} ({exc})") from exc


def _check_sorted(t: np.ndarray, lines: list[int], path: Path) -> None:
    """Raise unless the timestamps *t* (read from *lines* of *path*) are non-decreasing."""
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        k = int(back[0]) + 1
        raise InputError(f"{path}:{lines[k]}: timestamp goes back in time ({t[k]:.6f} after {t[k - 1]:.6f})")


def _read_value_log(path: Path, clock: _Clock | None = None) -> _Radio:
    """Read an AERPAW radio log: ``od`` output with each line stamped, one reading per line.

    Lines are ``[YYYY-mm-dd HH:MM:SS.ffffff] OFFSET VALUE``. od's address is an octal byte
    offset (0000000, 0000004, 0000010, ...: 4 bytes a float32 reading); ``[ts] *`` stands for
    readings identical to the previous line, as many as the next offset tells; the last line may
    be od's final offset alone. A repeated reading is kept (it is a measurement like any other)
    with the previous value: the first at the ``*`` line's stamp (od prints ``*`` when it reads
    the first repeat), the others evenly between that stamp and the next line's. A log whose
    counters are not od offsets (a plain row number, say) is read line by line; ``*`` is then
    an error.

    Raises
    ------
    search.errors.InputError
        Naming ``path:line``: a line not of that form, a bad or non-finite value, a one-field line
        other than the last, ``*`` without od offsets, od offsets that go back or are not whole
        readings apart, a timestamp going back in time; naming *path*: no reading at all. Offsets
        that skip readings without a ``*`` (lines lost) are not an error: the readings are missing,
        and :func:`read_aerpaw_logs` says so in a note.
    """
    clock = clock or _Clock(None)
    ents: list[tuple[int, float, str, str | None, float]] = []  # line, stamp, kind, counter, value
    for k, line in enumerate(_read_text(path, "AERPAW radio log").splitlines(), 1):
        if not line.strip():
            continue
        m = _TS_LINE.match(line)
        parts = (m.group("rest") if m else line).split()
        if not m or not parts:
            raise InputError(f"{path}:{k}: expected '[timestamp] counter value'")
        t = clock.iso(m.group("ts"), path, f"{path}:{k}")
        if parts == ["*"]:
            ents.append((k, t, "*", None, math.nan))
            continue
        if len(parts) == 1:
            if not parts[0].isdigit():
                raise InputError(f"{path}:{k}: one field {parts[0]!r}: expected '[timestamp] counter value' "
                                 "(a line with only a number is od's final offset)")
            ents.append((k, t, "end", parts[0], math.nan))
            continue
        if len(parts) > 2:
            raise InputError(f"{path}:{k}: {len(parts)} fields after the timestamp, expected 'counter value' "
                             "(one reading a line)")
        try:
            v = float(parts[1])
        except ValueError:
            raise InputError(f"{path}:{k}: bad value {parts[1]!r}") from None
        if not math.isfinite(v):
            raise InputError(f"{path}:{k}: value {parts[1]!r} is not finite")
        ents.append((k, t, "value", parts[0], v))
    # od's final offset closes the file: read as a reading, 0255450 was a power of 255450 dB
    for e in ents[:-1]:
        if e[2] == "end":
            raise InputError(f"{path}:{e[0]}: a line with only the offset {e[3]!r} is allowed only last "
                             "(od's final offset); expected '[timestamp] counter value'")
    _check_sorted(np.array([e[1] for e in ents]), [e[0] for e in ents], path)
    if not any(e[2] == "value" for e in ents):
        raise InputError(f"{path}: no readings (the radio log is empty)")
    counters = [e[3] for e in ents if e[3] is not None]
    if all(_OD_OFFSET.match(c) for c in counters):
        return _od_readings(ents, path)
    star = next((e for e in ents if e[2] == "*"), None)
    if star is not None:
        raise InputError(f"{path}:{star[0]}: '*' (od's mark for repeated lines) needs od's octal byte offsets "
                         f"to count the repeats; this log's counters (such as {counters[0]!r}) are not")
    vals = [e for e in ents if e[2] == "value"]
    t = np.array([e[1] for e in vals])
    return _Radio(t=t, known=t.copy(), v=np.array([e[4] for e in vals]), index=None)


def _od_readings(ents: list, path: Path) -> _Radio:
    """The readings of an od log (see :func:`_read_value_log`), repeats restored."""
    # bytes a line: the smallest advance between neighbouring lines (going back is refused below)
    steps = {int(b[3], 8) - int(a[3], 8) for a, b in zip(ents, ents[1:]) if a[2] == "value" and b[2] != "*"}
    steps = {d for d in steps if d > 0}
    step = min(steps) if steps else _OD_DEFAULT_STEP
    t, known, v, off = [], [], [], []
    prev = star = None
    lost = (0, 0)
    for e in ents:
        k, ts, kind, tok, val = e
        if kind == "*":
            if prev is None or star is not None:
                raise InputError(f"{path}:{k}: '*' must follow a reading (od marks repeats of the line before)")
            star = e
            continue
        o = int(tok, 8)
        if prev is not None:
            diff = o - int(prev[3], 8)
            if star is None and (diff <= 0 or diff % step):
                raise InputError(f"{path}:{k}: od offset {tok} is {diff} bytes after the previous line's "
                                 f"({prev[3]}); the lines advance by {step}")
            if star is None and diff > step:
                # od never skips: lines were lost on the way to the file; those readings are missing
                lost = (lost[0] + diff // step - 1, lost[1] or k)
            if star is not None:
                n_rep = diff // step - 1
                if diff % step or n_rep < 1:
                    raise InputError(f"{path}:{k}: od offset {tok} after '*' (line {star[0]}) is {diff} bytes "
                                     f"after line {prev[0]}'s ({prev[3]}): not a whole number of repeated "
                                     f"{step}-byte readings")
                # the first repeat arrived when od printed '*'; the run's length shows only now
                for j in range(n_rep):
                    t.append(star[1] + j * (ts - star[1]) / n_rep)
                    known.append(star[1] if j == 0 else ts)
                    v.append(prev[4])
                    off.append(int(prev[3], 8) + (j + 1) * step)
        star = None
        if kind == "value":
            t.append(ts)
            known.append(ts)
            v.append(val)
            off.append(o)
            prev = e
    if star is not None:  # cut after '*': at least the one repeat od saw
        t.append(star[1])
        known.append(star[1])
        v.append(prev[4])
        off.append(int(prev[3], 8) + step)
    return _Radio(t=np.array(t), known=np.array(known), v=np.array(v), index=np.array(off, dtype=np.int64) // step,
                  lost=lost)


def _gap_notes(t: np.ndarray, lines: list[int], path: Path) -> list[str]:
    """Notes for pauses in a vehicle log much longer than its usual spacing (see _GAP_FACTOR)."""
    if len(t) < 3:
        return []
    d = np.diff(t)
    med = float(np.median(d))
    limit = max(_GAP_FACTOR * med, _GAP_MIN_S)
    out = []
    for i in np.flatnonzero(d > limit):
        out.append(f"{path}:{lines[i + 1]}: no vehicle position for {d[i]:.1f} s (since line {lines[i]}; "
                   f"usually {med:.2f} s): the radio rows in between have poses interpolated across the gap")
    return out


@dataclass
class _Vehicle:
    """A vehicle log's positions (wall-clock seconds), before they are made relative."""

    t: np.ndarray
    known: np.ndarray
    logged: np.ndarray
    pose: dict[str, np.ndarray]
    notes: list[str]


def _read_vehicle_log(path: Path, clock: _Clock | None = None) -> _Vehicle:
    """Read an AERPAW vehicle log: a CSV, or the rover search script's text log (auto-detected).

    A log holding ``Filtered data (avg):`` or ``Home location is`` lines is the script's log
    (:func:`_read_script_log`); anything else is a CSV with a header naming lat/lon/alt
    (+ roll/pitch/yaw) and a time column: ``timestamp`` (ISO 8601 or UNIX seconds) or a
    ``[timestamp]`` line prefix. Rows must be in time order and values finite.

    Raises
    ------
    search.errors.InputError
        Naming ``path:line``: a bad row, value or timestamp; naming *path*: an empty log, a header
        without lat/lon/alt, fewer than two positions.
    """
    clock = clock or _Clock(None)
    numbered = [(k, ln) for k, ln in enumerate(_read_text(path, "AERPAW vehicle log").splitlines(), 1) if ln.strip()]
    if not numbered:
        raise InputError(f"{path}: empty vehicle log")
    if any("Filtered data (avg):" in ln or "Home location is" in ln for _, ln in numbered):
        return _read_script_log(path, numbered, clock)
    lines = [ln for _, ln in numbered]

    def split(line: str) -> tuple[str | None, list[str]]:
        m = _TS_LINE.match(line)
        if m:
            return m.group("ts"), [p.strip() for p in m.group("rest").split(",")]
        return None, [p.strip() for p in line.split(",")]

    _, header = split(lines[0])
    names = [h.lower() for h in header]
    alias = {"latitude": "lat", "lat_deg": "lat", "longitude": "lon", "lon_deg": "lon", "lng": "lon",
             "altitude": "alt", "alt_m": "alt", "roll_deg": "roll", "pitch_deg": "pitch",
             "yaw_deg": "yaw", "heading": "yaw", "time": "timestamp", "t": "timestamp"}
    names = [alias.get(n, n) for n in names]
    for need in ("lat", "lon", "alt"):
        if need not in names:
            raise InputError(f"{path}: vehicle log header lacks {need!r} (has {header})")
    out: dict[str, list[float]] = {n: [] for n in ("t", "lat", "lon", "alt", "roll", "pitch", "yaw")}
    rows: list[int] = []
    for k, line in numbered[1:]:
        ts, parts = split(line)
        if len(parts) != len(names):
            raise InputError(f"{path}:{k}: {len(parts)} fields, header has {len(names)}")
        row = dict(zip(names, parts))
        if "timestamp" in row:
            v = row["timestamp"]
            try:
                u = float(v)
            except ValueError:
                t = clock.iso(v, path, f"{path}:{k}")
            else:
                if not math.isfinite(u):
                    raise InputError(f"{path}:{k}: timestamp {v!r} is not finite")
                t = clock.unix(u, path, f"{path}:{k}")
        elif ts is not None:
            t = clock.iso(ts, path, f"{path}:{k}")
        else:
            raise InputError(f"{path}:{k}: no timestamp")
        out["t"].append(t)
        rows.append(k)
        for n in ("lat", "lon", "alt", "roll", "pitch", "yaw"):
            try:
                out[n].append(float(row.get(n, 0.0)))
            except ValueError as exc:
                raise InputError(f"{path}:{k}: bad {n} value {row.get(n)!r}") from exc
            if not math.isfinite(out[n][-1]):
                raise InputError(f"{path}:{k}: {n} value {row.get(n)!r} is not finite")
    if len(rows) < 2:
        raise InputError(f"{path}: the vehicle log has {len(rows)} position row(s); a track needs at least two")
    res = {k: np.array(v) for k, v in out.items()}
    _check_sorted(res["t"], rows, path)
    pose = dict(zip(_POSE, (res[k] for k in ("lat", "lon", "alt", "roll", "pitch", "yaw"))))
    return _Vehicle(t=res["t"], known=res["t"].copy(), logged=np.ones(len(rows), bool), pose=pose,
                    notes=_gap_notes(res["t"], rows, path))


_SCRIPT_JSON = re.compile(r"\{[^{}]*\}")
_SCRIPT_HEADING = re.compile(r"heading:\s*([^\s,]+)")


def _script_position(body: str, path: Path, k: int, with_heading: bool) -> tuple[float, float, float, float]:
    """``(lat, lon, alt, heading)`` from a script line's ``{"lat": .., "lon": .., "alt": ..}``."""
    m = _SCRIPT_JSON.search(body)
    try:
        pos = json.loads(m.group(0)) if m else None
    except json.JSONDecodeError:
        pos = None
    if not isinstance(pos, dict):
        raise InputError(f"{path}:{k}: expected a position {{\"lat\": .., \"lon\": .., \"alt\": ..}}")
    vals = []
    for key, lim in (("lat", 90.0), ("lon", 180.0), ("alt", math.inf)):
        v = pos.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > lim:
            raise InputError(f"{path}:{k}: position {key} = {v!r}: expected a finite number"
                             + (f" in [{-lim:g}, {lim:g}]" if math.isfinite(lim) else ""))
        vals.append(float(v))
    heading = math.nan
    if with_heading:
        h = _SCRIPT_HEADING.search(body[m.end():])
        try:
            heading = float(h.group(1)) if h else math.nan
        except ValueError:
            heading = math.nan
        if not math.isfinite(heading):
            raise InputError(f"{path}:{k}: expected 'heading:DEGREES' after the position")
    return vals[0], vals[1], vals[2], heading


def _read_script_log(path: Path, numbered: list[tuple[int, str]], clock: _Clock) -> _Vehicle:
    """The rover search script's text log as a coarse vehicle track.

    The script logs the vehicle's position only at its start (``Home location is {..}``, on the
    ground) and once a hover (``Filtered data (avg): Pwr:.., {"lat": .., "lon": .., "alt": ..},
    heading:H``): the average over the hover, logged at its end. A hover's ``Taking
    measurements`` lines (12, 0.5 s apart) say when it began, so the position is put both there
    and at the end of the hover; between hovers (the flight to the next waypoint, 0 to 18 s) the
    position is interpolated linearly, yaw on the circle; so is the take-off, from the home point
    to the first hover. Roll and pitch are unknown (0); the home point takes the first hover's
    heading. The hover start is known only from the line that ends the hover
    (:attr:`VehicleTrack.known_s`), so a causal replay does not use it earlier.
    """
    ts_all, lines_all = [], []
    pts: list[tuple[float, float, bool, float, float, float, float]] = []  # t, known, logged, lat, lon, alt, yaw
    hover_t, hover_lines = [], []
    start: float | None = None  # first "Taking measurements" since the last position line
    for k, line in numbered:
        m = _TS_LINE.match(line)
        if not m:
            continue  # free text: a message's continuation line carries no position
        t = clock.iso(m.group("ts"), path, f"{path}:{k}")
        ts_all.append(t)
        lines_all.append(k)
        body = m.group("rest")
        if body.startswith("Taking measurements"):
            if start is None:
                start = t
        elif body.startswith("Filtered data (avg):"):
            lat, lon, alt, yaw = _script_position(body, path, k, True)
            if start is not None and start < t:
                pts.append((start, t, False, lat, lon, alt, yaw))
            pts.append((t, t, True, lat, lon, alt, yaw))
            hover_t.append(t)
            hover_lines.append(k)
            start = None
        elif body.startswith(("Command to", "Moving to")):
            start = None  # a move ends any hover: measurements after it start the next one
        elif body.startswith("Home location is") and not pts:
            lat, lon, alt, _ = _script_position(body, path, k, False)
            pts.append((t, t, True, lat, lon, alt, math.nan))
            start = None
    _check_sorted(np.array(ts_all), lines_all, path)
    n_pos = sum(1 for p in pts if p[2])
    if n_pos < 2:
        raise InputError(f"{path}: the rover search script's log has {n_pos} position(s) ('Home location is' "
                         "and 'Filtered data (avg)' lines); a track needs at least two")
    arr = np.array(pts, dtype=np.float64)
    yaw = arr[:, 6]
    if np.isnan(yaw[0]):
        yaw[0] = yaw[1]  # the home line has no heading: the first hover's (the take-off is vertical)
    pose = {"lat_deg": arr[:, 3], "lon_deg": arr[:, 4], "alt_m": arr[:, 5], "roll_deg": np.zeros(len(arr)),
            "pitch_deg": np.zeros(len(arr)), "yaw_deg": yaw}
    # the gaps that matter are between hovers; home to the first hover is the take-off
    return _Vehicle(t=arr[:, 0], known=arr[:, 1], logged=arr[:, 2].astype(bool), pose=pose,
                    notes=_gap_notes(np.array(hover_t), hover_lines, path))


def _pair_quality(pw: _Radio, ql: _Radio, power_log: Path, quality_log: Path,
                  notes: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(ip, iq)`` of the power and quality readings that make one row each.

    By od offset when both logs carry one (consecutive stamps can be 18 us apart, so the nearest
    stamp is sometimes the neighbour's reading); else the nearest quality stamp.
    """
    if pw.index is not None and ql.index is not None:
        pos = np.clip(np.searchsorted(ql.index, pw.index), 0, len(ql.index) - 1)
        has = ql.index[pos] == pw.index
        if not has.any():
            raise InputError(f"AERPAW logs: no reading of {quality_log} has the od offset of a reading of {power_log}")
        if not has.all():
            notes.append(f"{int((~has).sum())} of {len(has)} readings of {power_log.name} have no reading with "
                         f"the same od offset in {quality_log.name} (it starts later, ends earlier or lost lines): "
                         "dropped")
        ip, iq = np.flatnonzero(has), pos[has]
        gap = np.abs(ql.t[iq] - pw.t[ip])
        what = "with the same od offset"
    else:
        ip = np.arange(len(pw.t))
        iq = np.clip(np.searchsorted(ql.t, pw.t), 0, len(ql.t) - 1)
        iq_prev = np.clip(iq - 1, 0, len(ql.t) - 1)
        iq = np.where(np.abs(ql.t[iq_prev] - pw.t) < np.abs(ql.t[iq] - pw.t), iq_prev, iq)
        gap = np.abs(ql.t[iq] - pw.t)
        what = "within one sounder period"
    far = gap > _SOUNDER_PERIOD_S * (1 + 1e-6)  # the relative slack absorbs float rounding of the stamps
    if np.any(far):
        k = int(np.argmax(far))
        raise InputError(
            f"AERPAW logs: {int(far.sum())} of {len(ip)} rows of {power_log} have no row of "
            f"{quality_log} {what} ({_SOUNDER_PERIOD_S * 1e3:.2f} ms); the first, "
            f"power reading {int(ip[k]) + 1}, is {gap[k]:.3f} s from its quality reading")
    return ip, iq


def read_aerpaw_logs(power_log: str | Path, quality_log: str | Path, vehicle_log: str | Path,
                     name: str | None = None, *, tz: str | tzinfo | None = None) -> FlightLog:
    """Join AERPAW's power, quality and vehicle logs into one :class:`FlightLog`.

    The radio logs are stamped ``od`` output (:func:`_read_value_log`). Power readings drive the
    timeline; each is paired with the quality reading of the same od offset (by nearest stamp,
    within one sounder period, when a log's counters are not od offsets). The vehicle state is
    interpolated linearly (yaw on the circle) from the vehicle log: a CSV, or the rover search
    script's text log, whose positions are hover averages logged every 6 to 24 s (median 11 to
    14 s in the real sessions), so the track between hovers is coarse (:func:`_read_script_log`). A row takes the end position for
    at most one vehicle-log spacing past either end of the track; radio rows later than that (the
    flight home and the landing, which the script does not log) are dropped, with a note. A
    pause between positions of more than 10 spacings (and 5 s) gets a note, the rows in it are
    kept. A sidecar beside the power log gives the truth.

    AERPAW stamps are local wall-clock time without a zone and are compared as they read. A
    vehicle log in UNIX seconds (or ISO with an offset) is turned into the wall-clock time of
    *tz*; without *tz*, of this machine's zone, and the log's notes say so.

    Parameters
    ----------
    power_log, quality_log, vehicle_log : str or Path
        The three logs (see :func:`read_flight` for the names AERPAW gives them).
    name : str, optional
        Flight name; default: the power log's stem without ``_power_log``.
    tz : str or tzinfo, optional
        The zone of the radio logs' wall clock (IANA name, ``UTC`` or ``+HH:MM``), used only for
        absolute vehicle-log stamps.

    Returns
    -------
    FlightLog
        With :attr:`FlightLog.track` and :attr:`FlightLog.known_s` set, so that
        :meth:`FlightLog.until` equals reading the logs cut at that time.

    Raises
    ------
    search.errors.InputError
        A log is unreadable, empty, not in time order or has a bad line (naming ``path:line``);
        the vehicle log has fewer than two positions; the radio log starts more than one
        vehicle-log spacing before the track (a UTC vs local time mix-up, say) or no radio row
        falls on the track; a power reading has no quality reading (same od offset or within one
        sounder period, 32.76 ms). The message names the files.
    search.errors.ConfigError
        *tz* is no time zone.
    """
    power_log, quality_log, vehicle_log = Path(power_log), Path(quality_log), Path(vehicle_log)
    clock = _Clock(tz)
    pw = _read_value_log(power_log, clock)
    ql = _read_value_log(quality_log, clock)
    veh = _read_vehicle_log(vehicle_log, clock)
    notes = [f"{p.name}:{r.lost[1]}: od offsets skip {r.lost[0]} reading(s) in all, the first here (lines lost "
             "on the way to the file): those readings are missing" for p, r in ((power_log, pw), (quality_log, ql))
             if r.lost[0]]
    ip, iq = _pair_quality(pw, ql, power_log, quality_log, notes)
    tp = pw.t[ip]
    known = np.maximum(pw.known[ip], ql.known[iq])
    t0 = float(tp[0])
    track = VehicleTrack(t_s=veh.t - t0, known_s=veh.known - t0, logged=veh.logged,
                         **{k: veh.pose[k] for k in _POSE})
    t_rel = tp - t0
    tol = track.tolerance_s
    early = t_rel < track.t_s[0] - tol
    if np.any(early):
        raise InputError(
            f"AERPAW logs: {int(early.sum())} of {len(tp)} rows of {power_log} "
            f"(spanning {tp[0]:.3f}..{tp[-1]:.3f} s) start before the time span of {vehicle_log} "
            f"({veh.t[0]:.3f}..{veh.t[-1]:.3f} s, tolerance {tol:.3f} s); the power log starts "
            f"{tp[0] - veh.t[0]:+.1f} s from the vehicle log (different time zones, or a vehicle log "
            "that starts late?)")
    ok, pose = track.poses(t_rel)
    if not ok.any():
        raise InputError(
            f"AERPAW logs: no row of {power_log} (spanning {tp[0]:.3f}..{tp[-1]:.3f} s) falls in the time span "
            f"of {vehicle_log} ({veh.t[0]:.3f}..{veh.t[-1]:.3f} s, tolerance {tol:.3f} s); the power log "
            f"starts {tp[0] - veh.t[0]:+.1f} s from the vehicle log (different time zones?)")
    if not ok.all():
        notes.append(f"{int((~ok).sum())} of {len(ok)} rows of {power_log.name} come more than {tol:.1f} s after the "
                     f"last position of {vehicle_log.name} (the flight home and the landing are not logged): dropped")
    note = clock.note()
    log = FlightLog(name=name or power_log.stem.replace("_power_log", ""), t_s=t_rel[ok],
                    power_db=pw.v[ip][ok], quality_db=ql.v[iq][ok], known_s=known[ok] - t0, track=track,
                    notes=notes + veh.notes + ([note] if note else []), **{k: pose[k][ok] for k in _POSE})
    return _with_truth(log, read_sidecar(power_log), power_log)
