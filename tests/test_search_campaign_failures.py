"""Campaigns that go wrong: a failing mission stops the campaign at once and is named; outputs
that cannot be written are refused before anything flies; the user's text is never rich markup.

Before: a mission failing in the process pool was reported only after every other mission had
flown (and named no mission); a dead worker, a malformed ``--scheduler``, a ``--plot`` in a
missing folder, a UTF-16 ``--rovers`` file or a bracket in a profile path gave a traceback; an
``--out`` that could not be written was found after the campaign; a field's hiding spot named
``spot_A`` was listed and then refused.
"""

from __future__ import annotations

import io
import json
import sys
import textwrap
from pathlib import Path

import pytest

from search.campaign import CampaignSpec, MissionFailed, parse_rovers, parse_seeds, run_campaign
from search.campaign_cli import main, report_table
from search.errors import ConfigError, InputError
from search.field import DEFAULT_FIELD_PATH, Field
from search.mission_cli import main as mission_main

__all__: list[str] = []

_SHORT = {"fast_deadline_s": 10.0, "final_deadline_s": 15.0}

# Strategies for these tests. Each construction appends its seed's first draw to a log, so a test
# can count the missions that started; seed 0's fails (or kills its process), the others sleep
# first, so a campaign that did not stop at the failure would start all of them.
_STRATEGIES = '''
import os, time
from pathlib import Path
import numpy as np
from search.strategies.aerpaw import AerpawStrategy

_SEED0 = np.random.default_rng(np.random.SeedSequence(0).spawn(3)[1]).random()

def _started(rng):
    draw = rng.random()
    with open(os.environ["FOXHUNT_TEST_LOG"], "a") as f:
        f.write(f"{draw!r}\\n")
    return draw == _SEED0

class FailsOnSeed0(AerpawStrategy):
    def __init__(self, field, rng, **options):
        if _started(rng):
            raise RuntimeError("fails on seed 0")
        time.sleep(2.0)
        super().__init__(field, rng, **options)

class DiesOnSeed0(AerpawStrategy):
    def __init__(self, field, rng, **options):
        if _started(rng):
            os._exit(137)  # as an out-of-memory kill would
        super().__init__(field, rng, **options)
'''


@pytest.fixture
def strategies(tmp_path, monkeypatch):
    """The module above, importable here and in spawned workers; returns the start log's path."""
    (tmp_path / "campaign_test_strategies.py").write_text(_STRATEGIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    log = tmp_path / "started.log"
    log.write_text("")
    monkeypatch.setenv("FOXHUNT_TEST_LOG", str(log))
    yield log
    sys.modules.pop("campaign_test_strategies", None)


def _started(log: Path) -> int:
    return len(log.read_text().split())


def _configs(strategy: str, seeds: int) -> list:
    field = Field.load()
    return CampaignSpec(strategies=[strategy], rovers=parse_rovers("spots", field)[:1], profiles=["testbed"],
                        seeds=list(range(seeds)), **_SHORT).configs()


def _code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_mission_stops_the_campaign_and_is_named(strategies, workers):
    configs = _configs("campaign_test_strategies:FailsOnSeed0", 12)
    with pytest.raises(MissionFailed, match=r"mission 1 of 12 \(strategy campaign_test_strategies:FailsOnSeed0, "
                                            r"rover spot1, profile testbed, seed 0\) failed .*fails on seed 0"):
        run_campaign(configs, workers=workers)
    # serial: nothing after it; pool: only what was running or already handed to a worker
    assert _started(strategies) <= (1 if workers == 1 else 6), _started(strategies)


def test_a_dead_worker_is_a_named_mission_failure_and_exit_2(strategies, capsys):
    rc = _code(["--strategies", "campaign_test_strategies:DiesOnSeed0", "--rovers", "spots", "--seeds", "2",
                "--workers", "2", "--final-deadline", "15", "--no-progress", "--json"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "seed 0" in err and "BrokenProcessPool" in err


def test_a_failing_mission_on_dask_is_named(strategies):
    distributed = pytest.importorskip("distributed")
    configs = _configs("campaign_test_strategies:FailsOnSeed0", 3)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1", scheduler_port=0) as cluster:
        with pytest.raises(MissionFailed, match=r"seed 0\) failed .*fails on seed 0"):
            run_campaign(configs, scheduler=cluster.scheduler_address)


def _bad_output(kind: str, d: Path) -> list[str]:
    if kind == "out is a file":
        (d / "afile").write_text("x")
        return ["--out", str(d / "afile")]
    if kind == "report.txt is a folder":
        (d / "out" / "report.txt").mkdir(parents=True)
        return ["--out", str(d / "out")]
    if kind == "plot folder missing":
        return ["--plot", str(d / "missing" / "cdf.png")]
    return ["--plot", str(d / "cdf.txt")]


@pytest.mark.parametrize("kind, option, msg", [
    ("out is a file", "--out", "cannot create the folder"),
    ("report.txt is a folder", "--out", "report.txt is a folder"),
    ("plot folder missing", "--plot", "does not exist"),
    ("plot format", "--plot", "must end in one of"),
])
def test_unwritable_outputs_are_refused_before_anything_flies(strategies, tmp_path, capsys, kind, option, msg):
    rc = _code(["--strategies", "campaign_test_strategies:FailsOnSeed0", "--rovers", "spots", "--seeds", "1-2",
                "--final-deadline", "15", "--no-progress", "--json", *_bad_output(kind, tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err
    assert option in err and msg in err
    assert _started(strategies) == 0  # refused before the first mission


def test_a_rovers_file_that_is_not_utf8_and_a_malformed_scheduler_exit_2(tmp_path, capsys):
    utf16 = tmp_path / "rovers.txt"
    utf16.write_text("35.729,-78.699\n", encoding="utf-16")
    assert _code(["--strategies", "aerpaw", "--rovers", str(utf16), "--no-progress"]) == 2
    assert "not UTF-8 text" in capsys.readouterr().err
    pytest.importorskip("distributed")
    assert _code(["--strategies", "aerpaw", "--rovers", "spots", "--final-deadline", "15", "--no-progress",
                  "--scheduler", "notanaddress"]) == 2
    assert "--scheduler 'notanaddress': cannot connect" in capsys.readouterr().err


def test_seeds_beyond_the_bounds_are_refused():
    with pytest.raises(ConfigError, match="at most 100000 seeds"):
        parse_seeds("100000000000000000000")
    with pytest.raises(ConfigError, match="at most 100000 seeds"):
        parse_seeds("0-200000")
    with pytest.raises(ConfigError, match=r"<= 9223372036854775807"):
        parse_seeds("1,9223372036854775808")


def test_rover_file_items_are_numbered_from_1_as_inline_ones(tmp_path):
    path = tmp_path / "rovers.json"
    path.write_text(json.dumps([[35.729, -78.699], ["x", 1]]))
    with pytest.raises(InputError, match=r"item #2"):
        parse_rovers(str(path), Field.load())


def test_a_hiding_spot_named_spot_A_is_found_by_every_spelling(tmp_path):
    doc = json.loads(DEFAULT_FIELD_PATH.read_text())
    names = [f["properties"].get("name") for f in doc["features"]]
    spot = next(f for f in doc["features"] if f["properties"].get("name", "").lower().startswith("spot"))
    spot["properties"]["name"] = "spot_A"
    path = tmp_path / "field.geojson"
    path.write_text(json.dumps(doc))
    field = Field.load(path)
    assert "spota" in field.spots
    assert field.spot("spot_A") == field.spot("spotA") == field.spot("A") == field.spots["spota"]
    assert "spota" in [r.label for r in parse_rovers("spots", field)]
    # two features that name one spot are refused, not merged
    twin = json.loads(json.dumps(spot))
    twin["properties"]["name"] = "SPOT_a"
    doc["features"].append(twin)
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="two hiding spots are both named 'spota'"):
        Field.load(path)
    assert names  # the shipped field has named features


def test_brackets_in_names_are_text_not_markup(capsys):
    from rich.console import Console

    profile = "runs[/v2]/free.toml"
    summary = {"rovers": [{"label": "p[1]"}], "groups": [{
        "strategy": "my[b]", "profile": profile, "missions": 1, "violations": 0,
        **{k: {"per_rover": {"p[1]": 1.0}, "all": {"mean": 1.0, "median": 1.0, "p90": 1.0, "missing": 0}}
           for k in ("fast", "final")}}]}
    text = io.StringIO()
    Console(file=text, width=300, color_system=None).print(report_table(summary))
    out = text.getvalue()
    assert profile in out and "my[b]" in out and "p[1]" in out
    assert mission_main(["--fidelity", "measurement", "--json", "--profile", "runs[/old]/p.toml"]) == 2
    err = capsys.readouterr().err
    assert "runs[/old]/p.toml" in err and "\n" not in err.strip()  # whole, on one line


def test_the_cdf_titles_give_the_campaigns_deadlines(tmp_path, monkeypatch):
    import matplotlib.axes

    from search.campaign import plot_error_cdf

    titles = []
    real = matplotlib.axes.Axes.set_title
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title",
                        lambda self, label, *a, **k: titles.append(label) or real(self, label, *a, **k))
    rec = {"profile": "testbed", "strategy": "aerpaw", "fast": {"error_m": None}, "final": {"error_m": None}}
    plot_error_cdf([rec], tmp_path / "cdf.png", (10.0, 15.0))
    assert titles == [textwrap.dedent("profile testbed: error CDF (solid final at 15 s, dashed fast at 10 s)")]


def test_a_dask_cluster_without_workers_is_refused_not_waited_on_forever(monkeypatch):
    distributed = pytest.importorskip("distributed")
    import search.campaign as campaign

    monkeypatch.setattr(campaign, "DASK_WORKER_WAIT_S", 1.0)
    with distributed.LocalCluster(n_workers=0, processes=False, dashboard_address=None, protocol="tcp",
                                  host="127.0.0.1", scheduler_port=0) as cluster:
        with pytest.raises(ConfigError, match="no worker joined the cluster within 1 s"):
            run_campaign(_configs("aerpaw", 1), scheduler=cluster.scheduler_address)
