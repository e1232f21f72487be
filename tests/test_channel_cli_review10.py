"""Review 10 of ``foxhunt channel``'s command line: range checks of the profiles' list fields, a
shipped name against a file of that name, replay reading the trajectory only, the tracking draws
of a long time span (and the flight's largest time gap), duplicate fit flights and their record,
the fit seed's upper bound, the recorded fit command, leave-one-out folds checked before the
first fit, a closed stdout, and the progress bars of fit / validate / ``--loo``."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import channel
from channel import ConfigError, InputError, load_profile
from channel.cli import main
from channel.flights import read_flight
from channel.replay import replay_flight

__all__: list[str] = []

REPO = Path(channel.__file__).resolve().parents[1]  # the copy under test (a HEAD copy too)
LAT0, LON0 = 35.7270, -78.6960
PERIOD_S = 0.03276
TRAJ_HEADER = "t_s,lat_deg,lon_deg,alt_m,roll_deg,pitch_deg,yaw_deg,speed_mps,vz_mps"


def _trajectory_rows(n: int, phase: float, gap_at: int | None = None, gap_s: float = 0.0) -> list[str]:
    """An orbit around the rover (40 .. 290 m out, 40 m up), ``n`` rows one sounder period apart
    (``gap_s`` more from row ``gap_at`` on)."""
    t = np.arange(n) * PERIOD_S
    if gap_at is not None:
        t[gap_at:] += gap_s
    span = max(float(t[-1]), 1.0)
    r = 40.0 + 250.0 * (0.5 - 0.5 * np.cos(2 * np.pi * t / span))
    ang = 2 * np.pi * t / 40.0 + phase
    east, north = r * np.cos(ang), r * np.sin(ang)
    alt = np.minimum(t * 5.0, 40.0)
    lat = LAT0 + north / 111_320.0
    lon = LON0 + east / (111_320.0 * np.cos(np.radians(LAT0)))
    yaw = (np.degrees(ang) + 90.0) % 360.0 - 180.0
    return [f"{a:.5f},{b:.8f},{c:.8f},{d:.3f},0,0,{e:.3f},5.0,0.0" for a, b, c, d, e in zip(t, lat, lon, alt, yaw)]


def _write(path: Path, header: str, rows: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    path.with_suffix(".json").write_text(json.dumps({"rover_lat_deg": LAT0, "rover_lon_deg": LON0}))
    return path


def _measured_flight(path: Path, seed: int, n: int = 2400) -> Path:
    """A flight whose power/quality are a seeded testbed replay of its own trajectory (enough lost
    rows and locked bins to fit)."""
    rows = _trajectory_rows(n, phase=float(seed))
    _write(path, TRAJ_HEADER, rows)
    sim = replay_flight(read_flight(path), "testbed", seed)
    return _write(path, TRAJ_HEADER + ",power_db,quality_db",
                  [f"{r},{p:.4f},{q:.4f}" for r, p, q in zip(rows, sim["power_db"], sim["quality_db"])])


def _few_lost_flight(path: Path, n: int = 600) -> Path:
    """Always locked (quality 70): no clearly lost row, so a fit on it alone has no noise floor."""
    return _write(path, TRAJ_HEADER + ",power_db,quality_db",
                  [f"{r},-20.0,70.0" for r in _trajectory_rows(n, phase=0.0)])


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two fittable flights, ``a/flight.csv`` and ``b/flight.csv`` (one stem, two folders)."""
    root = tmp_path_factory.mktemp("measured")
    return [_measured_flight(root / d / "flight.csv", seed) for d, seed in (("a", 1), ("b", 2))]


def _forbid(monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    def forbidden(*args, **kwargs):
        raise AssertionError(f"{target} ran before the input was checked")

    monkeypatch.setattr(target, forbidden)


# ---- 1. list fields: each entry within a range -------------------------------------------------

@pytest.mark.parametrize("body,key", [
    ("[antenna]\nairframe_elevation_deg = [0, 90]\nairframe_gain_db = [1e308, 1e308]\n",
     r"\[antenna\] airframe_gain_db\[0\] = 1e\+308: must be in \[-60, 30\]"),
    ("[link]\nexcess_distance_m = [0, 10]\nexcess_loss_db = [0, -500]\n",
     r"\[link\] excess_loss_db\[1\] = -500: must be in \[0, 200\]"),
    ("[antenna]\nairframe_azimuth_deg = [0, 180]\nairframe_azimuth_low_db = [0, 0]\n"
     "airframe_azimuth_high_db = [0, 900]\n", r"\[antenna\] airframe_azimuth_high_db\[1\] = 900: must be in"),
    ("[antenna]\nairframe_azimuth_deg = [0, 180]\nairframe_azimuth_low_db = [-1e3, 0]\n"
     "airframe_azimuth_high_db = [0, 0]\n", r"\[antenna\] airframe_azimuth_low_db\[0\] = -1000\.0: must be in"),
    ("[antenna]\nairframe_blend_deg = [10, 400]\n", r"\[antenna\] airframe_blend_deg\[1\] = 400: must be in \[-90, 90\]"),
    ("[link]\nexcess_distance_m = [0, 1e300]\nexcess_loss_db = [0, 1]\n", r"\[link\] excess_distance_m\[1\] = 1e\+300"),
    ("[receiver]\noverhead_elevation_deg = [60, 900]\noverhead_unlock = [0, 0.5]\n",
     r"\[receiver\] overhead_elevation_deg\[1\] = 900"),
    ("[receiver]\noverhead_elevation_deg = [60, 90]\noverhead_unlock = [0, 7]\n",
     r"\[receiver\] overhead_unlock\[1\] = 7: must be in \[0, 1\]"),
])
def test_list_entries_out_of_range_are_refused_with_file_and_index(tmp_path: Path, body: str, key: str) -> None:
    """List fields were only checked finite: a gain of 1e308 dB loaded and replay wrote inf,nan
    rows (exit 0); an excess loss of -500 dB gave +452 dB of power."""
    path = tmp_path / "p.toml"
    path.write_text(body + "[noise]\nenabled = true\n")
    with pytest.raises(ConfigError, match=rf"p\.toml: {key}"):
        load_profile(path)


def test_replay_with_an_out_of_range_list_entry_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prof = tmp_path / "huge.toml"
    prof.write_text("[antenna]\nairframe_elevation_deg = [0, 90]\nairframe_gain_db = [1e308, 1e308]\n")
    flight = _write(tmp_path / "f.csv", TRAJ_HEADER, _trajectory_rows(50, 0.0))
    out = tmp_path / "out.csv"
    assert main(["replay", "--flight", str(flight), "--profile", str(prof), "--out", str(out)]) == 2
    assert "huge.toml: [antenna] airframe_gain_db[0] = 1e+308: must be in" in capsys.readouterr().err
    assert not out.exists()


def test_the_shipped_profiles_and_the_fit_ranges_are_inside_the_list_bounds() -> None:
    from channel.fit import GAIN_LIMIT_DB
    from channel.profile import AIRFRAME_GAIN_RANGE_DB, EXCESS_LOSS_MAX_DB

    assert AIRFRAME_GAIN_RANGE_DB[0] <= -GAIN_LIMIT_DB - 10.0 and AIRFRAME_GAIN_RANGE_DB[1] >= GAIN_LIMIT_DB
    assert EXCESS_LOSS_MAX_DB >= 40.0
    for name in ("free", "testbed", "twin2023"):
        load_profile(name)


# ---- 2. a shipped name against a file of that name --------------------------------------------

def test_a_file_named_like_a_shipped_profile_is_ambiguous(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """``fit --out testbed`` wrote ./testbed and ``replay --profile testbed`` silently read the
    shipped one; ``show myfit`` could not read ./myfit."""
    monkeypatch.chdir(tmp_path)
    Path("testbed").write_text('[profile]\nname = "mine"\n')
    Path("myfit").write_text('[profile]\nname = "myfit-file"\n')
    with pytest.raises(ConfigError, match=r"'testbed' is ambiguous.*write \./testbed for the file"):
        load_profile("testbed")
    assert main(["show", "testbed"]) == 2
    assert "ambiguous" in capsys.readouterr().err
    assert load_profile("./testbed").name == "mine"
    assert load_profile("myfit").name == "myfit-file"  # an existing file, not a shipped name: a path
    assert load_profile("free").name == "free"
    with pytest.raises(ConfigError, match=r"unknown channel profile 'nothing'"):
        load_profile("nothing")


def test_fit_out_must_end_in_toml(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    flight = _few_lost_flight(tmp_path / "f.csv")
    _forbid(monkeypatch, "channel.fit.fit_profile")
    monkeypatch.chdir(tmp_path)
    for out in ("myfit", "testbed"):
        assert main(["fit", "--flights", str(flight), "--out", out]) == 2
        err = capsys.readouterr().err
        assert f"--out {out}: the profile file's name must end in .toml" in err and "Traceback" not in err
        assert not Path(out).exists()


# ---- 3. replay reads the trajectory only -------------------------------------------------------

def test_replay_ignores_the_measurement_columns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One empty power_db cell refused the replay (exit 2), which never reads the measurements;
    the same trajectory without the columns replayed."""
    rows = _trajectory_rows(120, 0.0)
    with_cols = [f"{r},-30.0,70.0" for r in rows]
    with_cols[60] = rows[60] + ",,"
    gappy = _write(tmp_path / "gappy.csv", TRAJ_HEADER + ",power_db,quality_db", with_cols)
    bare = _write(tmp_path / "bare.csv", TRAJ_HEADER, rows)
    f = read_flight(gappy, trajectory_only=True)
    assert f.power_db is None and f.quality_db is None and len(f) == 120
    with pytest.raises(InputError, match=r"gappy\.csv:62: column power_db"):
        read_flight(gappy)  # fit and validate still need (and check) them
    for src in (gappy, bare):
        assert main(["replay", "--flight", str(src), "--profile", "testbed", "--seed", "3",
                     "--out", str(tmp_path / f"{src.stem}.out.csv")]) == 0
    assert (tmp_path / "gappy.out.csv").read_bytes() == (tmp_path / "bare.out.csv").read_bytes()


# ---- 4. tracking draws over a long span; the flight's largest gap ------------------------------

def _old_style_draws(rng: np.random.Generator, blocks: int, block: int) -> np.ndarray:
    u = np.empty((3, 0))
    for _ in range(blocks):
        u = np.concatenate([u, rng.uniform(size=(3, block))], axis=1)
    return u


@pytest.mark.parametrize("seed", [0, 7])
def test_track_draws_are_the_block_by_block_stream(seed: int) -> None:
    """All missing blocks are drawn in one go now: period k must get the draws it had when the
    blocks were drawn (and appended) one at a time, over several calls too."""
    from channel import Link, Pose
    from channel.link import TRACK_BLOCK

    link = Link(load_profile("testbed"), Pose(0.0, 0.0, 0.0, 1.5), np.random.default_rng(seed))
    track_rng = np.random.default_rng(seed).spawn(7)[6]  # Link's spawn order: the tracking stream is last
    link._track_draws(0, 10)
    link._track_draws(0, 5 * TRACK_BLOCK + 3)
    link._track_draws(0, 5 * TRACK_BLOCK + 4)  # already drawn: nothing more
    link._track_draws(0, 9 * TRACK_BLOCK)
    expected = _old_style_draws(track_rng, 10, TRACK_BLOCK)
    assert link._track_u.shape == expected.shape and link._track_u.flags.c_contiguous
    np.testing.assert_array_equal(link._track_u, expected)
    assert link._track_rng.uniform() == track_rng.uniform()  # the generator is where it was


@pytest.mark.timeout(20)
def test_track_draws_over_a_long_span_are_linear() -> None:
    """One 4096-period block per np.concatenate was quadratic: a flight whose last row is at 1e6 s
    did not finish in a minute, 1e7 periods (2442 blocks, 3.3 days) took over a minute. Now about a
    second."""
    from channel import Link, Pose

    link = Link(load_profile("testbed"), Pose(0.0, 0.0, 0.0, 1.5), np.random.default_rng(1))
    link._track_draws(0, 10_000_000)
    assert link._track_u.shape[1] > 10_000_000


def test_read_flight_refuses_a_time_gap_beyond_ten_minutes(tmp_path: Path) -> None:
    from channel.flights import MAX_GAP_S

    assert MAX_GAP_S == 600.0
    ok = _write(tmp_path / "ok.csv", TRAJ_HEADER, _trajectory_rows(40, 0.0, gap_at=20, gap_s=500.0))
    assert len(read_flight(ok)) == 40
    bad = _write(tmp_path / "bad.csv", TRAJ_HEADER, _trajectory_rows(40, 0.0, gap_at=20, gap_s=1e6))
    with pytest.raises(InputError, match=r"bad\.csv:22: t_s = .* s after the previous row .* at most 600 s apart"):
        read_flight(bad)
    with pytest.raises(InputError, match=r"bad\.csv:22:"):
        read_flight(bad, trajectory_only=True)


# ---- 5. duplicate fit flights; [fit] flights holds the keys ------------------------------------

def test_fit_refuses_the_same_flight_twice(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str], measured: list[Path]) -> None:
    """``fit --flights a.csv a.csv`` was accepted and the copy changed the fit (level sigma 2.5 -> 0)."""
    from channel.fit import fit_profile

    path = measured[0]
    _forbid(monkeypatch, "channel.fit._deterministic_signal")
    with pytest.raises(InputError, match=r"flight\.csv: the same flight file is given twice \(flights 1 and 2\)"):
        fit_profile([read_flight(path), read_flight(path.parent / "." / path.name)])
    assert main(["fit", "--flights", str(path), str(path), "--out", str(tmp_path / "p.toml")]) == 2
    assert "the same flight file is given twice" in capsys.readouterr().err
    assert not (tmp_path / "p.toml").exists()


def test_fit_records_the_flight_keys(measured: list[Path]) -> None:
    """Two flight.csv in two folders were recorded as ["flight", "flight"]."""
    from channel.fit import fit_profile

    prof = fit_profile([read_flight(p) for p in measured], seed=4, iterations=0)
    assert prof.fit["flights"] == ["a/flight", "b/flight"]


def test_fit_profile_ticks_every_step(measured: list[Path]) -> None:
    from channel.fit import fit_profile, fit_steps

    ticks: list[tuple[int, int]] = []
    fit_profile([read_flight(measured[0])], seed=4, iterations=1, tick=lambda done, total: ticks.append((done, total)))
    assert ticks == [(k, fit_steps(1)) for k in range(1, fit_steps(1) + 1)]


# ---- 6. the fit seed's upper bound, up front ---------------------------------------------------

@pytest.mark.parametrize("extra", [[], ["--loo"]])
def test_a_seed_beyond_int64_is_refused_before_any_work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str], extra: list[str]) -> None:
    """``fit --seed 2**63`` passed the check, fitted for minutes, then failed writing [fit] seed."""
    a = _few_lost_flight(tmp_path / "a.csv")
    b = _few_lost_flight(tmp_path / "b.csv")
    _forbid(monkeypatch, "channel.flights.read_flight")
    _forbid(monkeypatch, "channel.fit.fit_profile")
    if extra:
        argv = ["validate", "--flights", str(a), str(b), *extra]
    else:
        argv = ["fit", "--flights", str(a), "--out", str(tmp_path / "p.toml")]
    assert main([*argv, "--seed", str(2 ** 63)]) == 2
    err = capsys.readouterr().err
    assert f"--seed = {2 ** 63}: must be at most 2**63 - 1" in err and "Traceback" not in err


def test_fit_profile_refuses_a_seed_beyond_int64_first(monkeypatch: pytest.MonkeyPatch,
                                                       measured: list[Path]) -> None:
    from channel.fit import fit_profile
    from channel.loo import leave_one_out

    flights = [read_flight(p) for p in measured]
    _forbid(monkeypatch, "channel.fit._deterministic_signal")
    with pytest.raises(ConfigError, match=r"seed = 9223372036854775808: must be at most 2\*\*63 - 1"):
        fit_profile(flights, seed=2 ** 63)
    with pytest.raises(ConfigError, match=r"seed = 9223372036854775808: must be at most"):
        leave_one_out(flights, seed=2 ** 63, n_seeds=1)


# ---- 7. the recorded fit command ---------------------------------------------------------------

def test_fit_records_the_command_that_was_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--name`` was left out and paths were not quoted (a folder with a space split in two)."""
    folder = tmp_path / "my flights"
    path = _few_lost_flight(folder / "a.csv")
    monkeypatch.setattr("channel.fit.check_fit_flights", lambda flights: [f.name for f in flights], raising=False)
    monkeypatch.setattr("channel.fit.fit_profile", lambda flights, **kw: load_profile("free").replace(name=kw["name"]))
    out = folder / "fit out.toml"
    argv = ["fit", "--flights", str(path), "--out", str(out), "--seed", "5", "--iterations", "2", "--name", "my name"]
    assert main(argv) == 0
    prof = load_profile(out)
    words = ["foxhunt", "channel", *argv]
    assert shlex.split(prof.source) == words
    assert prof.source == shlex.join(words) and prof.name == "my name"
    assert f"# Command: {shlex.join(words)}" in out.read_text()
    assert main(["fit", "--flights", str(path), "--out", str(out)]) == 0  # the defaults are left out
    assert shlex.split(load_profile(out).source) == ["foxhunt", "channel", "fit", "--flights", str(path), "--out", str(out)]


# ---- 8. leave-one-out: every fold checked before the first fit, the fold named -----------------

def test_loo_checks_every_fold_before_the_first_fit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Fold 2 (trained on a flight without lost rows) failed only after fold 1's fit and replays,
    and the message named neither the fold nor a flight."""
    from channel.loo import leave_one_out

    good = _measured_flight(tmp_path / "good.csv", 1)
    bad = _few_lost_flight(tmp_path / "locked.csv")  # fold 2 trains on it alone: no noise floor
    _forbid(monkeypatch, "channel.fit.fit_profile")
    with pytest.raises(InputError, match=r"fold 2/2, without good: .*fewer than 50 clearly lost rows"):
        leave_one_out([read_flight(bad), read_flight(good)], n_seeds=1)
    assert main(["validate", "--loo", "--flights", str(bad), str(good), "--n-seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert "error: fold 2/2, without good: " in err and "Traceback" not in err


# ---- 9. stdout closed by its reader ------------------------------------------------------------

@pytest.mark.parametrize("argv", [["show", "testbed"], ["show", "--json", "testbed"], ["profiles"],
                                  ["profiles", "--json"]])
def test_a_closed_stdout_exits_quietly(argv: list[str]) -> None:
    """``show testbed | true`` gave a BrokenPipeError traceback (exit 1 or 120)."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the command writes: EPIPE for sure
    try:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.run([sys.executable, "-m", "channel", *argv], stdout=write_end, stderr=subprocess.PIPE,
                              cwd=REPO, env=env, timeout=120, text=True)
    finally:
        os.close(write_end)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr


# ---- 10. progress bars -------------------------------------------------------------------------

class _Bars:
    """Records the rich progress bars made (and their last update)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, terminal: bool) -> None:
        import rich.console
        import rich.progress

        self.made: list = []
        self.updates: list[dict] = []
        bars = self
        real = rich.progress.Progress

        class Recording(real):  # type: ignore[misc, valid-type]
            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)
                bars.made.append(self)

            def update(self, task, **kwargs):
                bars.updates.append(kwargs)
                return super().update(task, **kwargs)

        monkeypatch.setattr(rich.progress, "Progress", Recording)
        monkeypatch.setattr(rich.console.Console, "is_terminal", property(lambda self: terminal))


@pytest.mark.parametrize("terminal,json_flag,drawn", [(True, False, True), (True, True, False), (False, False, False)])
def test_validate_draws_a_progress_bar_on_a_terminal_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          terminal: bool, json_flag: bool, drawn: bool) -> None:
    paths = [_write(tmp_path / f"{n}.csv", TRAJ_HEADER + ",power_db,quality_db",
                    [f"{r},-30.0,70.0" for r in _trajectory_rows(60, 0.0)]) for n in "abc"]
    bars = _Bars(monkeypatch, terminal)
    argv = ["validate", "--flights", *map(str, paths), "--profile", "free", "--n-seeds", "1"]
    assert main(argv + (["--json"] if json_flag else [])) == 0
    assert bool(bars.made) == drawn
    if drawn:
        assert bars.updates[-1] == {"completed": 3, "total": 3}


def test_fit_and_loo_move_the_bar_to_the_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from channel.fit import fit_steps

    paths = [_few_lost_flight(tmp_path / f"{n}.csv") for n in "ab"]

    def fake_fit(flights, *, seed=0, iterations=3, name="testbed", progress=None, tick=None):
        for k in range(1, fit_steps(iterations) + 1):
            tick(k, fit_steps(iterations))
        return load_profile("testbed")

    monkeypatch.setattr("channel.fit.check_fit_flights", lambda flights: [f.name for f in flights])
    monkeypatch.setattr("channel.fit.fit_profile", fake_fit)
    bars = _Bars(monkeypatch, True)
    assert main(["fit", "--flights", str(paths[0]), "--out", str(tmp_path / "p.toml"), "--iterations", "1"]) == 0
    assert len(bars.made) == 1 and bars.updates[-1] == {"completed": fit_steps(1), "total": fit_steps(1)}
    bars.updates.clear()
    assert main(["validate", "--loo", "--flights", *map(str, paths), "--n-seeds", "1", "--iterations", "1"]) == 0
    total = 2 * (fit_steps(1) + 1)
    assert len(bars.made) == 2 and bars.updates[-1] == {"completed": total, "total": total}
    done = [u["completed"] for u in bars.updates]
    assert done == sorted(done)
