"""Campaign review 10: bounds checked before anything flies, outputs that cannot be written found
before the campaign (and results printed when a late write fails), plot formats that cannot be
written here, relative field/profile paths on a cluster that runs elsewhere, any --scheduler
that cannot be reached, and a strategy without estimates in the CDF plot.

Before: ``random:99999999999999999999999`` spun and ate memory; a campaign of millions of
missions built its whole config list; a rover area tiny next to its bounding box looped for ever;
a read-only ``--out``/``--plot`` folder was found after every mission flew (results lost);
``--plot x.pgf`` without TeX flew, then ended in a traceback; a relative ``--field`` or profile
file was not found by a Dask worker in another folder; ``--scheduler ucx://...`` gave a
TypeError traceback; a strategy with no estimate vanished from the CDF plot.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

import search.campaign as campaign
from search.campaign import CampaignSpec, Rover, parse_rovers, random_rovers, run_campaign, run_one
from search.campaign_cli import main
from search.errors import ConfigError
from search.field import DEFAULT_FIELD_PATH, Field

__all__: list[str] = []

_SHORT = {"fast_deadline_s": 5.0, "final_deadline_s": 8.0}
_CLI = ["--strategies", "aerpaw", "--rovers", "spots", "--final-deadline", "5", "--no-progress"]
_ONE = ["--strategies", "aerpaw", "--rovers", "{spot1}", "--final-deadline", "5", "--no-progress"]


@pytest.fixture(scope="module")
def field() -> Field:
    return Field.load()


def _code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _strip(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "timing_s"}


def _one_rover(field: Field) -> list[str]:
    s = field.spots["spot1"]
    return [("%r,%r" % (s.lat, s.lon)) if a == "{spot1}" else a for a in _ONE]


@pytest.fixture
def nothing_flies(monkeypatch):
    """Make flying a test failure: the refusals under test must come before the campaign."""
    def refuse(*_a, **_k):
        raise AssertionError("the campaign flew before the setting was refused")

    monkeypatch.setattr(campaign, "run_campaign", refuse)


# -- 1. bounds ------------------------------------------------------------------------------
@pytest.mark.timeout(20)
def test_random_rovers_beyond_the_bound_are_refused_at_once(field, nothing_flies, capsys):
    with pytest.raises(ConfigError, match="at most 100000 rovers"):   # before: drew rovers until memory ran out
        parse_rovers("random:99999999999999999999999", field)
    assert _code(["--strategies", "aerpaw", "--rovers", "random:99999999999999999999999", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "at most 100000 rovers" in err and "Traceback" not in err


@pytest.mark.timeout(30)
def test_a_campaign_beyond_max_missions_is_refused_before_its_configs_are_built(field):
    rovers = parse_rovers("random:11", field, rover_seed=1)
    spec = CampaignSpec(strategies=["aerpaw"], rovers=rovers, profiles=["testbed"],
                        seeds=list(range(100_000)), fidelity="measurement")
    with pytest.raises(ConfigError, match=r"= 1100000 missions; at most 1000000 per campaign"):
        spec.configs()


@pytest.mark.timeout(20)
def test_random_rovers_give_up_on_an_area_tiny_next_to_its_box(field, monkeypatch):
    monkeypatch.setattr(campaign, "MAX_ROVER_MISSES", 2_000, raising=False)
    sliver = shapely.Polygon([(0.0, 0.0), (400.0, 400.0), (400.0, 400.0 + 1e-9)])   # ~2e-7 m^2 in 160000 m^2
    thin = replace(field, rover_area=sliver)
    with pytest.raises(ConfigError, match="in a row missed the rover area"):
        random_rovers(thin, 3, 0)


def _head_random_rovers(field_: Field, n: int, rover_seed: int) -> list[tuple[float, float]]:
    """The draws as they were before the bounds (the reference for bit-identical rovers)."""
    rng = np.random.default_rng(rover_seed)
    area = field_.rover_area
    x0, y0, x1, y1 = area.bounds
    out: list[tuple[float, float]] = []
    while len(out) < n:
        e, nn = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if shapely.contains_xy(area, e, nn):
            c = field_.to_coordinate(e, nn, 0.0)
            out.append((c.lat, c.lon))
    return out


def test_random_rover_draws_are_unchanged_for_normal_fields(field):
    x0, y0, x1, y1 = field.rover_area.bounds
    ell = shapely.Polygon([(x0, y0), (x1, y0), (x1, y0 + (y1 - y0) / 4), (x0 + (x1 - x0) / 4, y0 + (y1 - y0) / 4),
                           (x0 + (x1 - x0) / 4, y1), (x0, y1)])   # an L: ~44% of its box
    for f in (field, replace(field, rover_area=ell)):
        for seed in (0, 3):
            got = [(r.lat_deg, r.lon_deg) for r in random_rovers(f, 40, seed)]
            assert got == _head_random_rovers(f, 40, seed)


# -- 2. unwritable outputs ---------------------------------------------------------------------
@pytest.fixture
def read_only_folder(tmp_path) -> Path:
    """A folder in which no file can be created (a chmod'ed one; /proc when running as root)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    for cand in (ro, Path("/proc")):
        try:
            (cand / "probe.tmp").write_text("x")
        except OSError:
            yield cand
            break
        else:
            (cand / "probe.tmp").unlink()
    else:
        pytest.skip("no read-only folder available here")
    ro.chmod(0o755)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("option", ["--out", "--plot"])
def test_a_read_only_out_or_plot_folder_is_refused_before_anything_flies(read_only_folder, nothing_flies,
                                                                          capsys, option):
    target = read_only_folder if option == "--out" else read_only_folder / "cdf.png"
    assert _code(_CLI + ["--json", option, str(target)]) == 2
    err = capsys.readouterr().err
    assert option in err and "cannot write in folder" in err and "Traceback" not in err


def _break_summary_after_the_flight(monkeypatch, out: Path) -> None:
    real = campaign.run_campaign

    def fly_then_break(*a, **k):
        recs = real(*a, **k)
        (out / "summary.json").mkdir()   # the folder changed while the campaign flew
        return recs

    monkeypatch.setattr(campaign, "run_campaign", fly_then_break)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("as_json", [True, False])
def test_a_write_that_fails_after_the_campaign_still_prints_the_results(field, tmp_path, monkeypatch, capsys,
                                                                        as_json):
    out = tmp_path / "camp"
    _break_summary_after_the_flight(monkeypatch, out)
    rc = _code(_one_rover(field) + ["--out", str(out)] + (["--json"] if as_json else []))
    assert rc == 2
    cap = capsys.readouterr()
    assert "cannot write summary.json" in cap.err
    if as_json:
        data = json.loads(cap.out)
        assert len(data["missions"]) == 1 and data["missions"][0]["strategy"] == "aerpaw"
        assert data["outputs"] == {"campaign": str(out / "campaign.json")}
    else:
        assert "aerpaw" in cap.out and "final" in cap.out
    assert json.loads((out / "campaign.json").read_text())["missions"]


# -- 3. plot formats that cannot be written here -----------------------------------------------
@pytest.mark.timeout(60)
def test_a_plot_format_that_cannot_be_written_here_is_refused_before_flying(tmp_path, monkeypatch, nothing_flies,
                                                                            capsys):
    from matplotlib.backends import backend_pgf

    def no_tex(*_a, **_k):   # as on a machine without TeX, whether or not this one has it
        raise RuntimeError("'xelatex' not found")

    monkeypatch.setattr(backend_pgf.FigureCanvasPgf, "print_pgf", no_tex)
    assert _code(_CLI + ["--plot", str(tmp_path / "cdf.pgf")]) == 2
    err = capsys.readouterr().err
    assert "--plot" in err and "cannot write .pgf" in err and "xelatex" in err
    assert not (tmp_path / "cdf.pgf").exists()


@pytest.mark.timeout(120)
def test_a_plot_that_fails_after_the_campaign_is_exit_2_with_the_results_printed(field, tmp_path, monkeypatch,
                                                                                 capsys):
    def broken(*_a, **_k):
        raise RuntimeError("the backend broke")

    monkeypatch.setattr(campaign, "plot_error_cdf", broken)
    rc = _code(_one_rover(field) + ["--json", "--plot", str(tmp_path / "cdf.png")])
    assert rc == 2
    cap = capsys.readouterr()
    assert "--plot" in cap.err and "cannot draw the plot" in cap.err and "the backend broke" in cap.err
    assert len(json.loads(cap.out)["missions"]) == 1


# -- 4. relative field and profile files on workers that run elsewhere ----------------------------
def _field_and_profile(folder: Path) -> None:
    folder.mkdir()
    shutil.copy(DEFAULT_FIELD_PATH, folder / "myfield.geojson")
    from channel.profile import PROFILE_DIR

    shutil.copy(PROFILE_DIR / "testbed.toml", folder / "mytwin.toml")


@pytest.mark.timeout(180)
def test_relative_field_and_profile_files_fly_from_another_folder(field, tmp_path, monkeypatch):
    from search.mission import MissionConfig

    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    _field_and_profile(work)
    elsewhere.mkdir()
    monkeypatch.chdir(work)
    spec = CampaignSpec(strategies=["aerpaw"], rovers=parse_rovers("spots", Field.load("myfield.geojson"))[:1],
                        profiles=["mytwin.toml"], seeds=[0], fidelity="measurement",
                        field_path="myfield.geojson", **_SHORT)
    (cfg,) = spec.configs()
    assert Path(cfg.field_path).is_absolute() and Path(cfg.field_path) == work / "myfield.geojson"
    assert cfg.profile == "mytwin.toml"   # the record's text is the user's
    assert Path(cfg.profile_file).is_absolute() and Path(cfg.profile_file) == work / "mytwin.toml"
    # what `foxhunt mission --json` gives for the same settings, flown here with the relative paths
    plain = MissionConfig(strategy="aerpaw", rover="spot1", profile="mytwin.toml", seed=0, fidelity="measurement",
                          field_path="myfield.geojson", **_SHORT)
    from search.mission import run_mission
    from search.outputs import mission_json

    expected = _strip(mission_json(run_mission(plain)))
    assert (expected["profile"], expected["field"]) == ("mytwin.toml", "myfield")
    monkeypatch.chdir(elsewhere)   # the worker's folder: neither file is here
    assert [_strip(r) for r in run_campaign([cfg])] == [expected]
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1", scheduler_port=0) as cluster:
        assert [_strip(r) for r in run_campaign([cfg], scheduler=cluster.scheduler_address)] == [expected]


@pytest.mark.timeout(240)
def test_the_cli_on_a_process_cluster_whose_worker_runs_in_another_folder(tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    _field_and_profile(work)
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)   # the worker process starts (and stays) here
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1", scheduler_port=0, silence_logs=50) as cluster:
        monkeypatch.chdir(work)
        rc = _code(["--strategies", "aerpaw", "--rovers", "spots", "--field", "myfield.geojson", "--profiles",
                    "mytwin.toml", "--final-deadline", "5", "--no-progress", "--json",
                    "--scheduler", cluster.scheduler_address])
    cap = capsys.readouterr()
    assert rc == 0, cap.err[-600:]
    missions = json.loads(cap.out)["missions"]
    assert len(missions) == 3
    assert {(m["profile"], m["field"]) for m in missions} == {("mytwin.toml", "myfield")}


# -- 5. any scheduler that cannot be reached --------------------------------------------------
@pytest.mark.timeout(60)
def test_a_scheduler_whose_protocol_cannot_connect_exits_2(field, capsys):
    pytest.importorskip("distributed")
    assert _code(_CLI + ["--scheduler", "ucx://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler 'ucx://127.0.0.1:1': cannot connect" in err and "Traceback" not in err
    cfgs = CampaignSpec(strategies=["aerpaw"], rovers=parse_rovers("spots", field)[:1], profiles=["testbed"],
                        seeds=[0], fidelity="measurement", **_SHORT).configs()
    with pytest.raises(ConfigError, match="cannot connect"):
        run_campaign(cfgs, scheduler="ucx://127.0.0.1:1")


# -- 6. a strategy without estimates in the CDF ---------------------------------------------------
def test_a_strategy_without_estimates_is_a_visible_line_in_the_cdf(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    figures = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figures.append(fig))

    def rec(strategy: str, err: float | None) -> dict:
        return {"profile": "testbed", "strategy": strategy, "fast": {"error_m": err}, "final": {"error_m": err}}

    records = [rec("good", 12.0), rec("good", 40.0), rec("mute", None), rec("mute", None), rec("late", None)]
    records[-1]["final"]["error_m"] = 25.0   # late: a final estimate, no fast one
    campaign.plot_error_cdf(records, tmp_path / "cdf.png")
    (fig,) = figures
    try:
        (ax,) = fig.axes
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        lines = {ln.get_label(): ln for ln in ax.lines}
        legend = [t.get_text() for t in ax.get_legend().get_texts()]
        for key in ("final", "fast"):
            label = f"mute {key}: no estimates"
            assert label in legend and label in lines
            line = lines[label]
            assert line.get_visible() and np.all(np.asarray(line.get_ydata(), dtype=float) == 0.0)
            assert line.get_color() == colours[1]   # its own colour, not skipped
        assert "late fast: no estimates" in legend and "late final" in legend
        assert lines["late final"].get_color() == colours[2]
        assert ax.get_ylim()[0] < 0.0   # a line at 0 is not hidden under the axis
    finally:
        real_close(fig)
