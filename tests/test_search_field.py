"""The search field (GeoJSON, shapely, ENU) and the aerpawlib-shaped geometry types."""

from __future__ import annotations

import json
import math

import pytest

from search.errors import InputError
from search.field import DEFAULT_FIELD_PATH, Field
from search.geo import Coordinate, VectorNED


@pytest.fixture(scope="module")
def afar() -> Field:
    return Field.load()


def test_default_field_is_the_afar_2023_field(afar):
    assert afar.name == "afar2023_field"
    assert (afar.min_alt_m, afar.max_alt_m, afar.max_speed_mps) == (20.0, 110.0, 10.0)
    assert sorted(afar.spots) == ["spot1", "spot2", "spot3"]
    # home is the ENU origin
    assert afar.to_enu(afar.home.lat, afar.home.lon) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    # sizes from the data README: UAV area ~300 m E-W x ~270 m N-S, rover area ~280 x 285 m
    minx, miny, maxx, maxy = afar.uav_area.bounds
    assert maxx - minx == pytest.approx(300, abs=3) and maxy - miny == pytest.approx(270, abs=3)
    minx, miny, maxx, maxy = afar.rover_area.bounds
    assert maxx - minx == pytest.approx(280, abs=3) and maxy - miny == pytest.approx(285, abs=3)
    # the rover area reaches ~111 m north of the UAV area
    assert afar.rover_area.bounds[3] - afar.uav_area.bounds[3] == pytest.approx(111, abs=2)


def test_spots_lie_where_the_readme_says(afar):
    for key in ("spot1", "spot2", "spot3"):
        e, n, _ = afar.coordinate_to_enu(afar.spots[key])
        assert afar.in_rover_area(e, n)
    e, n, _ = afar.coordinate_to_enu(afar.spot("spot_3"))
    assert not afar.in_uav_area(e, n)          # spot 3 is outside the UAV area
    assert afar.spot("2") == afar.spots["spot2"]
    with pytest.raises(InputError, match="no hiding spot 'spot9'"):
        afar.spot("spot9")


def test_home_on_the_fence_is_inside_with_tolerance(afar):
    assert not afar.in_uav_area(0.0, 0.0)
    assert afar.in_uav_area(0.0, 0.0, tolerance_m=1.0)


def test_enu_round_trip(afar):
    c = afar.to_coordinate(-120.5, 87.25, 30.0)
    assert afar.coordinate_to_enu(c) == pytest.approx((-120.5, 87.25, 30.0), abs=1e-6)


def _doc() -> dict:
    return json.loads(DEFAULT_FIELD_PATH.read_text())


def test_user_field_round_trips(tmp_path):
    doc = _doc()
    doc["features"][0]["properties"]["max_alt_m"] = 60
    path = tmp_path / "mine.geojson"
    path.write_text(json.dumps(doc))
    f = Field.load(path)
    assert f.name == "mine" and f.max_alt_m == 60.0 and f.source == str(path)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["features"].pop(0), "missing required feature 'uav_area'"),
    (lambda d: d["features"][2].update(geometry={"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]}),
     "feature 'home': expected a Point"),
    (lambda d: d["features"][0].update(geometry={"type": "Polygon",
                                                 "coordinates": [[[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]]]}),
     "feature 'uav_area': invalid polygon"),
    (lambda d: d["features"][1].update(geometry={"type": "Polygon", "coordinates": "nope"}),
     "feature 'rover_area': malformed geometry"),
    (lambda d: d["features"][0]["properties"].update(min_alt_m="low"), "properties.min_alt_m='low'"),
    (lambda d: d["features"][3]["properties"].pop("name"), "feature #3: missing properties.name"),
    (lambda d: d.update(type="Feature"), "expected a GeoJSON FeatureCollection"),
])
def test_broken_geojson_names_file_and_feature(tmp_path, mutate, message):
    doc = _doc()
    mutate(doc)
    path = tmp_path / "broken.geojson"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as info:
        Field.load(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_unreadable_and_non_json_files(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        Field.load(tmp_path / "absent.geojson")
    bad = tmp_path / "bad.geojson"
    bad.write_text('{"type": "FeatureCollection",\n "features": [oops]}')
    with pytest.raises(InputError, match=r"not valid JSON \(line 2"):
        Field.load(bad)


# ---- Coordinate / VectorNED ---------------------------------------------------------------

def test_coordinate_distances_match_independent_geodesy():
    # distances from aerpawlib's own test pair (116 m ground, 153 m 3-D with a 100 m climb)
    a = Coordinate(35.771634, -78.674109)
    b = Coordinate(35.770772, -78.674825, 100)
    assert round(a.ground_distance(b)) == 115      # ellipsoidal ENU; aerpawlib's spherical shortcut says 116
    assert round(a.distance(b)) == 153
    # the true bearing (aerpawlib's unscaled-degree formula gives ~220 here)
    assert a.bearing(b) == pytest.approx(214.1, abs=0.1)


@pytest.mark.parametrize("vec, bearing", [(VectorNED(100, 0), 0), (VectorNED(0, 100), 90),
                                          (VectorNED(-100, 0), 180), (VectorNED(0, -100), 270)])
def test_coordinate_plus_vector(vec, bearing):
    a = Coordinate(35.7273679, -78.6962142, 30)
    b = a + vec
    assert a.bearing(b) == pytest.approx(bearing, abs=1e-3) or a.bearing(b) == pytest.approx(bearing + 360, abs=1e-3)
    assert a.ground_distance(b) == pytest.approx(100.0, abs=1e-3)
    assert b.alt == 30
    d = b - a
    assert (d.north, d.east, d.down) == pytest.approx((vec.north, vec.east, 0.0), abs=1e-3)
    assert (b - vec).ground_distance(a) == pytest.approx(0.0, abs=0.01)   # mm-level: the local frames differ


def test_vector_helpers():
    v = VectorNED(3, 4, 12)
    assert v.hypot() == 13 and v.hypot(ignore_down=True) == 5
    assert v.norm().hypot() == pytest.approx(1.0)
    w = VectorNED(1, 0).rotate_by_angle(90)        # counter-clockwise from above: north -> west
    assert (w.north, w.east) == pytest.approx((0.0, -1.0))
    assert VectorNED(0, 2).heading_deg() == pytest.approx(90.0)
    assert (2 * v - v) == v and -v == VectorNED(-3, -4, -12)
    assert math.isclose((v + VectorNED(1, 1, 1)).down, 13)


def test_closed_form_enu_to_geodetic_matches_pymap3d(rng):
    import pymap3d

    from search.geo import enu_to_geodetic

    for _ in range(200):
        e, n, u = rng.uniform(-3000, 3000), rng.uniform(-3000, 3000), rng.uniform(-50, 500)
        lat0, lon0, h0 = rng.uniform(-80, 80), rng.uniform(-180, 180), rng.uniform(-100, 1000)
        ref = pymap3d.enu2geodetic(e, n, u, lat0, lon0, h0)
        got = enu_to_geodetic(e, n, u, lat0, lon0, h0)
        assert got[0] == pytest.approx(float(ref[0]), abs=1e-9)      # 1e-9 deg ~ 0.1 mm
        assert got[1] == pytest.approx(float(ref[1]), abs=1e-9)
        assert got[2] == pytest.approx(float(ref[2]), abs=1e-4)
