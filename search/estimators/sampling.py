"""Measurement windows and geometry helpers shared by the baseline strategies."""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.ops

from search.errors import ConfigError

__all__ = ["Sampler", "parse_options", "clamp_to_area", "rect_bounds", "best_row"]


class Sampler:
    """Collects (t, e, n, u, power, quality) rows while open; optionally decimated to ``every_s``."""

    def __init__(self, every_s: float = 0.0) -> None:
        self.every_s = every_s
        self.rows: list[tuple[float, float, float, float, float, float]] | None = None
        self._next_t = -math.inf

    def open(self) -> None:
        self.rows = []
        self._next_t = -math.inf

    def close(self) -> list[tuple[float, float, float, float, float, float]]:
        rows, self.rows = self.rows or [], None
        return rows

    def add(self, m) -> None:
        if self.rows is None:
            return
        if self.every_s > 0:
            if m.t_s < self._next_t - 1e-9:
                return
            self._next_t = m.t_s + self.every_s
        self.rows.append((m.t_s, m.east_m, m.north_m, m.up_m, m.power_db, m.quality_db))


def parse_options(name: str, options: dict, defaults: dict[str, float],
                  integers: tuple[str, ...] | frozenset[str] = ()) -> dict[str, float]:
    """Numeric options with defaults; unknown keys, non-numbers and non-finite values raise ConfigError.

    Options named in *integers* must also be whole numbers (they stay floats in the result).
    """
    unknown = set(options) - set(defaults)
    if unknown:
        raise ConfigError(f"{name} strategy: unknown option(s) {', '.join(sorted(unknown))} "
                          f"(known: {', '.join(defaults)})")
    out = {}
    for k, d in defaults.items():
        try:
            out[k] = float(options.get(k, d))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name} strategy: option {k}={options[k]!r} is not a number") from exc
        # nan slips through every `not x > 0` style range check and inf through most
        if not math.isfinite(out[k]):
            raise ConfigError(f"{name} strategy: option {k}={options.get(k, d)!r} is not a finite number")
        if k in integers and out[k] != int(out[k]):
            raise ConfigError(f"{name} strategy: option {k}={options.get(k, d)!r} is not a whole number")
    return out


def clamp_to_area(area, e: float, n: float, margin_m: float = 3.0) -> tuple[float, float]:
    """The point itself if inside ``area`` shrunk by *margin_m*, else the nearest point of it."""
    inner = area.buffer(-margin_m)
    p = shapely.Point(e, n)
    if inner.covers(p):
        return e, n
    q = shapely.ops.nearest_points(inner, p)[0]
    return float(q.x), float(q.y)


def rect_bounds(area) -> tuple[float, float, float, float]:
    """Bounding box (xmin, ymin, xmax, ymax) of an area."""
    return tuple(float(v) for v in area.bounds)  # type: ignore[return-value]


def best_row(rows) -> tuple[float, float, float] | None:
    """(e, n, power) of the strongest row, or None."""
    if not rows:
        return None
    a = np.asarray(rows)
    k = int(np.argmax(a[:, 4]))
    return float(a[k, 1]), float(a[k, 2]), float(a[k, 4])
