"""The shipped sim-fitted measurement models (``search/estimators/data/sim-*.toml``) were fitted
on the channel profiles as they are now: each records the digest of the profile it simulated, and
a profile changed since then fails here with the command that refits the model."""

from __future__ import annotations

import re

import pytest

from channel import load_profile
from search.estimators.model import DATA_DIR, load_model

SIM_MODELS = sorted(p.stem for p in DATA_DIR.glob("sim-*.toml"))
SOURCE = re.compile(r"--profile (?P<profile>\S+) .*; channel profile \S+ sha256 (?P<digest>[0-9a-f]{16})$")


def test_every_simulated_profile_has_a_model():
    assert SIM_MODELS == ["sim-free", "sim-testbed", "sim-twin2023"]


@pytest.mark.parametrize("name", SIM_MODELS)
def test_sim_model_was_fitted_on_the_current_profile(name):
    source = load_model(name).source
    m = SOURCE.search(source)
    assert m, f"{name}.toml: its source {source!r} does not record the channel profile's digest"
    profile = m["profile"]
    assert profile == name.removeprefix("sim-")
    current = load_profile(profile).digest()
    command = source.split(";")[0]
    assert m["digest"] == current, (
        f"{name}.toml was fitted on an older '{profile}' profile (digest {m['digest']}, now {current}): "
        f"refit it with `{command} --out search/estimators/data/{name}.toml`")
