"""``channel.warmup.warm_up``: the link kernels are compiled (or loaded) before the emulator streams.

At its first block a link compiled its IQ kernels: 25.6 s with an empty numba cache, 0.49 s
loading them from it, a stall a realtime emulator's inputs fell behind in. Checked in a fresh
process, where nothing has been compiled yet: after ``warm_up`` a link of the same profile (its
noiseless copy too, as the emulator's second transmitter uses) compiles nothing more over blocks
of every length and geometry, and without it the same blocks compile the kernels.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from channel import Link, Pose, load_profile
from channel.warmup import warm_up

__all__: list[str] = []

SCRIPT = textwrap.dedent("""
    import importlib, json, sys
    import numpy as np
    from numba.core.registry import CPUDispatcher
    from channel import Link, Pose, load_profile
    from channel.warmup import warm_up

    mods = [importlib.import_module(f"channel.{m}")
            for m in ("_kernels", "_kernels_block", "_kernels_scale", "_kernels_state", "_kernels_trig")]

    def compiled():
        return {f"{m.__name__}.{k}": len(v.signatures) for m in mods for k, v in vars(m).items()
                if isinstance(v, CPUDispatcher)}

    prof = load_profile(sys.argv[1])
    before = compiled()
    if sys.argv[2] == "1":
        warm_up(prof)
    after_warm = compiled()
    rng = np.random.default_rng(5)
    for p in (prof, prof.replace(noise={"enabled": False})):
        link = Link(p, Pose(0.0, 3.0, -4.0, 1.5), np.random.default_rng(2))
        for b in range(12):
            n = 16384 if b % 3 else 5000
            x = (0.3 * rng.standard_normal(2 * n)).astype(np.float32).view(np.complex64)
            east = 20.0 + 30.0 * b
            link.apply_iq(x, Pose(0.01 * b, east, 20.0, 30.0 + b, yaw_deg=3.0 * b),
                          Pose(0.01 * b + n / 2e6, east + 1.0, 20.0, 30.0 + b))
    print(json.dumps({"before": before, "after_warm": after_warm, "after_blocks": compiled()}))
""")


def _run(profile: str, warm: bool) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, profile, "1" if warm else "0"], capture_output=True,
                         text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("profile", ["testbed", "twin2023"])
def test_after_warm_up_a_link_compiles_nothing_more(profile):
    r = _run(profile, warm=True)
    assert sum(r["before"].values()) == 0 and sum(r["after_warm"].values()) >= 1
    assert r["after_blocks"] == r["after_warm"]


def test_without_warm_up_the_first_block_compiles():
    """The check above can fail: without the warm-up the same blocks compile the kernels."""
    r = _run("testbed", warm=False)
    assert r["after_warm"] == r["before"] and sum(r["after_blocks"].values()) > sum(r["before"].values())


def test_warm_up_leaves_the_links_built_after_it_unchanged():
    prof = load_profile("testbed")
    x = (0.3 * np.random.default_rng(1).standard_normal(2 * 8192)).astype(np.float32).view(np.complex64)

    def block() -> bytes:
        link = Link(prof, Pose(0.0, 3.0, -4.0, 1.5), np.random.default_rng(4))
        return link.apply_iq(x, Pose(0.0, 50.0, 20.0, 30.0), Pose(8192 / 2e6, 51.0, 20.0, 30.0)).tobytes()

    first = block()
    assert warm_up(prof) > 0.0
    assert block() == first


def test_the_emulator_warms_its_links_before_it_opens_an_endpoint(monkeypatch, tmp_path):
    import channel.emulator as emulator
    from channel.emulator import Emulator, EmulatorConfig, parse_endpoint_spec

    calls: list[str] = []
    monkeypatch.setattr(emulator, "warm_up", lambda profile, **kw: calls.append("warm_up") or 0.0)
    real_tx_input = emulator.TxInput
    monkeypatch.setattr(emulator, "TxInput", lambda *a, **kw: calls.append("open") or real_tx_input(*a, **kw))
    config = EmulatorConfig(profile=load_profile("free"),
                            txs=[parse_endpoint_spec(f"name=r,addr=ipc://{tmp_path}/tx", "tx")],
                            rxs=[parse_endpoint_spec(f"name=u,addr=ipc://{tmp_path}/rx", "rx")])
    emu = Emulator(config)
    emu.close()
    assert calls == ["warm_up", "open"]
