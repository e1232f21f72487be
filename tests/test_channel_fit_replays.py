"""The fit's replay-matched steps do what they claim, on real flights (subsampled, so it is quick).

* ``_fit_overhead``: the extra off-lock probability near overhead is solved on replays, so the
  replayed lost fraction per elevation node meets the real one wherever the model can lose that
  much (an off-lock period with a strong signal is not always lost); the table rises toward the
  axis. Its first version took every off-lock period as lost and missed by 50 points at 85-90
  degrees.
* ``_fit_noise_by_replay``: the replayed median of the clearly lost rows moves to the real one.
"""

from __future__ import annotations

import numpy as np
import pytest

from channel import load_profile
from channel.fit import (CLEARLY_LOST_QUALITY_DB, OVERHEAD_NODES_DEG, _fit_noise_by_replay, _fit_overhead,
                         _replay)
from channel.flights import read_flight
from channel.validate import LOST_QUALITY_DB, MIN_ALT_M

# the three flights that pass overhead, every 2nd row
FLIGHTS = ("testbed_team288_loc2", "testbed_team309_loc2", "testbed_team328_loc1")


@pytest.fixture(scope="module")
def light(shared_data):
    flights = [read_flight(shared_data / "afar2023" / "flights" / f"{name}.csv").subsample(2) for name in FLIGHTS]
    return flights, [f.track.up_m >= MIN_ALT_M for f in flights]


def _per_node(flights, air, quality):
    nodes = np.asarray(OVERHEAD_NODES_DEG)
    el = np.concatenate([f.geometry()["elevation_deg"][a] for f, a in zip(flights, air)])
    lost = np.concatenate([(q < LOST_QUALITY_DB)[a] for q, a in zip(quality, air)])
    return [(float(lost[np.abs(el - c) <= 2.5].mean()), int(np.sum(np.abs(el - c) <= 2.5))) for c in nodes]


def test_overhead_table_meets_the_real_lost_fraction_where_it_can(light):
    """Nodes with >= 40 rows, grouped where the rising (isotonic) table pools them into one value:
    a group strictly between 0 and 1 replays (the fit's own seed) its rows' real lost fraction
    within 5 points; a group at 1 loses no more than the real rows, one at 0 no less (the model
    cannot go further). Measured on these flights: 70-75 degrees 25.2 % against 23.3 % real,
    80-85 degrees 38.1 % against 40.3 %."""
    flights, air = light
    prof = load_profile("testbed").to_dict()
    prof["receiver"].update(overhead_elevation_deg=[], overhead_unlock=[])
    table = _fit_overhead(flights, air, prof, seed=0)
    values = np.asarray(table["overhead_unlock"])
    assert table["overhead_elevation_deg"] == list(OVERHEAD_NODES_DEG)
    assert values[0] == 0.0 and np.all(np.diff(values) >= 0.0), values
    sims = _replay(flights, dict(prof, receiver=dict(prof["receiver"], **table)), 0 + 1300)
    real = _per_node(flights, air, [f.quality_db for f in flights])
    sim = _per_node(flights, air, [s["quality_db"] for s in sims])
    groups: dict[float, list] = {}
    for k in range(1, len(OVERHEAD_NODES_DEG)):
        if real[k][1] >= 40:
            groups.setdefault(float(values[k]), []).append(k)
    assert sum(len(g) for g in groups.values()) >= 3
    for v, ks in groups.items():
        n = sum(real[k][1] for k in ks)
        r = sum(real[k][0] * real[k][1] for k in ks) / n
        s = sum(sim[k][0] * real[k][1] for k in ks) / n
        if v == 1.0:
            assert s < r + 0.05, (ks, v, r, s)
        elif v == 0.0:
            assert s > r - 0.05, (ks, v, r, s)
        else:
            assert abs(s - r) < 0.05, (ks, v, r, s)


def test_noise_floor_by_replay_meets_the_real_median(light):
    """Starting with the noise 3 dB too low, the two fixed-point steps bring the replayed median
    ``power_db`` of the clearly lost rows to within a quarter of its first miss and 0.6 dB of the
    real one (measured: 3.58 -> 0.43 dB; the median moves by only ~0.7 dB per dB of noise, since
    the decorrelated energy and the signal-limited losses in those rows do not move with it)."""
    flights, air = light
    prof = load_profile("testbed").to_dict()
    prof["link"].update(iq_scale_db=prof["link"]["iq_scale_db"] - 3.0, tx_power_dbm=prof["link"]["tx_power_dbm"] + 3.0)

    def floor(rows):
        return float(np.median(np.concatenate([p[(q < CLEARLY_LOST_QUALITY_DB) & a] for p, q, a in rows])))

    target = floor([(f.power_db, f.quality_db, a) for f, a in zip(flights, air)])
    before = floor([(s["power_db"], s["quality_db"], a) for s, a in zip(_replay(flights, prof, 1100), air)])
    out, noise_bin = _fit_noise_by_replay(flights, air, prof, 0, lambda msg: None, -40.0)
    after = floor([(s["power_db"], s["quality_db"], a) for s, a in zip(_replay(flights, out, 1100), air)])
    assert abs(before - target) > 2.0
    assert abs(after - target) < min(0.6, 0.25 * abs(before - target)), (before, after, target)
    # the noise moved, not the signal
    assert out["link"]["iq_scale_db"] + out["link"]["tx_power_dbm"] == pytest.approx(
        prof["link"]["iq_scale_db"] + prof["link"]["tx_power_dbm"])
    assert noise_bin - (-40.0) == pytest.approx(out["link"]["iq_scale_db"] - prof["link"]["iq_scale_db"])
