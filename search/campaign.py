"""Campaigns: every combination of strategies x rovers x profiles x seeds, run and summarised.

A campaign is a list of :class:`~search.mission.MissionConfig` (:meth:`CampaignSpec.configs`),
each flown by :func:`run_one` (the mission runner of :mod:`search.mission`, returning the record
exactly as ``foxhunt mission --json`` prints it). :func:`run_campaign` runs them in this process
(``workers=1``), on a local process pool (``concurrent.futures``, ``workers > 1``), or on a Dask
distributed cluster (``scheduler="tcp://..."`` or a ``distributed.Client``). Records come back in
the campaign's order whatever the executor, and each mission's record depends only on its
config, so the three give the same records.

:func:`summarise` builds the Table-I-style summary (the 2023 challenge paper's table): for each
strategy and profile, the fast (180 s) and final (600 s) errors per rover (mean over seeds) and
over all missions (mean, median, 90th percentile), the missing estimates and the safety
violations. :func:`plot_error_cdf` draws the error CDFs.

Rovers (:func:`parse_rovers`): ``spots`` (the field's hiding spots), ``random:N`` (N points drawn
uniformly over the rover area with ``rover_seed``), ``LAT,LON;LAT,LON;...``, or a file (one
``LAT,LON`` per line, ``#`` comments; or JSON: a list of ``[lat, lon]`` pairs or of objects with
``lat``/``lon``). Every rover must lie in the rover area.

Bounds, checked before anything flies: at most :data:`MAX_ROVERS` rovers, :data:`MAX_SEEDS` seeds
and :data:`MAX_MISSIONS` missions per campaign; ``random:N`` gives up (ConfigError) when
:data:`MAX_ROVER_MISSES` draws in a row miss a rover area that fills too little of its bounding
box. Existing field and profile files named by relative paths are shipped to the missions as
absolute paths (a Dask worker may run in another folder); the records still give the user's
profile text and the field's file stem, as ``foxhunt mission --json`` does.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from .errors import ConfigError, InputError, SearchError
from .field import Field
from .mission import MissionConfig

__all__ = [
    "CampaignMissionConfig",
    "CampaignSpec",
    "MissionFailed",
    "Rover",
    "error_stats",
    "parse_list",
    "parse_rovers",
    "parse_seeds",
    "plot_error_cdf",
    "run_campaign",
    "run_one",
    "summarise",
]


MAX_SEED = (1 << 63) - 1   # numpy's SeedSequence takes any int >= 0; the records store int64
MAX_SEEDS = 100_000        # seeds per campaign: a config list, built before anything flies
MAX_ROVERS = 100_000       # rovers per campaign (random:N, a list or a file)
MAX_MISSIONS = 1_000_000   # strategies x rovers x profiles x seeds: about 0.4 GB of configs at the bound
MAX_ROVER_MISSES = 100_000  # random:N: draws in a row outside the rover area before giving up
DASK_WORKER_WAIT_S = 60.0  # how long a campaign waits for a Dask cluster's first worker


class MissionFailed(SearchError):
    """One mission of a campaign failed; the campaign stopped (the message names the mission)."""


@dataclass(frozen=True)
class Rover:
    """A campaign rover: its label (``spot2``, ``r7``, ``p1``) and position (WGS84 degrees)."""

    label: str
    lat_deg: float
    lon_deg: float

    @property
    def spec(self) -> str:
        """What :class:`~search.mission.MissionConfig` takes as ``rover``."""
        return self.label if self.label.startswith("spot") else f"{self.lat_deg!r},{self.lon_deg!r}"


def parse_list(text: str, what: str) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]`` (no empty items, no duplicates; ConfigError otherwise)."""
    items = [x.strip() for x in str(text).split(",")]
    if not text or any(not x for x in items):
        raise ConfigError(f"--{what} {text!r}: expected a comma-separated list with no empty item")
    if len(set(items)) != len(items):
        raise ConfigError(f"--{what} {text!r}: an item is repeated")
    return items


def parse_seeds(text: str) -> list[int]:
    """Seeds: ``K`` (K seeds, 0..K-1), ``A-B`` (A..B inclusive) or ``A,B,C``."""
    t = str(text).strip()
    try:
        if "," in t:
            seeds = [int(x) for x in parse_list(t, "seeds")]
        elif "-" in t[1:]:
            a, b = (int(x) for x in t.split("-", 1))
            if b < a:
                raise ConfigError(f"--seeds {text!r}: range end below its start")
            if b - a + 1 > MAX_SEEDS:
                raise ConfigError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds per campaign")
            seeds = list(range(a, b + 1))
        else:
            k = int(t)
            if k < 1:
                raise ConfigError(f"--seeds {text!r}: need at least one seed")
            if k > MAX_SEEDS:
                raise ConfigError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds per campaign")
            seeds = list(range(k))
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"--seeds {text!r}: expected K (seeds 0..K-1), A-B or A,B,C with integers") from exc
    if any(s < 0 for s in seeds):
        raise ConfigError(f"--seeds {text!r}: seeds must be >= 0")
    if any(s > MAX_SEED for s in seeds):
        raise ConfigError(f"--seeds {text!r}: seeds must be <= {MAX_SEED} (2**63 - 1)")
    return seeds


def _rover_at(field_: Field, lat: float, lon: float, label: str, where: str) -> Rover:
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise ConfigError(f"{where}: latitude/longitude ({lat}, {lon}) out of range")
    e, n, _ = field_.to_enu(lat, lon, 0.0)
    if not field_.in_rover_area(e, n):
        raise ConfigError(f"{where}: rover ({lat:.6f}, {lon:.6f}) lies outside the rover area of field {field_.name}")
    return Rover(label, float(lat), float(lon))


def _position_key(lat: float, lon: float) -> tuple[float, float]:
    """The key the summary groups a rover's records by (see :func:`_label_of`)."""
    return round(float(lat), 9), round(float(lon), 9)


def _check_distinct(rovers: Sequence[Rover], where: str) -> None:
    """ConfigError if two rovers share a label or a position.

    The summary keys records by position, so a repeated rover would merge two rovers' errors
    under the last label (as repeated strategies, profiles and seeds are refused).
    """
    seen: dict[tuple[float, float], str] = {}
    labels: set[str] = set()
    for r in rovers:
        key = _position_key(r.lat_deg, r.lon_deg)
        if key in seen:
            raise ConfigError(f"{where}: rover {r.label} ({r.lat_deg:.6f}, {r.lon_deg:.6f}) repeats "
                              f"rover {seen[key]}")
        if r.label in labels:
            raise ConfigError(f"{where}: rover label {r.label!r} is repeated")
        seen[key] = r.label
        labels.add(r.label)


def _pair(text: str, where: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise ConfigError(f"{where}: expected LAT,LON in degrees, got {text!r}")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError as exc:
        raise ConfigError(f"{where}: expected LAT,LON in degrees, got {text!r}") from exc


def _rovers_from_file(field_: Field, path: Path) -> list[Rover]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"--rovers {path}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"--rovers {path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from exc
    out: list[Rover] = []
    if text.lstrip().startswith(("[", "{")):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"--rovers {path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
        if not isinstance(doc, list):
            raise InputError(f"--rovers {path}: expected a JSON list of [lat, lon] or {{lat, lon}}")
        for i, item in enumerate(doc):
            where = f"--rovers {path}, item #{i + 1}"
            try:
                lat, lon = (item["lat"], item["lon"]) if isinstance(item, dict) else item
                lat, lon = float(lat), float(lon)
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(f"{where}: expected [lat, lon] or {{\"lat\": .., \"lon\": ..}}") from exc
            out.append(_rover_at(field_, lat, lon, f"p{i + 1}", where))
    else:
        for lineno, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            where = f"--rovers {path}, line {lineno}"
            out.append(_rover_at(field_, *_pair(line, where), f"p{len(out) + 1}", where))
    if not out:
        raise InputError(f"--rovers {path}: no rover in the file")
    return out


def random_rovers(field_: Field, n: int, rover_seed: int) -> list[Rover]:
    """*n* rovers uniform over the rover area (rejection sampling in its box, seeded).

    ConfigError when :data:`MAX_ROVER_MISSES` draws in a row miss the area (an area that fills
    almost nothing of its bounding box would otherwise be sampled for ever).
    """
    rng = np.random.default_rng(rover_seed)
    area = field_.rover_area
    shapely.prepare(area)
    x0, y0, x1, y1 = area.bounds
    out: list[Rover] = []
    misses = 0
    while len(out) < n:
        e, nn = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if shapely.contains_xy(area, e, nn):
            c = field_.to_coordinate(e, nn, 0.0)
            out.append(Rover(f"r{len(out) + 1}", c.lat, c.lon))
            misses = 0
            continue
        misses += 1
        if misses >= MAX_ROVER_MISSES:
            box = (x1 - x0) * (y1 - y0)
            share = area.area / box if box > 0 else 0.0
            raise ConfigError(f"--rovers random:{n}: {misses} draws in a row missed the rover area of field "
                              f"{field_.name} (it fills {share:.2g} of its bounding box; {len(out)} rovers "
                              "drawn); list the rovers or give a file instead")
    return out


def parse_rovers(text: str, field_: Field, rover_seed: int = 0) -> list[Rover]:
    """The campaign's rovers from ``--rovers`` (see the module docstring); a repeated rover raises ConfigError."""
    rovers = _parse_rovers(text, field_, rover_seed)
    if len(rovers) > MAX_ROVERS:
        raise ConfigError(f"--rovers {str(text).strip()[:80]!r}: {len(rovers)} rovers; at most {MAX_ROVERS} "
                          "per campaign")
    _check_distinct(rovers, f"--rovers {str(text).strip()!r}")
    return rovers


def _parse_rovers(text: str, field_: Field, rover_seed: int) -> list[Rover]:
    t = str(text).strip()
    if not t:
        raise ConfigError("--rovers: empty")
    if t == "spots":
        if not field_.spots:
            raise ConfigError(f"--rovers spots: field {field_.name} has no hiding spots")
        return [_rover_at(field_, c.lat, c.lon, k, f"--rovers spots ({k})")
                for k, c in sorted(field_.spots.items())]
    if t.startswith("random:"):
        try:
            n = int(t.split(":", 1)[1])
        except ValueError as exc:
            raise ConfigError(f"--rovers {t!r}: expected random:N with an integer N >= 1") from exc
        if n < 1:
            raise ConfigError(f"--rovers {t!r}: expected random:N with an integer N >= 1")
        if n > MAX_ROVERS:
            raise ConfigError(f"--rovers {t!r}: at most {MAX_ROVERS} rovers per campaign")
        if isinstance(rover_seed, bool) or int(rover_seed) < 0:
            raise ConfigError(f"--rover-seed {rover_seed!r}: must be an integer >= 0")
        return random_rovers(field_, n, int(rover_seed))
    path = Path(t)
    if path.is_file():
        return _rovers_from_file(field_, path)
    if "," not in t:
        raise ConfigError(f"--rovers {t!r}: expected spots, random:N, LAT,LON;LAT,LON;... or an existing file")
    items = [x.strip() for x in t.split(";") if x.strip()]
    return [_rover_at(field_, *_pair(x, f"--rovers item #{i + 1}"), f"p{i + 1}", f"--rovers item #{i + 1}")
            for i, x in enumerate(items)]


@dataclass(frozen=True)
class CampaignMissionConfig(MissionConfig):
    """A campaign mission: a :class:`~search.mission.MissionConfig` whose profile file, when its
    ``profile`` names one, is also given as an absolute path (``profile_file``).

    The mission loads the profile from ``profile_file`` (a Dask worker may run in another folder)
    while its record keeps ``profile`` as the user wrote it.
    """

    profile_file: str | None = None


def _absolute_file(text: str | None) -> str | None:
    """*text* as an absolute path when it names an existing file here (no symlink resolved, so
    the file's stem, which the records give, is kept); otherwise *text* unchanged."""
    if text is None:
        return None
    path = Path(text)
    return str(path.absolute()) if path.is_file() else text


def _profile_file(text: str) -> str | None:
    """The absolute path of the profile file *text* names (as :func:`channel.load_profile` reads
    it), or None for a shipped profile's name (or a file that is not there)."""
    from channel import list_profiles

    path = Path(text)
    pathlike = path.suffix == ".toml" or "/" in text or "\\" in text
    if not pathlike and text in list_profiles():
        return None   # a shipped name (load_profile itself refuses a local file of that name too)
    return str(path.absolute()) if path.is_file() else None


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign flies: the product of its lists (strategies outermost, seeds innermost)."""

    strategies: Sequence[str]
    rovers: Sequence[Rover]
    profiles: Sequence[str]
    seeds: Sequence[int]
    fidelity: str = "measurement"
    field_path: str | None = None
    options: dict[str, dict[str, Any]] = field(default_factory=dict)   # per strategy
    fast_deadline_s: float | None = None
    final_deadline_s: float | None = None

    def configs(self) -> list:
        """The missions' :class:`CampaignMissionConfig` list, validated.

        At most :data:`MAX_MISSIONS` missions (ConfigError before any is built). An existing
        field file and profile files are given by absolute paths (see the module docstring).
        """
        total = len(self.strategies) * len(self.rovers) * len(self.profiles) * len(self.seeds)
        if total > MAX_MISSIONS:
            raise ConfigError(f"{len(self.strategies)} strategies x {len(self.rovers)} rovers x "
                              f"{len(self.profiles)} profiles x {len(self.seeds)} seeds = {total} missions; "
                              f"at most {MAX_MISSIONS} per campaign")
        field_path = _absolute_file(self.field_path)
        profile_files = {p: _profile_file(p) for p in self.profiles}
        extra: dict[str, float] = {}
        if self.fast_deadline_s is not None:
            extra["fast_deadline_s"] = float(self.fast_deadline_s)
        if self.final_deadline_s is not None:
            extra["final_deadline_s"] = float(self.final_deadline_s)
        # records are summarised by rover position: two rovers at one point would merge
        _check_distinct(self.rovers, "campaign rovers")
        out = []
        for s in self.strategies:
            for r in self.rovers:
                for p in self.profiles:
                    for seed in self.seeds:
                        cfg = CampaignMissionConfig(strategy=s, rover=r.spec, profile=p, seed=int(seed),
                                                    fidelity=self.fidelity, field_path=field_path,
                                                    options=dict(self.options.get(s, {})),
                                                    profile_file=profile_files[p], **extra)
                        cfg.validate()
                        out.append(cfg)
        return out


def run_one(config) -> dict:
    """Fly one mission and return its record as ``foxhunt mission --json`` prints it.

    A :class:`CampaignMissionConfig`'s profile is read from its ``profile_file`` (the record
    still gives ``profile`` as written).
    """
    from .mission import channel_link, run_mission
    from .outputs import mission_json

    profile_file = getattr(config, "profile_file", None)
    if profile_file is None:
        return mission_json(run_mission(config))

    def link(_name, rover_pose, rng, sounder):
        return channel_link(profile_file, rover_pose, rng, sounder)

    return mission_json(run_mission(config, link_factory=link))


def run_campaign(configs: Sequence, *, workers: int = 1, scheduler: Any = None,
                 progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Fly every config; the records in the order of *configs*.

    Parameters
    ----------
    configs : sequence of MissionConfig
    workers : int
        1: in this process; more: a local process pool of that size (ignored with *scheduler*).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``tcp://host:port``) or a connected client: run on that cluster.
    progress : callable, optional
        Called as ``progress(done, total)`` after each mission.
    """
    configs = list(configs)
    total = len(configs)
    results: list[dict | None] = [None] * total
    done = 0

    def finished(i: int, rec: dict) -> None:
        nonlocal done
        results[i] = rec
        done += 1
        if progress is not None:
            progress(done, total)

    def failed(i: int, exc: BaseException) -> MissionFailed:
        cfg = configs[i]
        what = str(exc) if isinstance(exc, SearchError) else f"{type(exc).__name__}: {exc}"
        return MissionFailed(f"mission {i + 1} of {total} (strategy {cfg.strategy}, rover {cfg.rover}, profile "
                             f"{cfg.profile}, seed {cfg.seed}) failed after {done} had finished; the campaign "
                             f"stopped: {what}")

    if scheduler is not None:
        _run_dask(configs, scheduler, finished, failed)
    elif workers <= 1:
        for i, cfg in enumerate(configs):
            try:
                rec = run_one(cfg)
            except Exception as exc:
                raise failed(i, exc) from exc
            finished(i, rec)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: the parent may hold threads (the progress bar's), which fork would copy mid-lock
        pool = ProcessPoolExecutor(max_workers=int(workers), mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(run_one, cfg): i for i, cfg in enumerate(configs)}
            for fut in as_completed(futures):
                try:
                    rec = fut.result()
                except Exception as exc:  # the mission's own error, or its worker died (BrokenProcessPool)
                    raise failed(futures[fut], exc) from exc
                finished(futures[fut], rec)
        finally:
            # a failure must not wait for the missions not started yet (only those running finish)
            pool.shutdown(wait=True, cancel_futures=True)
    return results  # type: ignore[return-value]


def _check_scheduler_transport(scheduler: Any) -> None:
    """Refuse an address whose transport ``distributed`` cannot make a connector for (``ucx://``
    without UCX) before any ``Client`` exists: a ``Client`` that fails that way could hang in its
    own clean-up, holding a lock, for over a minute."""
    if not isinstance(scheduler, str) or "://" not in scheduler:
        return  # "host:port" is tcp; anything else is Client's to refuse
    from distributed.comm.registry import get_backend

    scheme = scheduler.split("://", 1)[0]
    try:
        get_backend(scheme).get_connector()
    except Exception as exc:  # ValueError: unknown scheme; TypeError, ImportError: transport unavailable here
        raise ConfigError(f"--scheduler {scheduler!r}: cannot connect ({type(exc).__name__}: {exc})") from exc


def _run_dask(configs: list, scheduler: Any, finished: Callable[[int, dict], None],
              failed: Callable[[int, BaseException], SearchError]) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - distributed is a test dependency
        raise ConfigError("--scheduler needs the 'distributed' package (pip install 'foxhunt[distributed]')") from exc
    own = not isinstance(scheduler, Client)
    if own:
        _check_scheduler_transport(scheduler)
    try:
        client = Client(scheduler, timeout="5s") if own else scheduler
    except Exception as exc:  # OSError, TimeoutError, ValueError (no address), TypeError (ucx:// unavailable), ...
        raise ConfigError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from exc
    futures = []
    try:
        try:
            # a scheduler without workers would hold the missions forever, silently
            client.wait_for_workers(1, timeout=DASK_WORKER_WAIT_S)
        except TimeoutError as exc:
            raise ConfigError(f"--scheduler {scheduler!r}: no worker joined the cluster within "
                              f"{DASK_WORKER_WAIT_S:g} s") from exc
        futures = client.map(run_one, configs, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for fut in as_completed(futures):
            try:
                rec = fut.result()
            except Exception as exc:  # the mission's own error, or its worker was lost (KilledWorker)
                raise failed(index[fut.key], exc) from exc
            finished(index[fut.key], rec)
    finally:
        if futures:
            client.cancel(futures)  # after a failure, nothing more flies on the cluster
        if own:
            client.close()


def error_stats(values: Iterable[float | None]) -> dict:
    """``{"n", "missing", "mean", "median", "p90"}`` of errors in metres (``None`` = missing)."""
    vals = list(values)
    ok = np.array([v for v in vals if v is not None], dtype=np.float64)
    out: dict[str, Any] = {"n": len(vals), "missing": len(vals) - int(ok.size)}
    for key, fn in (("mean", np.mean), ("median", np.median), ("p90", lambda a: np.percentile(a, 90))):
        out[key] = round(float(fn(ok)), 3) if ok.size else None
    return out


def _label_of(rovers: Sequence[Rover]) -> Callable[[dict], str]:
    _check_distinct(rovers, "campaign summary")   # a repeated position would drop a label
    table = {_position_key(r.lat_deg, r.lon_deg): r.label for r in rovers}

    def label(rec: dict) -> str:
        return table.get(_position_key(rec["rover"]["lat"], rec["rover"]["lon"]), rec["rover"]["spot"])

    return label


def summarise(records: Sequence[dict], rovers: Sequence[Rover]) -> dict:
    """The Table-I-style summary of a campaign's records (see the module docstring).

    Returns ``{"rovers": [...], "groups": [{"strategy", "profile", "missions", "violations",
    "flagged", "fast": {"per_rover": {label: mean}, "all": stats}, "final": {...}}, ...]}``.
    """
    label = _label_of(rovers)
    groups: dict[tuple[str, str], list[dict]] = {}
    for rec in records:
        groups.setdefault((rec["strategy"], rec["profile"]), []).append(rec)
    out = []
    for (strategy, profile), recs in groups.items():
        entry: dict[str, Any] = {"strategy": strategy, "profile": profile, "missions": len(recs),
                                 "violations": int(sum(r["violations"] for r in recs)),
                                 "flagged": int(sum(bool(r["flagged"]) for r in recs)),
                                 "strategy_errors": int(sum(r.get("strategy_error") is not None for r in recs))}
        for key in ("fast", "final"):
            per: dict[str, Any] = {}
            for rv in rovers:
                errs = [r[key]["error_m"] for r in recs if label(r) == rv.label]
                if errs:
                    per[rv.label] = error_stats(errs)["mean"]
            entry[key] = {"per_rover": per, "all": error_stats(r[key]["error_m"] for r in recs)}
        out.append(entry)
    return {"rovers": [{"label": r.label, "lat": r.lat_deg, "lon": r.lon_deg} for r in rovers], "groups": out}


def plot_error_cdf(records: Sequence[dict], path: str | Path,
                   deadlines_s: tuple[float | None, float | None] = (None, None)) -> Path:
    """Save the empirical error CDFs: one panel per profile, a colour per strategy, the final
    estimate solid and the fast one dashed (a missing estimate never reaches the top; a strategy
    with no estimate at all is a line flat at 0, ``STRATEGY final: no estimates`` in the legend).

    *deadlines_s* (fast, final) are the campaign's, for the titles (None: the mission defaults).
    """
    from .strategy import FAST_DEADLINE_S, FINAL_DEADLINE_S

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    profiles = list(dict.fromkeys(r["profile"] for r in records))
    strategies = list(dict.fromkeys(r["strategy"] for r in records))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, max(1, len(profiles)), figsize=(6.5 * max(1, len(profiles)), 4.8), squeeze=False)
    for ax, profile in zip(axes[0], profiles):
        any_estimate = False
        for i, strategy in enumerate(strategies):
            recs = [r for r in records if r["profile"] == profile and r["strategy"] == strategy]
            if not recs:
                continue
            colour = colours[i % len(colours)]
            for key, style in (("final", "-"), ("fast", "--")):
                errs = np.sort([r[key]["error_m"] for r in recs if r[key]["error_m"] is not None])
                if errs.size == 0:
                    # no estimate at all: a CDF flat at 0 across the panel, named in the legend
                    ax.axhline(0.0, color=colour, linestyle=style, linewidth=2.0,
                               label=f"{strategy} {key}: no estimates")
                    continue
                any_estimate = True
                frac = np.arange(1, errs.size + 1) / len(recs)
                ax.step(np.concatenate([[0.0], errs]), np.concatenate([[0.0], frac]), where="post",
                        color=colour, linestyle=style, label=f"{strategy} {key}")
        ax.set_xscale("symlog", linthresh=10.0)
        ax.set_xlim(left=0)
        ax.set_ylim(-0.02, 1.02)   # below 0: a CDF flat at 0 (no estimates) stays visible
        ax.set_xlabel("horizontal error (m)")
        ax.set_ylabel("fraction of missions")
        ax.grid(alpha=0.3, which="both")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=2, loc="lower right")
        if not any_estimate:
            ax.text(0.5, 0.5, "no estimates", transform=ax.transAxes, ha="center")
        fast_s = FAST_DEADLINE_S if deadlines_s[0] is None else deadlines_s[0]
        final_s = FINAL_DEADLINE_S if deadlines_s[1] is None else deadlines_s[1]
        ax.set_title(f"profile {profile}: error CDF (solid final at {final_s:g} s, dashed fast at {fast_s:g} s)",
                     fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
