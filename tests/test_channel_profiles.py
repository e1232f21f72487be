"""Profiles: the shipped ones load, broken files name the file and the field, TOML round-trips."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from channel import ConfigError, list_profiles, load_profile
from channel.profile import profile_from_dict, profile_to_toml


def test_shipped_profiles():
    names = list_profiles()
    assert {"free", "twin2023", "testbed"} <= set(names)
    for name in names:
        prof = load_profile(name)
        assert prof.name == name and prof.description
    free = load_profile("free")
    assert not free.noise.enabled and free.link.carrier_hz == 3.4e9
    tb = load_profile("testbed")
    assert tb.noise.enabled and tb.fading.enabled and tb.ground.enabled and tb.antenna.rx_pattern == "sa1400"
    assert "foxhunt channel fit" in tb.source  # the command that produced it


@pytest.mark.parametrize("name", ["free", "twin2023", "testbed"])
def test_toml_roundtrip(tmp_path, name):
    prof = load_profile(name)
    path = tmp_path / "p.toml"
    path.write_text(profile_to_toml(prof, header="round trip"))
    assert load_profile(path) == prof
    assert load_profile(str(path)) == prof


@pytest.mark.parametrize("text,match", [
    ("[link]\ncarrier_hz = -1\n", r"\[link\] carrier_hz = -1: must be in"),
    ("[link]\ncarrier_hz = \"fast\"\n", r"\[link\] carrier_hz .* finite number"),
    ("[nosie]\nenabled = true\n", r"\[nosie\]: unknown table"),
    ("[noise]\nenable = true\n", r"\[noise\] enable: unknown key"),
    ("[noise]\nenabled = 1\n", r"\[noise\] enabled = 1: must be true or false"),
    ("[fading]\nn_sinusoids = 2.5\n", r"\[fading\] n_sinusoids .* integer"),
    ("[antenna]\nrx_pattern = \"yagi\"\n", r"\[antenna\] rx_pattern = 'yagi': must be one of"),
    ("[antenna]\nairframe_elevation_deg = [0, 10]\nairframe_gain_db = [1]\n", r"airframe_gain_db has 1 values"),
    ("[antenna]\nairframe_elevation_deg = [10, 0]\nairframe_gain_db = [1, 2]\n", r"must increase"),
    ("[link\ncarrier_hz = 1\n", r"not valid TOML"),
])
def test_broken_profiles_name_file_and_field(tmp_path, text, match):
    path = tmp_path / "broken.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_profile(path)
    assert str(path) in str(info.value)


def test_unknown_name_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown channel profile 'nope'.*free"):
        load_profile("nope")
    with pytest.raises(ConfigError, match="cannot read"):
        load_profile(tmp_path / "absent.toml")


def test_empty_profile_is_noiseless_free_space():
    prof = profile_from_dict({})
    assert prof.link.free_space and not prof.noise.enabled and prof.shadowing.sigma_db == 0.0


def test_twin2023_against_the_shared_twin_flight(shared_data):
    """Replaying the 2023 twin flight with `twin2023`: median power per 25-m distance bin within
    1.5 dB of the twin's, and quality saturated (median 72.2 +- 0.5 dB) as in the twin."""
    from channel.flights import read_flight
    from channel.replay import replay_flight
    from channel.validate import binned_median

    f = read_flight(shared_data / "afar2023" / "flights" / "twin_teamUGA_2023-11-16.csv")
    sim = replay_flight(f, "twin2023", seed=1)
    air = f.track.up_m >= 5
    d = f.geometry()["distance_m"][air]
    real, cnt = binned_median(d, f.power_db[air], 25.0)
    simm, _ = binned_median(d, sim["power_db"][air], 25.0)
    err = [simm[k] - real[k] for k in real if cnt[k] > 200]
    assert len(err) >= 5
    assert np.sqrt(np.mean(np.square(err))) < 1.5
    assert np.median(sim["quality_db"][air]) == pytest.approx(72.2, abs=0.5)


def test_digest_names_the_channel_not_its_labels():
    """Two profiles that differ only in name, description or fit record share a digest; any
    channel parameter changes it."""
    p = load_profile("testbed")
    relabelled = dataclasses.replace(p, name="other", description="same channel", fit={})
    assert relabelled.digest() == p.digest()
    assert len(p.digest()) == 16
    assert p.replace(shadowing={"sigma_db": p.shadowing.sigma_db + 0.1}).digest() != p.digest()
    assert load_profile("twin2023").digest() != p.digest()
