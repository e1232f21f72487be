"""Mission speed (pytest-benchmark; not part of the test suite).

Run: ``python -m pytest -q bench/test_bench_mission.py --benchmark-only`` (add
``FOXHUNT_BENCH_FULL_IQ=1`` for a full 10-minute IQ mission; by default the IQ mission is 60 s of
search time and the 10-minute figure is extrapolated from its per-period cost).

Targets (issue #5): measurement fidelity, 10-minute mission <= 2 s; IQ fidelity <= 120 s. Each
benchmark stores its stage split (``extra_info``) and the ratio to a baseline measured in the same
run: the same mission with a constant link (the mission loop, vehicle, safety checker and
strategy alone).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from search.mission import MissionConfig, run_mission

__all__: list[str] = []

_BASE: dict[str, float] = {}


class ConstantLink:
    """A link that costs nothing: the baseline isolates the mission loop itself."""

    def measure_many(self, a):
        n = a["t_s"].size
        return {"power_db": np.full(n, -40.0), "quality_db": np.full(n, 72.0), "snr_db": np.full(n, 30.0),
                "locked": np.ones(n, bool)}


def _constant(profile_name, rover_pose, rng, sounder):
    return ConstantLink(), None


def _record(benchmark, result, seconds_of_search: float):
    t = result.timing_s
    benchmark.extra_info.update({k: round(v, 4) for k, v in t.items()})
    benchmark.extra_info["search_s"] = seconds_of_search
    benchmark.extra_info["wall_per_10min_s"] = round(t["total"] * 600.0 / seconds_of_search, 3)
    if "loop" in _BASE:
        benchmark.extra_info["ratio_to_loop_baseline"] = round(t["total"] / _BASE["loop"], 2)
    print(f"\n{result.record['fidelity']}: {t['total']:.2f} s wall for {seconds_of_search:.0f} s of search "
          f"({t['realtime_factor']:.1f}x real time); stages: "
          + ", ".join(f"{k} {v:.2f} s" for k, v in t.items() if k not in ("total", "realtime_factor")))


def test_bench_mission_loop_baseline(benchmark):
    cfg = MissionConfig(strategy="aerpaw", rover="spot2", seed=1, fidelity="measurement")
    result = benchmark.pedantic(lambda: run_mission(cfg, link_factory=_constant), rounds=3, iterations=1)
    _BASE["loop"] = result.timing_s["total"]
    _record(benchmark, result, 600.0)


def test_bench_measurement_fidelity_mission(benchmark):
    cfg = MissionConfig(strategy="aerpaw", rover="spot2", profile="twin2023", seed=1, fidelity="measurement")
    result = benchmark.pedantic(lambda: run_mission(cfg), rounds=3, iterations=1)
    _record(benchmark, result, 600.0)
    assert result.record["measurements"] > 18000


@pytest.mark.parametrize("receiver", ["aerpaw", "fast"])
def test_bench_iq_fidelity_mission(benchmark, receiver):
    try:
        from sounder import Receiver, SounderConfig

        Receiver(SounderConfig(), mode=receiver)
    except Exception as exc:  # the other engineers' receivers may not be there yet
        pytest.skip(f"sounder.Receiver(mode={receiver!r}) unavailable: {exc}")
    full = os.environ.get("FOXHUNT_BENCH_FULL_IQ") == "1"
    final = 600.0 if full else 60.0
    cfg = MissionConfig(strategy="aerpaw", rover="spot2", profile="twin2023", seed=1, fidelity="iq",
                        receiver_mode=receiver, fast_deadline_s=min(180.0, final), final_deadline_s=final)
    result = benchmark.pedantic(lambda: run_mission(cfg), rounds=1, iterations=1)
    _record(benchmark, result, final)
