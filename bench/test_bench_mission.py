"""Mission speed (pytest-benchmark; not part of the test suite).

Run: ``python -m pytest -q bench/test_bench_mission.py --benchmark-only`` (add
``FOXHUNT_BENCH_FULL_IQ=1`` for a full 10-minute IQ mission; by default the IQ mission is 60 s of
search time and the 10-minute figure is extrapolated from its per-period cost).

Targets (issue #5): measurement fidelity, 10-minute mission <= 2 s; IQ fidelity <= 120 s. Each
benchmark stores its stage split (``extra_info``) and the ratio to a baseline measured in the same
run: the same mission with a constant link (the mission loop, vehicle, safety checker and
strategy alone). The targets are asserted as CPU-time ratios to that baseline (``time.process_time``
of this process: the missions run in it), scaled by the baseline on the reference machine: there
the loop alone took 0.41 s per 10-minute mission (README, "Mission speed", measured 2026-12-17 at
load ~1), so <= 2 s is <= 2 / 0.41 = 4.9x the baseline and <= 120 s is <= 293x it. The baseline's
own check is its real-time factor (mission seconds per CPU-second) against the 2-s target's 300x:
the loop runs in every mission, so it must fit inside the target by itself.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from search.mission import MissionConfig, run_mission

__all__: list[str] = []

MISSION_S = 600.0  # a 10-minute mission (search time)
# issue #5's targets per 10-minute mission, and the loop baseline on the reference machine (module docstring)
MEASUREMENT_TARGET_S = 2.0
IQ_TARGET_S = 120.0
BASELINE_REFERENCE_S = 0.41
MEASUREMENT_RATIO_MAX = MEASUREMENT_TARGET_S / BASELINE_REFERENCE_S  # 4.9 (measured 1.22x: README)
IQ_RATIO_MAX = IQ_TARGET_S / BASELINE_REFERENCE_S  # 293 (measured ~39x fast, ~159x aerpaw: README)
LOOP_REALTIME_FACTOR_MIN = MISSION_S / MEASUREMENT_TARGET_S  # 300: the loop alone fits the 2-s target


class ConstantLink:
    """A link that costs nothing: the baseline isolates the mission loop itself."""

    def measure_many(self, a):
        n = a["t_s"].size
        return {"power_db": np.full(n, -40.0), "quality_db": np.full(n, 72.0), "snr_db": np.full(n, 30.0),
                "locked": np.ones(n, bool)}


def _constant(profile_name, rover_pose, rng, sounder):
    return ConstantLink(), None


def _timed(cpu: list[float], cfg: MissionConfig, **kwargs):
    """``run_mission``, appending the CPU seconds it took to *cpu*."""
    c0 = time.process_time()
    result = run_mission(cfg, **kwargs)
    cpu.append(time.process_time() - c0)
    return result


BASELINE_CONFIG = MissionConfig(strategy="aerpaw", rover="spot2", seed=1, fidelity="measurement")


@pytest.fixture(scope="module")
def loop_cpu_s() -> float:
    """The baseline's CPU seconds per 10-minute mission, best of 3, measured in this run."""
    cpu: list[float] = []
    for _ in range(3):
        _timed(cpu, BASELINE_CONFIG, link_factory=_constant)
    return min(cpu)


def _record(benchmark, result, seconds_of_search: float, cpu_s: float, loop_cpu_s: float | None) -> float:
    """Store the figures; return the CPU seconds per 10-minute mission (extrapolated per period)."""
    t = result.timing_s
    benchmark.extra_info.update({k: round(v, 4) for k, v in t.items()})
    benchmark.extra_info["search_s"] = seconds_of_search
    benchmark.extra_info["wall_per_10min_s"] = round(t["total"] * MISSION_S / seconds_of_search, 3)
    cpu_per_10min = cpu_s * MISSION_S / seconds_of_search
    benchmark.extra_info["cpu_per_10min_s"] = round(cpu_per_10min, 3)
    if loop_cpu_s is not None:
        benchmark.extra_info["ratio_to_loop_baseline"] = round(cpu_per_10min / loop_cpu_s, 2)  # CPU over CPU
    print(f"\n{result.record['fidelity']}: {t['total']:.2f} s wall, {cpu_s:.2f} s CPU for {seconds_of_search:.0f} s "
          f"of search ({t['realtime_factor']:.1f}x real time)"
          + (f", {cpu_per_10min / loop_cpu_s:.2f}x the loop baseline's CPU" if loop_cpu_s else "") + "; stages: "
          + ", ".join(f"{k} {v:.2f} s" for k, v in t.items() if k not in ("total", "realtime_factor")))
    return cpu_per_10min


def test_bench_mission_loop_baseline(benchmark):
    cpu: list[float] = []
    result = benchmark.pedantic(lambda: _timed(cpu, BASELINE_CONFIG, link_factory=_constant), rounds=3,
                                iterations=1)
    _record(benchmark, result, MISSION_S, min(cpu), None)
    loop_realtime_factor = MISSION_S / min(cpu)  # mission seconds per CPU-second
    benchmark.extra_info["loop_realtime_factor"] = round(loop_realtime_factor, 1)
    assert result.record["measurements"] > 18000  # it flew the whole mission
    # issue #5's <= 2 s per 10-minute mission, as a ratio to real time: the loop alone must fit inside it
    assert loop_realtime_factor >= LOOP_REALTIME_FACTOR_MIN, (
        f"the mission loop alone runs {loop_realtime_factor:.0f}x real time, below {LOOP_REALTIME_FACTOR_MIN:.0f}x")


def test_bench_measurement_fidelity_mission(benchmark, loop_cpu_s):
    cfg = MissionConfig(strategy="aerpaw", rover="spot2", profile="twin2023", seed=1, fidelity="measurement")
    cpu: list[float] = []
    result = benchmark.pedantic(lambda: _timed(cpu, cfg), rounds=3, iterations=1)
    ratio = _record(benchmark, result, MISSION_S, min(cpu), loop_cpu_s) / loop_cpu_s
    assert result.record["measurements"] > 18000
    # issue #5: <= 2 s per 10-minute mission, as CPU over the loop baseline's CPU in this run (module docstring)
    assert ratio <= MEASUREMENT_RATIO_MAX, (
        f"{ratio:.2f}x the loop baseline's CPU, above {MEASUREMENT_RATIO_MAX:.2f}x "
        f"({MEASUREMENT_TARGET_S:g} s where the loop took {BASELINE_REFERENCE_S:g} s)")


@pytest.mark.parametrize("receiver", ["aerpaw", "fast"])
def test_bench_iq_fidelity_mission(benchmark, receiver, loop_cpu_s):
    try:
        from sounder import Receiver, SounderConfig

        Receiver(SounderConfig(), mode=receiver)
    except Exception as exc:  # the other engineers' receivers may not be there yet
        pytest.skip(f"sounder.Receiver(mode={receiver!r}) unavailable: {exc}")
    full = os.environ.get("FOXHUNT_BENCH_FULL_IQ") == "1"
    final = MISSION_S if full else 60.0
    cfg = MissionConfig(strategy="aerpaw", rover="spot2", profile="twin2023", seed=1, fidelity="iq",
                        receiver_mode=receiver, fast_deadline_s=min(180.0, final), final_deadline_s=final)
    cpu: list[float] = []
    result = benchmark.pedantic(lambda: _timed(cpu, cfg), rounds=1, iterations=1)
    ratio = _record(benchmark, result, final, min(cpu), loop_cpu_s) / loop_cpu_s
    assert result.record["measurements"] > 0.9 * final * 1000 / 32.76  # one per 32.76-ms period, most of them
    # issue #5: <= 120 s per 10-minute mission (extrapolated per period from 60 s unless FOXHUNT_BENCH_FULL_IQ=1),
    # as CPU over the loop baseline's CPU in this run (module docstring)
    assert ratio <= IQ_RATIO_MAX, (
        f"{ratio:.1f}x the loop baseline's CPU per 10 minutes, above {IQ_RATIO_MAX:.0f}x "
        f"({IQ_TARGET_S:g} s where the loop took {BASELINE_REFERENCE_S:g} s)")
