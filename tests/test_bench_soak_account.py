"""The soak's accounting (``bench/soak.py``'s ``account``): every receiver's samples against the
stream's count, a sample that never came counted unless the transmitters announced it lost.

The figures are those of the 600-s soak of 2026-12-17: the receiver got 1,199,868,928 of
1,200,000,000 samples, the emulator started at tick 131,072 (the first frames were dropped at the
transmitter before the emulator had connected) and dropped 7,962,624 for the receiver."""

from __future__ import annotations

import importlib.util
from pathlib import Path

__all__: list[str] = []

_SPEC = importlib.util.spec_from_file_location("soak", Path(__file__).resolve().parents[1] / "bench" / "soak.py")
soak = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(soak)

TOTAL = 1_200_000_000
START = 131_072
DROPPED = 7_962_624


def _stats(tx_lost: int) -> dict:
    return {"start_tick": START, "tick": TOTAL, "rx": {"uav1": {"dropped_samples": DROPPED}},
            "tx": {"rover1": {"lost_samples": tx_lost}}}


def _got() -> dict:
    return {"uav1": {"samples": TOTAL - START, "lost_samples": DROPPED, "overflows": 3}}


def test_samples_missing_before_the_start_and_announced_by_the_transmitter_are_explained():
    acc = soak.account(TOTAL, _got(), {"uav1": 0}, _stats(START))
    r = acc["receivers"]["uav1"]
    assert (acc["missing_samples"], r["missing_before_emulator_start"], acc["unexplained_drops"]) == (START, START, 0)


def test_samples_missing_in_no_counter_are_unexplained():
    acc = soak.account(TOTAL, _got(), {"uav1": 1}, _stats(0))
    assert acc["unexplained_drops"] == START
    assert acc["receivers"]["uav1"]["exit_status"] == 1


def test_a_reported_loss_that_the_emulator_did_not_count_is_unexplained():
    got = _got()
    got["uav1"]["lost_samples"] += 10
    assert soak.account(TOTAL, got, {"uav1": 0}, _stats(START))["unexplained_drops"] == 10


def test_a_receiver_short_only_by_the_announced_start_loss_is_a_good_run():
    """rx_probe exits 1 when short of its count; a shortfall the transmitters announced is fine."""
    acc = soak.account(TOTAL, _got(), {"uav1": 1}, _stats(START))
    assert soak.receiver_ok(acc["receivers"]["uav1"])
    acc = soak.account(TOTAL, _got(), {"uav1": 1}, _stats(0))  # the same shortfall, announced by nobody
    assert not soak.receiver_ok(acc["receivers"]["uav1"])
    acc = soak.account(TOTAL, _got(), {"uav1": 2}, _stats(START))  # a crash is never fine
    assert not soak.receiver_ok(acc["receivers"]["uav1"])
