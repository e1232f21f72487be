"""Review fixes: strategy options refused when non-finite or non-integer, repeated campaign
rovers refused, and strategies handed a field without the 2023 hiding spots."""

from __future__ import annotations

import numpy as np
import pytest

from search.campaign import CampaignSpec, Rover, parse_rovers, summarise
from search.errors import ConfigError
from search.field import Field
from search.mission import MissionConfig, run_mission
from search.mission_cli import main as mission_main
from search.registry import load_strategy
from search.strategy import MeasurementRecord, Strategy

__all__: list[str] = []


@pytest.fixture(scope="module")
def field_() -> Field:
    """The shipped AFAR 2023 field (it has hiding spots)."""
    return Field.load(None)


# -- 1. strategy options ------------------------------------------------------------------
@pytest.mark.parametrize("name, options", [
    ("aerpaw", {"heading_deg": "nan"}), ("aerpaw", {"leg_m": "inf"}), ("aerpaw", {"dwell_s": "inf"}),
    ("foxhunt", {"cell_m": "nan"}), ("foxhunt", {"legs_m": "-1"}), ("foxhunt", {"outside_min_sigma_db": "nan"}),
    ("foxhunt", {"altitudes": "40,nan"}),
    ("nyu", {"kappa": "nan"}), ("nyu", {"edge_fraction": "-3"}), ("nyu", {"gp_restarts": "1.5"}),
    ("nyu", {"rss_at_0m_db": "nan"}),
    ("nyu_early", {"dwell_s": "inf"}),
    ("uga", {"hover_s": "inf"}), ("uga", {"kappa": "nan"}), ("uga", {"circle_n": "3.5"}), ("uga", {"settle_n": "nan"}),
    ("unt", {"every_s": "inf"}), ("unt", {"min_buffers": "1.5"}), ("unt", {"min_buffers": "nan"}),
])
def test_bad_strategy_options_are_refused_by_name(field_: Field, name: str, options: dict[str, str]) -> None:
    """A non-finite, non-integer or out-of-range option raises ConfigError naming it."""
    cls = load_strategy(name)
    (key,) = options
    with pytest.raises(ConfigError, match=key):
        cls(field_, np.random.default_rng(0), **options)


@pytest.mark.parametrize("name, options", [
    ("nyu", {"gp_restarts": "2", "edge_fraction": "0"}), ("uga", {"circle_n": "12.0"}),
    ("unt", {"min_buffers": "2"}), ("aerpaw", {"heading_deg": "-90"}), ("foxhunt", {"legs_m": "-1,60"}),
])
def test_good_strategy_options_still_pass(field_: Field, name: str, options: dict[str, str]) -> None:
    """Whole numbers written as floats, a zero fraction and a partly positive leg list are fine."""
    load_strategy(name)(field_, np.random.default_rng(0), **options)


def test_cli_refuses_a_nan_option_before_the_mission(capsys: pytest.CaptureFixture[str]) -> None:
    """``--option heading_deg=nan`` exits 2 (it used to fly and record a strategy_error)."""
    rc = mission_main(["--strategy", "aerpaw", "--rover", "spot1", "--fidelity", "measurement",
                       "--option", "heading_deg=nan", "--max-seconds", "30", "--no-progress"])
    assert rc == 2
    assert "heading_deg" in capsys.readouterr().err


# -- 2. repeated campaign rovers ----------------------------------------------------------
def test_repeated_explicit_rovers_are_refused(field_: Field) -> None:
    """Two ``--rovers`` points at one position would merge in the summary."""
    c = field_.spots["spot1"]
    with pytest.raises(ConfigError, match="repeat"):
        parse_rovers(f"{c.lat},{c.lon};{c.lat},{c.lon}", field_)


def test_a_point_equal_to_a_spot_is_refused_by_the_spec(field_: Field) -> None:
    """A spec whose explicit point equals a spot refuses to build its configs."""
    c = field_.spots["spot1"]
    spec = CampaignSpec(strategies=["aerpaw"], rovers=[Rover("spot1", c.lat, c.lon), Rover("p1", c.lat, c.lon)],
                        profiles=["twin2023"], seeds=[0])
    with pytest.raises(ConfigError, match="repeat"):
        spec.configs()


def test_summary_refuses_rovers_that_would_merge() -> None:
    """summarise used to key by position and keep only the last label (p1 vanished)."""
    def rec(e: float) -> dict:
        return {"strategy": "s", "profile": "p", "violations": 0, "flagged": False,
                "rover": {"lat": 35.729, "lon": -78.698, "spot": "custom"},
                "fast": {"error_m": e}, "final": {"error_m": e}}

    rovers = [Rover("p1", 35.729, -78.698), Rover("p2", 35.729, -78.698)]
    with pytest.raises(ConfigError, match="repeat"):
        summarise([rec(10.0), rec(30.0)], rovers)


def test_distinct_rovers_still_parse(field_: Field) -> None:
    """The spots and distinct explicit points are unaffected."""
    assert len(parse_rovers("spots", field_)) == len(field_.spots)
    a, b = field_.spots["spot1"], field_.spots["spot2"]
    assert [r.label for r in parse_rovers(f"{a.lat},{a.lon};{b.lat},{b.lon}", field_)] == ["p1", "p2"]


# -- 3. strategies do not see the hiding spots --------------------------------------------
class _SpotPeeker(Strategy):
    """Records the spots of every field it is handed, then lands at once (a short mission)."""

    name = "spot_peeker"
    seen: list[dict] = []

    def __init__(self, field, rng: np.random.Generator, **options) -> None:
        super().__init__(field, rng, **options)
        type(self).seen.append(dict(field.spots))

    def on_measurement(self, m: MeasurementRecord) -> None:
        if len(type(self).seen) < 4:   # a few records are enough
            type(self).seen.append(dict(m.field.spots))

    async def run(self, drone, mission) -> None:
        type(self).seen.append(dict(mission.field.spots))
        await drone.takeoff(25)
        mission.report_estimate(drone.position.lat, drone.position.lon, 100.0)


def test_strategies_get_a_field_without_the_spots(field_: Field) -> None:
    """Constructor, mission context and measurement records all carry ``spots == {}``."""
    assert field_.spots   # the shipped field has them: the test would be vacuous otherwise
    _SpotPeeker.seen = []
    cfg = MissionConfig(strategy="spot_peeker", rover="spot1", seed=0, fidelity="measurement", profile="twin2023")
    result = run_mission(cfg, strategy_cls=_SpotPeeker)
    assert len(_SpotPeeker.seen) >= 3
    assert all(s == {} for s in _SpotPeeker.seen)
    # the mission itself still resolves and scores the spot rover
    assert result.record["rover"]["spot"] == "spot1"
