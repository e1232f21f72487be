"""The search field: where the UAV may fly, where the rover may hide, home and the hiding spots.

A field is a GeoJSON ``FeatureCollection`` (lon/lat, WGS84) with these features, found by their
``properties.name``:

* ``uav_area`` (Polygon, required): the UAV geofence. Optional properties ``min_alt_m`` (20),
  ``max_alt_m`` (110) and ``max_speed_mps`` (10) set the flight limits;
* ``rover_area`` (Polygon, required): where the rover may be (it may extend past ``uav_area``);
* ``home`` (Point, required): the take-off point and the origin of the local ENU frame;
* ``spot_1``, ``spot_2``, ... (Points, optional): named hiding spots, reachable as ``spot1``...

The AFAR 2023 field (Lake Wheeler, NC) ships with the package and is the default
(:meth:`Field.load` with no path). Areas are shapely polygons in local east/north metres around
``home`` (``frame`` is the :class:`channel.geometry.EnuFrame` that converts); the ground is taken as
flat at the home point's height, altitudes are metres above home.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import shapely
from shapely.geometry import Point, Polygon, shape
from shapely.validation import explain_validity

from channel.geometry import EnuFrame

from .errors import InputError
from .geo import Coordinate, enu_to_geodetic

__all__ = ["DEFAULT_FIELD_PATH", "Field"]

DEFAULT_FIELD_PATH = Path(__file__).resolve().parent / "data" / "afar2023_field.geojson"

_SPOT_NAME = re.compile(r"^spot_?(\w+)$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class Field:
    """A loaded search field (see the module docstring for the GeoJSON layout).

    Attributes
    ----------
    name : str
        The file's stem (``afar2023_field`` for the default).
    source : str
        The path the field was read from.
    home : Coordinate
        Take-off point (``alt=0``); origin of ``frame``.
    frame : channel.geometry.EnuFrame
        Local east/north/up frame at ``home``.
    uav_area, rover_area : shapely.geometry.Polygon
        The two areas in ENU metres (x = east, y = north).
    uav_area_lonlat, rover_area_lonlat : shapely.geometry.Polygon
        The same areas in lon/lat degrees, as in the file.
    spots : dict[str, Coordinate]
        Named hiding spots, keys ``spot1``, ``spot2``... (from ``spot_1``...).
    min_alt_m, max_alt_m : float
        Allowed flight altitudes above home (20 and 110 m for AFAR).
    max_speed_mps : float
        Speed limit (10 m/s for AFAR).
    """

    name: str
    source: str
    home: Coordinate
    frame: EnuFrame
    uav_area: Polygon
    rover_area: Polygon
    uav_area_lonlat: Polygon
    rover_area_lonlat: Polygon
    spots: dict[str, Coordinate] = field(default_factory=dict)
    min_alt_m: float = 20.0
    max_alt_m: float = 110.0
    max_speed_mps: float = 10.0

    # ---- loading --------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> Field:
        """Read a field from a GeoJSON file (default: the shipped AFAR 2023 field).

        Raises
        ------
        search.errors.InputError
            The file is missing, is not UTF-8 text (a binary file), is not JSON, or lacks/has a
            malformed required feature; the message names the file and the feature.
        """
        src = Path(path) if path is not None else DEFAULT_FIELD_PATH
        try:
            text = src.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(f"field file {src}: cannot read ({exc.strerror or exc})") from exc
        except UnicodeDecodeError as exc:
            raise InputError(f"field file {src}: not UTF-8 text (byte {exc.start}: {exc.reason}); "
                             "expected a GeoJSON file") from exc
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"field file {src}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
        return cls.from_geojson(doc, source=str(src), name=src.stem)

    @classmethod
    def from_geojson(cls, doc: dict, *, source: str = "<geojson>", name: str = "field") -> Field:
        """Build a field from an already parsed GeoJSON ``FeatureCollection`` dict."""
        if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection" or not isinstance(doc.get("features"), list):
            raise InputError(f"field file {source}: expected a GeoJSON FeatureCollection with a 'features' list")
        features: dict[str, tuple[object, dict]] = {}
        for i, feat in enumerate(doc["features"]):
            where = f"field file {source}, feature #{i}"
            if not isinstance(feat, dict) or feat.get("type") != "Feature":
                raise InputError(f"{where}: not a GeoJSON Feature")
            props = feat.get("properties") or {}
            fname = props.get("name") if isinstance(props, dict) else None
            if not isinstance(fname, str) or not fname:
                raise InputError(f"{where}: missing properties.name")
            if fname in features:
                raise InputError(f"{where}: duplicate feature name {fname!r}")
            try:
                geom = shape(feat.get("geometry"))
            except Exception as exc:  # shapely raises several types for bad geometry dicts
                raise InputError(f"field file {source}, feature {fname!r}: malformed geometry ({exc})") from exc
            features[fname] = (geom, props)

        def need(fname: str, kind: str):
            if fname not in features:
                raise InputError(f"field file {source}: missing required feature {fname!r} ({kind})")
            geom, props = features[fname]
            if geom.geom_type != kind:
                raise InputError(f"field file {source}, feature {fname!r}: expected a {kind}, got {geom.geom_type}")
            if kind == "Polygon":
                if not geom.is_empty and not geom.is_valid:
                    raise InputError(f"field file {source}, feature {fname!r}: invalid polygon ({explain_validity(geom)})")
                if geom.is_empty or geom.area <= 0:
                    raise InputError(f"field file {source}, feature {fname!r}: empty polygon")
            if not all(-180.0 <= x <= 180.0 and -90.0 <= y <= 90.0 for x, y in _coords(geom)):
                raise InputError(f"field file {source}, feature {fname!r}: coordinates must be lon/lat degrees")
            return geom, props

        uav_ll, uav_props = need("uav_area", "Polygon")
        rover_ll, _ = need("rover_area", "Polygon")
        home_pt, _ = need("home", "Point")
        home = Coordinate(float(home_pt.y), float(home_pt.x), 0.0)
        frame = EnuFrame(home.lat, home.lon, 0.0)

        def limit(key: str, default: float) -> float:
            value = uav_props.get(key, default)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value == value:
                raise InputError(f"field file {source}, feature 'uav_area': properties.{key}={value!r} is not a number")
            try:
                x = float(value)
            except OverflowError:  # a JSON integer too large for a float
                x = math.inf
            if not math.isfinite(x):   # JSON Infinity: no speed limit / ceiling is not a limit
                raise InputError(f"field file {source}, feature 'uav_area': properties.{key}={value!r} "
                                 "is not a finite number")
            return x

        min_alt_m, max_alt_m = limit("min_alt_m", 20.0), limit("max_alt_m", 110.0)
        max_speed_mps = limit("max_speed_mps", 10.0)
        if not 0.0 <= min_alt_m < max_alt_m:
            raise InputError(f"field file {source}, feature 'uav_area': need 0 <= min_alt_m < max_alt_m, got {min_alt_m}, {max_alt_m}")
        if max_speed_mps <= 0:
            raise InputError(f"field file {source}, feature 'uav_area': max_speed_mps must be > 0")

        spots: dict[str, Coordinate] = {}
        for fname, (geom, _) in features.items():
            match = _SPOT_NAME.match(fname)
            if match and geom.geom_type == "Point":
                # stored under the name Field.spot looks up (lower case, no underscores)
                key = f"spot{match.group(1)}".lower().replace("_", "")
                if key in spots:
                    raise InputError(f"field file {source}: two hiding spots are both named {key!r}")
                spots[key] = Coordinate(float(geom.y), float(geom.x), 0.0)

        return cls(
            name=name, source=source, home=home, frame=frame,
            uav_area=_to_enu_polygon(uav_ll, frame), rover_area=_to_enu_polygon(rover_ll, frame),
            uav_area_lonlat=uav_ll, rover_area_lonlat=rover_ll, spots=spots,
            min_alt_m=min_alt_m, max_alt_m=max_alt_m, max_speed_mps=max_speed_mps,
        )

    # ---- conversions ----------------------------------------------------------------------
    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> tuple[float, float, float]:
        """East, north, up metres of a geodetic point (``alt_m`` above home)."""
        e, n, u = self.frame.to_enu(lat_deg, lon_deg, alt_m)
        return float(e), float(n), float(u)

    def coordinate_to_enu(self, c: Coordinate) -> tuple[float, float, float]:
        """East, north, up metres of a :class:`Coordinate`."""
        return self.to_enu(c.lat, c.lon, c.alt)

    def to_coordinate(self, east_m: float, north_m: float, up_m: float = 0.0) -> Coordinate:
        """The :class:`Coordinate` of a local ENU point (closed form, a few microseconds;
        agrees with ``frame.to_geodetic`` to well under a millimetre).

        ``coordinate_to_enu(to_coordinate(e, n, u))`` returns *u* only to ~1e-9 m (the two
        conversions differ in round-off), so limits such as the 20 m floor are compared with a
        tolerance (:data:`search.safety.ALT_TOLERANCE_M`), never exactly.
        """
        f = self.frame
        lat, lon, h = enu_to_geodetic(float(east_m), float(north_m), float(up_m), f.lat0_deg, f.lon0_deg, f.h0_m)
        return Coordinate(lat, lon, h)

    # ---- queries --------------------------------------------------------------------------
    def in_uav_area(self, east_m: float, north_m: float, *, tolerance_m: float = 0.0) -> bool:
        """Whether a local point lies in the UAV area (grown by *tolerance_m*)."""
        area = self.uav_area if tolerance_m <= 0 else self.uav_area.buffer(tolerance_m)
        return bool(area.covers(Point(east_m, north_m)))

    def in_rover_area(self, east_m: float, north_m: float) -> bool:
        """Whether a local point lies in the rover area."""
        return bool(self.rover_area.covers(Point(east_m, north_m)))

    def spot_key(self, key: str) -> str:
        """The normalised name of a hiding spot (``spot2`` for ``spot2``, ``Spot_2`` or ``2``).

        Raises
        ------
        search.errors.InputError
            No such spot in this field (the message lists the spots it has).
        """
        norm = str(key).strip().lower().replace("_", "")
        if not norm.startswith("spot"):
            norm = "spot" + norm
        if norm not in self.spots:
            raise InputError(f"field {self.name}: no hiding spot {key!r} (has {', '.join(sorted(self.spots)) or 'none'})")
        return norm

    def spot(self, key: str) -> Coordinate:
        """A hiding spot by name: ``spot2``, ``spot_2`` or ``2`` (see :meth:`spot_key`).

        Raises
        ------
        search.errors.InputError
            No such spot in this field (the message lists the spots it has).
        """
        return self.spots[self.spot_key(key)]


def _coords(geom) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in shapely.get_coordinates(geom)]


def _to_enu_polygon(poly_lonlat: Polygon, frame: EnuFrame) -> Polygon:
    def ring(coords) -> list[tuple[float, float]]:
        out = []
        for lon, lat in coords:
            e, n, _ = frame.to_enu(lat, lon, 0.0)
            out.append((float(e), float(n)))
        return out

    return Polygon(ring(poly_lonlat.exterior.coords), [ring(r.coords) for r in poly_lonlat.interiors])
