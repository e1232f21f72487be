"""The foxhunt strategy on fields other than the default one (found in review, 2026-12-18).

Before: on an L-shaped UAV area a leg end inside the fence could lie across the notch, and the
planner asked for it again every second (521 violations); on a 30 m field no leg fitted and the
fallback goto to where the UAV already was spun without time passing (VirtualTimeError); on a
20-20.5 m altitude band every leg was put a metre inside each limit, below the floor (581).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from search.cli import main

FIELDS = Path(__file__).parent / "data" / "fields"


def _mission(capsys, field: str, rover: str, seed: int, *extra: str) -> dict:
    rc = main(["mission", "--strategy", "foxhunt", "--field", str(FIELDS / field), f"--rover={rover}",
               "--fidelity", "measurement", "--seed", str(seed), "--max-seconds", "120", "--json",
               "--no-progress", *extra])
    assert rc == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("field, rover, seed, extra", [
    ("lshape.geojson", "35.7293958,-78.6970432", 1, ()),          # rover in the notch, outside the UAV area
    ("tiny30m.geojson", "35.7275031,-78.6963800", 0, ()),         # no 40 m leg fits
    ("band20to20p5.geojson", "35.7289902,-78.6984248", 0, ("--option", "alt_m=20.2")),
])
def test_foxhunt_flies_odd_fields_without_violations_or_errors(capsys, field, rover, seed, extra):
    rec = _mission(capsys, field, rover, seed, *extra)
    assert rec["violations"] == 0, rec["violation_log"][:3]
    assert rec["strategy_error"] is None
    assert rec["fast"] is not None and rec["fast"]["error_m"] is not None
