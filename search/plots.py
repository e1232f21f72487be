"""Mission plots (matplotlib, Agg): the map of the search and the error against time.

* :func:`plot_mission`: the field (UAV area, rover area), the strategy's map/posterior when it
  exposes one (:meth:`~search.strategy.Strategy.posterior_map`), the path coloured by power, the
  home point, the rover, and both estimates with their 90 % circles. With ``with_error=True``
  (the ``--plot`` default) the error-against-time panel is drawn beside it.
* :func:`plot_error`: the horizontal error of the latest estimate against the search clock, with
  the 3-minute (fast estimate) line, like the challenge paper's figure.

Both return the path actually written. As with matplotlib's ``savefig``, the format comes from
the name's extension, and a name without one (``plot``, ``plot.``, or a folder's name) gets the
default format's extension appended (``plot.png``): that file is written and returned, never
the name as given. An extension matplotlib cannot write raises ``ValueError``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon as PolygonPatch  # noqa: E402

from .mission import MissionResult  # noqa: E402

__all__ = ["plot_mission", "plot_error", "error_series", "output_path"]


def output_path(path: str | Path) -> Path:
    """The file ``savefig(path)`` writes: *path*, or with no extension, *path* plus ``.png``
    (:rc:`savefig.format`), after stripping trailing dots, as matplotlib does."""
    name = os.fspath(path)
    if os.path.splitext(name)[1][1:]:
        return Path(name)
    return Path(name.rstrip(".") + "." + str(plt.rcParams["savefig.format"]))


def error_series(result: MissionResult) -> tuple[np.ndarray, np.ndarray]:
    """Search times of the estimates and the horizontal error of each (metres)."""
    f = result.field
    re_, rn, _ = f.coordinate_to_enu(result.rover)
    times, errors = [], []
    for est in result.estimates:
        e, n, _ = f.to_enu(est.lat_deg, est.lon_deg, 0.0)
        times.append(est.t_s)
        errors.append(math.hypot(e - re_, n - rn))
    return np.asarray(times, dtype=float), np.asarray(errors, dtype=float)


def _draw_map(ax, result: MissionResult) -> None:
    f = result.field
    rec = result.record
    post = result.strategy.posterior_map() if result.strategy is not None else None
    if post is not None:
        mesh = ax.pcolormesh(post.east_m, post.north_m, post.values, shading="auto", cmap="Greys", alpha=0.55,
                             zorder=0)
        plt.colorbar(mesh, ax=ax, fraction=0.04, pad=0.12).set_label(post.label)
    for poly, colour, label in ((f.rover_area, "tab:orange", "rover area"), (f.uav_area, "tab:blue", "UAV area")):
        ax.add_patch(PolygonPatch(np.asarray(poly.exterior.coords), closed=True, fill=False, edgecolor=colour,
                                  linewidth=1.5, linestyle="--" if label == "rover area" else "-", label=label))
    a = result.log.arrays()
    if a["east_m"].size:
        power = a["power_db"]
        sc = ax.scatter(a["east_m"], a["north_m"], c=power, s=3, cmap="viridis", zorder=2,
                        vmin=np.nanpercentile(power, 2), vmax=np.nanpercentile(power, 98))
        plt.colorbar(sc, ax=ax, fraction=0.04, pad=0.01).set_label("power (dB)")
    ax.plot(0, 0, marker="^", color="k", markersize=8, linestyle="none", label="home", zorder=3)
    re_, rn, _ = f.coordinate_to_enu(result.rover)
    ax.plot(re_, rn, marker="*", color="red", markersize=15, linestyle="none", label="rover", zorder=4)
    for key, colour in (("fast", "magenta"), ("final", "cyan")):
        est = rec[key]
        if est.get("missing", True):
            continue
        e, n, _ = f.to_enu(est["lat"], est["lon"], 0.0)
        ax.plot(e, n, marker="X", color=colour, markeredgecolor="k", markersize=11, linestyle="none", zorder=5,
                label=f"{key} estimate ({est['error_m']:.0f} m)")
        if est.get("radius90_m"):
            ax.add_patch(Circle((e, n), est["radius90_m"], fill=False, edgecolor=colour, linewidth=1.2, zorder=5))
    minx, miny, maxx, maxy = f.uav_area.union(f.rover_area).bounds
    pad = 25.0
    ax.set_xlim(minx - pad, maxx + pad)
    ax.set_ylim(miny - pad, maxy + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("east of home (m)")
    ax.set_ylabel("north of home (m)")
    flag = f", {rec['violations']} safety violation(s)" if rec["violations"] else ""
    ax.set_title(f"{rec['strategy']} | {rec['profile']} | {rec['fidelity']} | seed {rec['seed']} | "
                 f"rover {rec['rover']['spot']}{flag}", fontsize=9)
    ax.legend(loc="lower left", fontsize=7, framealpha=0.8)


def _draw_error(ax, result: MissionResult) -> None:
    rec = result.record
    # a record from before the deadlines were recorded ran the challenge's 180 s / 600 s
    deadlines = rec.get("deadlines_s") or {"fast": 180.0, "final": 600.0}
    fast_s, final_s = float(deadlines["fast"]), float(deadlines["final"])
    t, err = error_series(result)
    if t.size:
        t_ext = np.append(t, max(t[-1], final_s))
        e_ext = np.append(err, err[-1])
        ax.step(t_ext, e_ext, where="post", color="tab:blue", label="error of the latest estimate")
    ax.axvline(fast_s, color="k", linestyle="--", linewidth=1, label=f"{fast_s:g} s (fast estimate)")
    for key, colour, at in (("fast", "magenta", fast_s), ("final", "cyan", final_s)):
        if not rec[key].get("missing", True):
            ax.plot(at, rec[key]["error_m"], marker="X", color=colour, markeredgecolor="k", markersize=10,
                    linestyle="none", label=f"{key}: {rec[key]['error_m']:.1f} m")
    ax.set_xlim(0, final_s * 61.0 / 60.0)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("search time (s)")
    ax.set_ylabel("horizontal error (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("estimate error against time", fontsize=9)


def plot_mission(result: MissionResult, path: str | Path, *, with_error: bool = True) -> Path:
    """Save the map (and, by default, the error panel beside it) as a PNG at *path*; return the
    path written (:func:`output_path`: ``x.png`` for ``x``)."""
    path = output_path(path)
    if with_error:
        fig, (ax_map, ax_err) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.4, 1]})
        _draw_map(ax_map, result)
        _draw_error(ax_err, result)
    else:
        fig, ax_map = plt.subplots(figsize=(8, 7))
        _draw_map(ax_map, result)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_error(result: MissionResult, path: str | Path) -> Path:
    """Save the error-against-time figure as a PNG at *path*; return the path written
    (:func:`output_path`)."""
    path = output_path(path)
    fig, ax = plt.subplots(figsize=(7, 4))
    _draw_error(ax, result)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
