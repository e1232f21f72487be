"""``python -m sounder.figures``: the level sweep behind the README's figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sounder.figures import level_sweep, main


def test_level_sweep_reads_37_8_minus_a_in_both_modes(rng):
    levels = level_sweep([0.0, 20.0], periods=3, rng=rng)
    for mode in ("fast", "aerpaw"):
        # 0.1 dB: the noise at -40 dBFS moves a 3-period median by less than 0.02 dB at these levels
        assert np.allclose(levels[mode]["power_db"], [37.786, 17.786], atol=0.1), levels[mode]
        assert min(levels[mode]["quality_db"]) > 71.0
        assert levels[mode]["locked_fraction"] == [1.0, 1.0]


def test_main_writes_both_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    assert main(["--out", str(tmp_path), "--periods", "2", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sounder-cir.png", "sounder-levels.png"]
    assert len(data["attenuation_db"]) == len(data["fast"]["power_db"]) == 19
