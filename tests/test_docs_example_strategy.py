"""The example strategy of ``docs/examples/centroid_sweep.py`` runs as the README says.

A researcher starts a strategy of their own from it, loaded by ``module:Class``: the README's
command (with ``PYTHONPATH=docs/examples``) flies a full mission in a separate process without
a violation and reports both estimates; its options are checked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from search.errors import ConfigError
from search.field import Field

__all__: list[str] = []

EXAMPLES = Path(__file__).resolve().parent.parent / "docs" / "examples"


def test_the_readme_command_flies_the_example_without_violations():
    env = {**os.environ, "PYTHONPATH": str(EXAMPLES) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-m", "search", "mission", "--strategy", "centroid_sweep:CentroidSweep",
                          "--fidelity", "measurement", "--json"], capture_output=True, text=True, env=env,
                         timeout=300, check=True)
    rec = json.loads(out.stdout)
    assert rec["strategy_class"] == "centroid_sweep:CentroidSweep" and rec["strategy_error"] is None
    assert rec["violations"] == 0
    for key in ("fast", "final"):
        assert not rec[key]["missing"] and rec[key]["t_s"] <= rec["deadlines_s"][key]
    # a full sweep passes over every hiding spot: the final centroid is in the right part of the field
    assert rec["final"]["error_m"] < 60.0, rec["final"]


@pytest.mark.parametrize("options, message", [
    ({"lane": "40"}, "unknown option"),
    ({"lane_m": "wide"}, "lane_m='wide' is not a number"),
    ({"top_fraction": "2"}, "top_fraction <= 1"),
    ({"alt_m": "500"}, "alt_m=500.0 outside 20-110 m"),
])
def test_the_example_checks_its_options(monkeypatch, options, message):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    from centroid_sweep import CentroidSweep

    with pytest.raises(ConfigError, match=message):
        CentroidSweep(Field.load(), np.random.default_rng(0), **options)
