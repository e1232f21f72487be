"""System load (pytest-benchmark; not part of the test suite): 4 rovers x 2 UAVs as processes.

Run: ``python -m pytest -q bench/test_bench_system.py --benchmark-only -s``. The scenario
(``docs/scenarios/load-4x2.toml``) runs every node as its own process in lockstep: 4 transmitters,
the channel emulator with 8 links (every IQ effect of the ``testbed`` profile), 2 receivers with a
fast sounder receiver per rover, 2 vehicles, the strategy. Lockstep must lose nothing: every
receiver gets every sample and the strategy every measurement. The baseline in the same run is
the same scenario with one rover and one UAV, so the ratio reads as the cost per link.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from search.run_cli import main as run_main

__all__: list[str] = []

SCENARIO = Path(__file__).resolve().parents[1] / "docs" / "scenarios" / "load-4x2.toml"
_WALL: dict[str, float] = {}


def _toml(tables: dict) -> str:
    """A scenario dict back to TOML (tables and arrays of tables of scalars and lists: all a scenario has)."""
    lines = []
    for name, value in tables.items():
        for entry in (value if isinstance(value, list) else [value]):
            lines.append(f"[[{name}]]" if isinstance(value, list) else f"[{name}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


def _one_by_one(tmp_path: Path) -> Path:
    sc = tomllib.loads(SCENARIO.read_text())
    sc["run"]["name"] = "load-1x1"
    sc["rover"], sc["uav"] = sc["rover"][:1], sc["uav"][:1]
    path = tmp_path / "load-1x1.toml"
    path.write_text(_toml(sc))
    return path


def _run(benchmark, scenario: Path, out: Path, capsys) -> dict:
    summary: dict = {}

    def once():
        assert run_main([str(scenario), "--out", str(out), "--json", "--timeout", "600"]) == 0
        summary.update(json.loads(capsys.readouterr().out))

    benchmark.pedantic(once, rounds=1, iterations=1)
    records = [json.loads(line) for line in (out / "record.jsonl").read_text().splitlines()]
    final = records[-1]
    assert final["type"] == "summary" and final["lost_samples"] == 0 and final["gaps"] == 0
    sc = tomllib.loads(scenario.read_text())
    wanted = round(sc["run"]["seconds"] * sc["run"]["rate_hz"])
    done = [r for r in records if r["type"] == "uav_done"]
    assert len(done) == len(sc["uav"])
    for r in done:   # every receiver got every sample it asked for
        assert r["samples"] == wanted and r["lost_samples"] == 0 and r["overflows"] == 0
    ch = summary["channel"]
    assert all(t["lost_samples"] == 0 and t["silence_samples"] == 0 for t in ch["tx"].values())
    # (the emulator detaches a receiver that has finished and exited: what it drops then is past
    # the receiver's end, so only the receivers' own counts above measure loss)
    benchmark.extra_info.update({"wall_s": summary["wall_s"], "measurements": final["measurements"],
                                 "links": len(ch["tx"]) * len(ch["rx"])})
    return summary


@pytest.mark.parametrize("case", ["1x1", "4x2"])
def test_lockstep_load_loses_nothing(benchmark, tmp_path, capsys, case):
    scenario = SCENARIO if case == "4x2" else _one_by_one(tmp_path)
    summary = _run(benchmark, scenario, tmp_path / case, capsys)
    _WALL[case] = summary["wall_s"]
    if "1x1" in _WALL and "4x2" in _WALL:
        benchmark.extra_info["wall_ratio_4x2_over_1x1"] = round(_WALL["4x2"] / _WALL["1x1"], 2)
        print(f"\nlockstep 6 s scenario: 1x1 {_WALL['1x1']:.1f} s, 4x2 {_WALL['4x2']:.1f} s wall "
              f"({_WALL['4x2'] / _WALL['1x1']:.1f}x for 8x the links)")
