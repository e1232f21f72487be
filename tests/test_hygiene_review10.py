"""Review 10 of the project's standards: complex64 only, one exception tree per package, seeded
benchmarks and tests, ``__all__`` everywhere, ``python -m search`` guarded, a help that a reader
closing the pipe early does not turn into a traceback."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(120)


# ---- 1. complex64 on the wire and in kernels -----------------------------------------------------
@pytest.mark.parametrize("bad", [np.zeros(8, np.complex128), np.zeros(8, np.float32), np.zeros(8, np.float64),
                                 np.zeros((8, 2), np.int16)], ids=["complex128", "float32", "float64", "int16"])
def test_gr_sink_refuses_anything_but_complex64(free_port, bad):
    from vusrp import EndpointOptions
    from vusrp.errors import InputError
    from vusrp.gr import GrSink

    sink = GrSink(f"tcp://127.0.0.1:{free_port}", "push", EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6)
    try:
        with pytest.raises(InputError, match=f"complex64.*got {bad.dtype}"):
            sink.send(bad, timeout_s=0.5)  # before: cast to complex64 and sent (no peer: 0 sent)
        assert sink.stats.samples == 0 and sink.next_ticks == 0
    finally:
        sink.close()


def test_gr_sink_still_sends_complex64(free_port):
    import zmq

    from vusrp import EndpointOptions
    from vusrp.gr import GrSink

    addr = f"tcp://127.0.0.1:{free_port}"
    ctx = zmq.Context()
    sink = GrSink(addr, "push", EndpointOptions(bind=True, linger_ms=0), rate_hz=1e6, context=ctx)
    peer = ctx.socket(zmq.PULL)
    peer.linger = 0
    peer.rcvtimeo = 5000
    peer.connect(addr)
    try:
        x = (np.arange(100) * (1 + 1j)).astype(np.complex64)
        assert sink.send(x[::2], timeout_s=5.0) == 50  # a strided view is fine: it is complex64
        np.testing.assert_array_equal(np.frombuffer(peer.recv(), np.complex64), x[::2])
    finally:
        peer.close()
        sink.close()
        ctx.term()


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int16, np.int32])
def test_fc32_to_sc16_refuses_real_and_integer_arrays(dtype):
    from sounder.convert import fc32_to_sc16
    from sounder.errors import InputError

    with pytest.raises(InputError, match=f"complex64.*got {np.dtype(dtype)}"):
        fc32_to_sc16(np.zeros(8, dtype))  # before: cast to complex (a real array as I only)


def test_fc32_to_sc16_converts_complex128_as_complex64(rng):
    """``IqWriter.write`` hands it complex128 arrays: they give what their complex64 cast gives."""
    from sounder.convert import fc32_to_sc16

    x = (rng.standard_normal(1000) + 1j * rng.standard_normal(1000)) * 0.5
    np.testing.assert_array_equal(fc32_to_sc16(x), fc32_to_sc16(x.astype(np.complex64)))
    np.testing.assert_array_equal(fc32_to_sc16(x.astype(">c16")), fc32_to_sc16(x.astype(np.complex64)))


# ---- 2. each package raises its own errors --------------------------------------------------------
@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), float("inf")])
def test_make_input_raises_the_sounders_config_error(seconds):
    from sounder.benchmark import make_input
    from sounder.errors import ConfigError

    with pytest.raises(ConfigError, match="seconds="):
        make_input(seconds)
    with pytest.raises(ValueError):  # still a ValueError, as before
        make_input(seconds)


def test_a_benchmark_input_that_does_not_acquire_raises_a_sounder_error():
    from sounder.benchmark import BenchInput, _time_rx_fast
    from sounder.config import SounderConfig
    from sounder.errors import SounderError

    config = SounderConfig()
    silence = np.zeros(2 * config.period_samples, np.complex64)
    with pytest.raises(SounderError, match="did not acquire"):
        _time_rx_fast(BenchInput(config, silence, silence.size), 1 << 16)


@pytest.mark.parametrize("returncode, stdout, message", [(1, "", "flowgraph failed"),
                                                         (0, "no timing here\n", "printed no timing")])
def test_a_failing_gnu_radio_run_raises_a_sounder_error(monkeypatch, returncode, stdout, message):
    from sounder import benchmark
    from sounder.errors import SounderError

    def fake_run(argv, **kwargs):
        return subprocess.CompletedProcess(argv, returncode, stdout, "boom")

    monkeypatch.setattr(benchmark.subprocess, "run", fake_run)
    config = benchmark.SounderConfig()
    inp = benchmark.BenchInput(config, np.zeros(1000, np.complex64), 0)
    with pytest.raises(SounderError, match=message):
        benchmark._time_gr(inp, 1)


def test_vusrp_throughput_refuses_an_unknown_transport_with_its_config_error():
    from vusrp.bench import throughput
    from vusrp.errors import ConfigError

    with pytest.raises(ConfigError, match="transport 'pigeon'"):
        throughput("pigeon", 1024, 4096)


@pytest.mark.parametrize("period_s", [0, -1.0, float("nan"), float("inf"), "fast", "5", True, [1.0]])
def test_binner_refuses_a_bad_period_with_the_searchs_config_error(period_s):
    from search.errors import ConfigError
    from search.estimators.binning import Binner

    with pytest.raises(ConfigError, match="period_s="):
        Binner(period_s=period_s)


@pytest.mark.parametrize("period_s", [None, "auto", 0.0328, 1, np.float32(0.5)])
def test_binner_takes_good_periods(period_s):
    from search.estimators.binning import Binner

    assert Binner(period_s=period_s).period_s == period_s


# ---- 5. `foxhunt tx --help | head -3` ends quietly -------------------------------------------------
def _help_with_stdout_closed(command: str, read_lines: int) -> subprocess.CompletedProcess:
    """``python -m search COMMAND --help`` whose reader takes *read_lines* lines, then closes."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "search", command, "--help"], cwd=REPO, env=env,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    for _ in range(read_lines):
        proc.stdout.readline()
    proc.stdout.close()  # the reader is gone: every later write meets a closed pipe
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    return subprocess.CompletedProcess(proc.args, proc.wait(60), "", err)


@pytest.mark.parametrize("command", ["tx", "rx"])
@pytest.mark.parametrize("read_lines", [0, 1])
def test_help_into_a_pipe_closed_early_ends_without_a_traceback(command, read_lines):
    # closed before the first write (read_lines=0), every run meets the closed pipe: deterministic
    for _ in range(3):
        done = _help_with_stdout_closed(command, read_lines)
        assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr, done.stderr
        assert done.stderr == "" and done.returncode == 0


def test_the_help_still_shows_the_file_and_the_device_options(capsys):
    from search.radio_cli import tx_main

    assert tx_main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: foxhunt tx") and "--out" in out
    assert "\nWith --device ARGS (a radio device instead of a file):\n\nusage: foxhunt tx [-h] --device" in out
    assert out.endswith("\n\n")  # as the two print() calls wrote it


# ---- 10. the benchmark's search noise follows the run's seed --------------------------------------
class _RecordingReceiver:
    """Stands in for ``FastReceiver``: keeps what it is fed."""

    fed: list[np.ndarray] = []

    def __init__(self, config) -> None:
        pass

    def process(self, x: np.ndarray) -> list:
        _RecordingReceiver.fed.append(np.array(x))
        return []


def _search_noise(monkeypatch, *args) -> np.ndarray:
    import sounder.rx_fast
    from sounder.benchmark import _time_search
    from sounder.config import SounderConfig

    monkeypatch.setattr(sounder.rx_fast, "FastReceiver", _RecordingReceiver)
    _RecordingReceiver.fed = []
    _time_search(SounderConfig(), 1, *args)
    return np.concatenate(_RecordingReceiver.fed)


def test_the_search_noise_is_drawn_from_the_given_seed(monkeypatch):
    from sounder.benchmark import DEFAULT_SEED, make_input

    default = _search_noise(monkeypatch)
    np.testing.assert_array_equal(default, _search_noise(monkeypatch, DEFAULT_SEED))  # reproducible
    np.testing.assert_array_equal(_search_noise(monkeypatch, 5), _search_noise(monkeypatch, 5))
    assert not np.array_equal(_search_noise(monkeypatch, 5), _search_noise(monkeypatch, 6))
    np.testing.assert_array_equal(_search_noise(monkeypatch, np.random.default_rng(9)),
                                  _search_noise(monkeypatch, np.random.default_rng(9)))
    # its own stream: not the draws of make_input's generator over again
    assert make_input(0.05, seed=5).seed == 5 and default.dtype == np.complex64
    first = np.random.default_rng(5).standard_normal(100)
    assert not np.allclose(_search_noise(monkeypatch, 5).real[:100], 0.05 * first, atol=1e-6)


def test_run_benchmarks_passes_its_seed_to_every_input(monkeypatch):
    from sounder import benchmark

    seeds: list[tuple[str, object]] = []
    real_make_input = benchmark.make_input

    def make_input(seconds, **kwargs):
        seeds.append(("input", kwargs.get("seed")))
        return real_make_input(0.05, **kwargs)

    def timed(*args):
        return benchmark.Timing(1.0, 1.0)

    def search(config, periods, seed=None):
        seeds.append(("search", seed))
        return benchmark.Timing(1e-3, 1e-3)

    monkeypatch.setattr(benchmark, "make_input", make_input)
    for name in ("_time_rx_fast", "_time_rx_aerpaw", "_time_tx", "_time_scipy"):
        monkeypatch.setattr(benchmark, name, timed)
    monkeypatch.setattr(benchmark, "_time_search", search)
    out = benchmark.run_benchmarks(quick=True, repeats=1, with_gr=False, seed=11)
    assert out["seed"] == 11 and seeds and all(seed == 11 for _, seed in seeds)
    assert {kind for kind, _ in seeds} == {"input", "search"}
    seeds.clear()
    assert benchmark.run_benchmarks(quick=True, repeats=1, with_gr=False)["seed"] == benchmark.DEFAULT_SEED == 2023
    assert all(seed == 2023 for _, seed in seeds)


def test_bench_refuses_a_negative_seed(capsys):
    from sounder.benchmark import main

    assert main(["--seed", "-1"]) == 2
    assert "--seed -1 must be a non-negative integer" in capsys.readouterr().err


# ---- 7. hypothesis draws the same examples on every run ------------------------------------------
def test_hypothesis_runs_derandomised_without_a_database():
    from hypothesis import settings

    from tests.test_sounder_tx import test_chunk_sizes_do_not_matter
    from tests.test_vusrp_wire import test_fuzzed_inline_messages

    assert settings.default.derandomize and settings.default.database is None
    for test in (test_chunk_sizes_do_not_matter, test_fuzzed_inline_messages):
        used = test._hypothesis_internal_use_settings
        assert used.derandomize and used.database is None


# ---- 3, 4. __all__ everywhere; python -m search is guarded ----------------------------------------
@pytest.mark.parametrize("path", ["vusrp/__main__.py", "search/__main__.py",
                                  *(f"bench/test_bench_{name}.py"
                                    for name in ("channel", "emulator", "mission", "sounder", "system", "vusrp"))])
def test_every_module_has_all(path):
    tree = ast.parse((REPO / path).read_text())
    names = [t.id for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
             for t in (node.targets if isinstance(node, ast.Assign) else [node.target]) if isinstance(t, ast.Name)]
    assert "__all__" in names


def test_python_m_search_is_guarded():
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    imported = subprocess.run([sys.executable, "-c", "import search.__main__; print('still here')"], cwd=REPO,
                              env=env, capture_output=True, text=True, timeout=60)
    assert imported.returncode == 0 and imported.stdout == "still here\n", imported.stderr
    helped = subprocess.run([sys.executable, "-m", "search", "--help"], cwd=REPO, env=env, capture_output=True,
                            text=True, timeout=60)
    assert helped.returncode == 0 and helped.stdout.startswith("usage: foxhunt"), helped.stderr
