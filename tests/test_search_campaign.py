"""Campaigns: rover and seed parsing, the three executors (inline, process pool, Dask), the CLI."""

from __future__ import annotations

import json

import pytest
import shapely

from search.campaign import (
    CampaignSpec,
    parse_rovers,
    parse_seeds,
    run_campaign,
    run_one,
    summarise,
)
from search.campaign_cli import main
from search.errors import ConfigError, InputError
from search.field import Field

# short missions: the campaign machinery is under test, not the strategies
_SHORT = {"fast_deadline_s": 30.0, "final_deadline_s": 45.0}


@pytest.fixture(scope="module")
def field() -> Field:
    return Field.load()


def _strip(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if k != "timing_s"}


def _code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:   # argparse's own refusals
        return int(exc.code)


def test_rovers_spots_random_list_and_files(field, tmp_path):
    spots = parse_rovers("spots", field)
    assert [r.label for r in spots] == ["spot1", "spot2", "spot3"]
    a = parse_rovers("random:20", field, rover_seed=5)
    assert a == parse_rovers("random:20", field, rover_seed=5)
    assert a != parse_rovers("random:20", field, rover_seed=6)
    pts = [field.to_enu(r.lat_deg, r.lon_deg) for r in a]
    assert all(field.rover_area.covers(shapely.Point(e, n)) for e, n, _ in pts)
    # some of them where the UAV may not fly: uniform over the whole rover area
    b = parse_rovers("random:200", field, rover_seed=1)
    outside = sum(not field.in_uav_area(*field.to_enu(r.lat_deg, r.lon_deg)[:2]) for r in b)
    share = 1 - field.rover_area.intersection(field.uav_area).area / field.rover_area.area
    assert abs(outside / 200 - share) < 0.12   # binomial, 200 draws: > 3 sigma
    s1, s3 = field.spots["spot1"], field.spots["spot3"]
    listed = parse_rovers(f"{s1.lat},{s1.lon};{s3.lat},{s3.lon}", field)
    assert [(r.label, r.lat_deg) for r in listed] == [("p1", s1.lat), ("p2", s3.lat)]
    text = tmp_path / "rovers.txt"
    text.write_text(f"# two rovers\n{s1.lat},{s1.lon}\n\n{s3.lat}, {s3.lon}  # spot 3\n")
    assert [r.lat_deg for r in parse_rovers(str(text), field)] == [s1.lat, s3.lat]
    js = tmp_path / "rovers.json"
    js.write_text(json.dumps([[s1.lat, s1.lon], {"lat": s3.lat, "lon": s3.lon}]))
    assert [r.lon_deg for r in parse_rovers(str(js), field)] == [s1.lon, s3.lon]


@pytest.mark.parametrize("text,err,msg", [
    ("35.0,-78.0", ConfigError, "outside the rover area"), ("random:0", ConfigError, "random:N"),
    ("random:x", ConfigError, "random:N"), ("somewhere", ConfigError, "expected spots"),
    ("35.7,-78.69,1", ConfigError, "LAT,LON")])
def test_bad_rovers_are_refused(field, text, err, msg):
    with pytest.raises(err, match=msg):
        parse_rovers(text, field)


def test_bad_rover_file_names_the_line(field, tmp_path):
    f = tmp_path / "bad.txt"
    s1 = field.spots["spot1"]
    f.write_text(f"{s1.lat},{s1.lon}\nnot,a pair\n")
    with pytest.raises(ConfigError, match="line 2"):
        parse_rovers(str(f), field)
    g = tmp_path / "bad.json"
    g.write_text("[[1, 2], [")
    with pytest.raises(InputError, match="not valid JSON"):
        parse_rovers(str(g), field)


def test_seeds():
    assert parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("1-2") == [1, 2]
    assert parse_seeds("4,7") == [4, 7]
    for bad in ("0", "3-1", "a", "1,,2", "1,1"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def _spec(field, **kw) -> CampaignSpec:
    return CampaignSpec(strategies=kw.pop("strategies", ["unt", "aerpaw"]),
                        rovers=parse_rovers("spots", field)[:2], profiles=["testbed"], seeds=[0],
                        **{**_SHORT, **kw})


def test_pool_and_inline_give_the_same_records_in_order(field):
    configs = _spec(field).configs()
    assert [(c.strategy, c.rover) for c in configs] == [("unt", "spot1"), ("unt", "spot2"),
                                                         ("aerpaw", "spot1"), ("aerpaw", "spot2")]
    seen = []
    inline = run_campaign(configs, workers=1, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    pooled = run_campaign(configs, workers=2)
    assert [_strip(r) for r in pooled] == [_strip(r) for r in inline]
    # each record is what `foxhunt mission --json` prints for that config
    assert _strip(run_one(configs[1])) == _strip(inline[1])


def test_dask_local_cluster_runs_the_campaign(field):
    distributed = pytest.importorskip("distributed")
    configs = _spec(field, strategies=["aerpaw"]).configs()
    inline = run_campaign(configs)
    # a real scheduler on a random loopback TCP port, its worker in this process
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1", scheduler_port=0) as cluster, \
            distributed.Client(cluster) as client:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        via_client = run_campaign(configs, scheduler=client)
        via_address = run_campaign(configs, scheduler=cluster.scheduler_address)
    assert [_strip(r) for r in via_client] == [_strip(r) for r in inline]
    assert [_strip(r) for r in via_address] == [_strip(r) for r in inline]


def test_summary_groups_strategies_and_profiles(field):
    rovers = parse_rovers("spots", field)[:2]
    recs = run_campaign(_spec(field, strategies=["aerpaw"]).configs())
    s = summarise(recs, rovers)
    (g,) = s["groups"]
    assert (g["strategy"], g["profile"], g["missions"]) == ("aerpaw", "testbed", 2)
    errs = [r["final"]["error_m"] for r in recs]
    assert g["final"]["per_rover"] == {"spot1": round(errs[0], 3), "spot2": round(errs[1], 3)}
    assert g["final"]["all"]["mean"] == pytest.approx(sum(errs) / 2, abs=1e-3)
    assert g["final"]["all"]["median"] == pytest.approx(sum(errs) / 2, abs=1e-3)


def test_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "camp"
    plot = tmp_path / "cdf.png"
    rc = main(["--strategies", "aerpaw,unt", "--rovers", "spots", "--profiles", "twin2023", "--seeds", "1",
               "--final-deadline", "40", "--json", "--out", str(out), "--plot", str(plot), "--no-progress"])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["missions"]) == 6
    assert {m["strategy"] for m in data["missions"]} == {"aerpaw", "unt"}
    assert all("fast" in m and "final" in m and "timing_s" in m for m in data["missions"])
    assert [g["strategy"] for g in data["summary"]["groups"]] == ["aerpaw", "unt"]
    for name in ("campaign.json", "summary.json", "report.txt", "cdf.png"):
        assert (out / name).stat().st_size > 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "aerpaw" in (out / "report.txt").read_text()
    rc = main(["--strategies", "aerpaw", "--rovers", "spots", "--profiles", "twin2023",
               "--final-deadline", "20", "--no-progress"])
    assert rc == 0
    assert "final" in capsys.readouterr().out


@pytest.mark.parametrize("argv,msg", [
    (["--strategies", "nope"], "unknown strategy"),
    (["--strategies", "aerpaw", "--profiles", "nowhere"], "nowhere"),
    (["--strategies", "aerpaw", "--rovers", "35.0,-78.0"], "outside the rover area"),
    (["--strategies", "aerpaw", "--seeds", "2-1"], "range end"),
    (["--strategies", "aerpaw", "--workers", "0"], "--workers"),
    (["--strategies", "aerpaw,aerpaw"], "repeated"),
    (["--strategies", "aerpaw", "--rovers", "random:0"], "random:N"),
    (["--strategies", "aerpaw", "--final-deadline", "900"], "--final-deadline"),
])
def test_bad_arguments_exit_2_with_a_clear_message(argv, msg, capsys):
    assert _code(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err
    assert msg in err and "foxhunt campaign" in err


def test_argparse_refusals_exit_2(capsys):
    assert _code(["--strategies", "aerpaw", "--fidelity", "bogus"]) == 2
    assert _code([]) == 2   # --strategies is required
    assert "--strategies" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_refused(free_port, capsys):
    pytest.importorskip("distributed")
    rc = _code(["--strategies", "aerpaw", "--rovers", "spots", "--final-deadline", "20", "--no-progress",
                "--scheduler", f"tcp://127.0.0.1:{free_port}"])
    assert rc == 2
    assert "cannot connect" in capsys.readouterr().err
