"""The field geometry the estimators need: an ENU frame and the rover area.

Uses :class:`search.field.Field` (the shipped AFAR 2023 field by default).
"""

from __future__ import annotations

import numpy as np

__all__ = ["field_frame_and_area", "flight_enu"]


def field_frame_and_area(field=None):
    """``(frame, rover_area, uav_area)`` of *field* (default: ``Field.load()``)."""
    if field is None:
        from search.field import Field

        field = Field.load()
    return field.frame, field.rover_area, field.uav_area


def flight_enu(frame, lat_deg, lon_deg, alt_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """UAV positions in the field's ENU frame; ``up`` is the logged altitude above take-off."""
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    e, n, _ = frame.to_enu(lat, lon, np.zeros_like(lat))
    return np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64), np.asarray(alt_m, dtype=np.float64)
