"""The measurement model's TOML keeps any source string (quotes, apostrophes, backslashes, non-ASCII)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from search.estimators.model import load_model

__all__: list[str] = []


@pytest.mark.parametrize("source", ["fit --flights O'Brien.csv", 'a "quoted" name', "back\\slash", "café ünïcode"])
def test_model_toml_round_trips_any_source_string(tmp_path, source):
    m = replace(load_model(), source=source)
    path = tmp_path / "m.toml"
    m.save(path)
    back = load_model(path)
    assert back.source == m.source
    assert back.tempering == m.tempering and back.level_mean_db == pytest.approx(m.level_mean_db, abs=1e-6)
