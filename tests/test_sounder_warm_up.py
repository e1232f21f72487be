"""``sounder.warm_up``: every kernel a receiver runs is compiled (or loaded) before a stream starts.

A receiver's kernels compile at its first lock; a realtime stream heard that stall as overflows,
and ``foxhunt rx`` on a realtime recording read the whole backlog in one go after it (measured
with an empty numba cache: the first line 19.2 s after the start, then 90 lines within 0.3 s).
Checked in a fresh process, where nothing has been compiled yet: after ``warm_up`` a receiver
that meets every state (locking, losing lock, weak signal, noise, odd chunk sizes) compiles
nothing more.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import sounder
from sounder import ConfigError, Receiver, SounderConfig, Transmitter, warm_up

__all__: list[str] = []

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from numba.core.registry import CPUDispatcher
    import sounder._kernels_aerpaw as KA, sounder._kernels_fast as KF
    from sounder import Receiver, SounderConfig, Transmitter, warm_up

    def compiled():
        return {f"{m.__name__}.{k}": len(v.signatures) for m in (KA, KF) for k, v in vars(m).items()
                if isinstance(v, CPUDispatcher)}

    mode, warm = sys.argv[1], sys.argv[2] == "1"
    before = compiled()
    if warm:
        warm_up(SounderConfig(), mode)
    after_warm = compiled()
    c = SounderConfig()
    p = c.period_samples
    tx = Transmitter(c)
    rng = np.random.default_rng(3)
    noise = lambda n, s: s * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
    stream = np.concatenate([0.1 * tx.generate(4 * p) + noise(4 * p, 0.01), np.zeros(8 * p),
                             0.01 * tx.generate(10 * p) + noise(10 * p, 0.1), noise(6 * p, 0.05),
                             0.1 * tx.generate(5 * p)]).astype(np.complex64)
    rx = Receiver(c, mode=mode)
    cuts = [0, 777, 4 * p + 5, 13 * p, 20 * p + 1, stream.size]
    locked = 0
    for a, b in zip(cuts, cuts[1:]):
        locked += sum(m.locked for m in rx.process(stream[a:b]))
    print(json.dumps({"before": before, "after_warm": after_warm, "after_stream": compiled(), "locked": locked}))
""")


def _run(mode: str, warm: bool) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, mode, "1" if warm else "0"], capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("mode", ["fast", "aerpaw"])
def test_after_warm_up_a_receiver_compiles_nothing_more(mode):
    r = _run(mode, warm=True)
    assert sum(r["before"].values()) == 0                       # a fresh process: nothing compiled yet
    assert sum(r["after_warm"].values()) >= 3                   # the warm-up compiled (or loaded) the kernels
    assert r["after_stream"] == r["after_warm"]                 # ... every one the stream then needed
    assert r["locked"] >= 5                                      # it locked, lost lock and locked again


def test_without_warm_up_the_stream_compiles_at_its_first_lock():
    """The check above can fail: without the warm-up the same stream compiles kernels."""
    r = _run("fast", warm=False)
    assert r["after_warm"] == r["before"] and sum(r["after_stream"].values()) > sum(r["before"].values())


@pytest.mark.parametrize("mode", ["fast", "aerpaw"])
def test_warm_up_leaves_the_receivers_built_after_it_unchanged(mode):
    c = SounderConfig(gold_index=3)
    x = (0.05 * Transmitter(c).generate(6 * c.period_samples)).astype(np.complex64)
    first = [m.to_dict() for m in Receiver(c, mode=mode).process(x)]
    assert warm_up(c, mode) > 0.0
    again = [m.to_dict() for m in Receiver(c, mode=mode).process(x)]
    assert json.dumps(first) == json.dumps(again) and first


def test_warm_up_checks_its_arguments_as_a_receiver_does():
    with pytest.raises(ConfigError, match="mode"):
        warm_up(SounderConfig(), "slow")
    with pytest.raises(ConfigError, match="takes no option"):
        warm_up(SounderConfig(), "aerpaw", pfa=1e-3)


def test_foxhunt_rx_warms_the_receiver_before_it_opens_the_device(monkeypatch, tmp_path):
    import vusrp

    from search.radio_cli import rx_main, tx_main

    rec = tmp_path / "pn"
    assert tx_main(["--device", f"type=file,path={rec}", "--seconds", "0.1"]) == 0
    calls: list[str] = []
    real_open = vusrp.open
    monkeypatch.setattr(sounder, "warm_up", lambda config, mode: calls.append(f"warm_up {mode}") or 0.0)
    monkeypatch.setattr(vusrp, "open", lambda args: calls.append("open") or real_open(args))
    assert rx_main(["--device", f"type=file,path={rec}", "--mode", "aerpaw", "--seconds", "0.1"]) == 0
    assert calls == ["warm_up aerpaw", "open"]
