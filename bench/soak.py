"""Realtime soak: transmitters -> channel emulator -> receivers at 2 MS/s per link, as real processes.

``python bench/soak.py --seconds 600 [--rovers 1] [--uavs 1] [--profile testbed] [--json]``

Every process runs on the wall clock (``clock=realtime``): each rover's ``foxhunt tx`` paces its
samples, the emulator applies every link (all IQ effects of the profile) and sums per receiver,
each receiver (``search.nodes.rx_probe``) takes its stream and counts overflows. Every 5 s the
emulator's memory (VmRSS) and counters are sampled. At the end it reports:

* the samples each receiver got, and every loss with where it was counted: upstream (a
  transmitter dropped at its high-water mark: the emulator's ``tx.lost_samples``, announced by
  GAP), late (a transmitter behind by more than the slack), towards a receiver (the emulator's
  ``rx.dropped_samples``, reported by the receiver as overflows with the exact count);
* *missing* samples: the stream's samples (``--seconds`` x 2 MS/s) that a receiver neither got nor
  was told it lost (``expected - received``; ``received`` counts the reported losses), with where
  they lie: before the emulator's first block (its ``start_tick``: the transmitters stream from
  tick 0), after its last one (its final ``tick``), or in between;
* *unexplained* drops: what a receiver lost that no counter accounts for (must be 0): the
  difference between its reported loss and the emulator's count, plus its missing samples (no
  counter counts those; the breakdown only says where they are);
* every process's exit status (a receiver exits 1 when it did not get its count);
* the emulator's memory at the first and last sample and the peak, and its CPU share.

Samples missing at the start: each transmitter binds its address and starts its clock at once; the
emulator connects to it (ZeroMQ retries every 100 ms), and the frames sent before that connection
is up find no peer and are dropped at the transmitter's high-water mark. The first frame that gets
through carries ``GAP`` with their count; the emulator starts its stream at that frame and counts
that ``GAP`` in the transmitter's ``lost_samples`` (``channel/emulator_io.py``, ``TxInput.poll``;
before 2026-12-18 it did not, and the 600-s soak's 131,072 such samples were in no counter).
``account`` calls them explained up to what the transmitters announced. The receiver
(``search.nodes.rx_probe``) exits 1 when it got fewer samples than asked for, which such a start
makes it do: that exit is a failure here only where its shortfall is not explained.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["soak", "account", "receiver_ok", "main"]

RATE_HZ = 2e6


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def soak(seconds: float, rovers: int = 1, uavs: int = 1, profile: str = "testbed", sample_every_s: float = 5.0,
         workdir: Path | None = None) -> dict:
    """Run the soak; return the figures (see the module docstring)."""
    work = Path(workdir or tempfile.mkdtemp(prefix="fh-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    tx_addrs = [f"tcp://127.0.0.1:{_port()}" for _ in range(rovers)]
    rx_addrs = [f"tcp://127.0.0.1:{_port()}" for _ in range(uavs)]
    stats_path = work / "channel-stats.json"
    total = int(seconds * RATE_HZ)
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str, argv: list[str]) -> None:
        with open(work / f"{name}.out", "w") as out, open(work / f"{name}.err", "w") as err:
            procs[name] = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL)

    channel = [py, "-m", "channel", "serve", "--profile", profile, "--clock", "realtime", "--stats", str(stats_path)]
    for i, a in enumerate(tx_addrs):
        channel += ["--tx", f"name=rover{i + 1},addr={a},east={-100.0 - 40 * i},north=150"]
    for j, a in enumerate(rx_addrs):
        channel += ["--rx", f"name=uav{j + 1},addr={a},east=-60,north={20.0 * j},up=40"]
    start("channel", channel)
    for j, a in enumerate(rx_addrs):
        # a little longer than the transmitters: the receiver stops on its count or after 5 s of silence
        start(f"rx{j + 1}", [py, "-m", "search.nodes.rx_probe", f"type=zmq,addr={a},clock=realtime,seed={j}",
                             str(total), "--timeout", "5", "--rss"])
    time.sleep(2.0)  # the emulator and receivers are up before the transmitters start the clock
    for i, a in enumerate(tx_addrs):
        start(f"tx{i + 1}", [py, "-m", "search", "tx", "--device", f"type=zmq,addr={a},clock=realtime",
                             "--seconds", repr(seconds), "--gold", str(i), "--json"])
    emu_pid = procs["channel"].pid
    samples = []
    t0 = time.monotonic()
    try:
        while any(procs[f"tx{i + 1}"].poll() is None for i in range(rovers)):
            time.sleep(min(sample_every_s, 1.0))
            if not samples or time.monotonic() - samples[-1]["t_s"] - t0 >= sample_every_s:
                samples.append({"t_s": round(time.monotonic() - t0, 1), "rss_kib": _rss_kib(emu_pid),
                                "cpu_s": _cpu_s(emu_pid)})
        for j in range(uavs):
            procs[f"rx{j + 1}"].wait(60)
        time.sleep(1.5)  # the emulator writes its counters every second
        final_stats = json.loads(stats_path.read_text())
        cpu_end = _cpu_s(emu_pid)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    wall = time.monotonic() - t0
    outputs = {}
    for j in range(uavs):
        text = (work / f"rx{j + 1}.out").read_text().strip()
        outputs[f"uav{j + 1}"] = json.loads(text) if text else None
    statuses = {name: p.returncode for name, p in procs.items()}
    accounting = account(total, outputs, {f"uav{j + 1}": statuses[f"rx{j + 1}"] for j in range(uavs)}, final_stats)
    rss = [s["rss_kib"] for s in samples if s["rss_kib"]]
    after_warmup = [s["rss_kib"] for s in samples if s["rss_kib"] and s["t_s"] >= 30] or rss
    return {
        "seconds": seconds, "rovers": rovers, "uavs": uavs, "links": rovers * uavs, "profile": profile,
        "rate_hz_per_link": RATE_HZ, "wall_s": round(wall, 1), "expected_samples_per_receiver": total,
        "receivers": accounting["receivers"], "missing_samples": accounting["missing_samples"],
        "upstream_lost": {k: v["lost_samples"] for k, v in final_stats["tx"].items()},
        "late_samples": final_stats["late_samples"], "unexplained_drops": accounting["unexplained_drops"],
        "exit_status": statuses,
        "emulator_rss_kib": {"first": rss[0] if rss else None, "last": rss[-1] if rss else None,
                             "peak": max(rss) if rss else None,
                             "after_30s_min": min(after_warmup) if after_warmup else None,
                             "after_30s_max": max(after_warmup) if after_warmup else None},
        "emulator_cpu_share": round((cpu_end or 0.0) / wall, 3),
        "emulator_busy_share": round(final_stats["busy_s"] / max(final_stats["wall_s"], 1e-9), 3),
        "memory_samples": samples, "workdir": str(work),
    }


def account(expected: int, outputs: dict[str, dict | None], exit_status: dict[str, int | None],
            final_stats: dict) -> dict:
    """Every receiver's samples against the stream's *expected* count (see the module docstring).

    *outputs*: each receiver's JSON line (``search.nodes.rx_probe``; None when it printed none),
    *exit_status*: its exit status, *final_stats*: the emulator's last ``--stats``. Returns
    ``{"receivers": {...}, "missing_samples": n, "unexplained_drops": n}``.
    """
    start = final_stats.get("start_tick")
    end = final_stats.get("tick")
    # what every transmitter announced lost upstream (the emulator counts a first frame's GAP
    # too): a stream's samples before the emulator's start are explained up to the least of them
    upstream = [t.get("lost_samples", 0) for t in final_stats.get("tx", {}).values()]
    announced_at_start = min(upstream) if upstream else 0
    receivers = {}
    missing_total = unexplained = 0
    for name, got in outputs.items():
        got = got if got is not None else {"samples": 0, "lost_samples": 0, "overflows": 0}
        dropped = final_stats["rx"][name]["dropped_samples"]
        received = got["samples"]  # received or reported lost (rx_probe counts a reported loss as come)
        missing = expected - received
        # the stream runs from tick 0 to `expected` at every transmitter; the emulator sent [start, end)
        at_start = min(max(start, 0), expected) if start is not None else expected
        at_end = min(max(expected - end, 0), expected - at_start) if end is not None else 0
        receivers[name] = {
            **got, "emulator_dropped": dropped, "expected_samples": expected, "missing_samples": missing,
            "missing_before_emulator_start": at_start, "missing_after_emulator_end": at_end,
            "missing_elsewhere": missing - at_start - at_end,
            "announced_before_emulator_start": min(at_start, announced_at_start),
            "exit_status": exit_status.get(name),
        }
        missing_total += missing
        # a reported loss must match the emulator's count, and a sample that never came is counted
        # by nobody, unless the transmitters announced it lost before the emulator's start
        unexplained += abs(got["lost_samples"] - dropped) + abs(missing - min(at_start, announced_at_start))
    return {"receivers": receivers, "missing_samples": missing_total, "unexplained_drops": unexplained}


def receiver_ok(r: dict) -> bool:
    """A receiver's run is good: exit 0, or exit 1 (fewer samples than asked for) where every
    missing sample is one the transmitters announced lost before the emulator's start."""
    if r["exit_status"] == 0:
        return True
    return r["exit_status"] == 1 and r["missing_samples"] == r["announced_before_emulator_start"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench/soak.py", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=600.0, help="soak duration (default 600)")
    p.add_argument("--rovers", type=int, default=1)
    p.add_argument("--uavs", type=int, default=1)
    p.add_argument("--profile", default="testbed")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if not args.seconds > 0 or not 1 <= args.rovers <= 16 or not 1 <= args.uavs <= 8:
        p.error("--seconds > 0, 1 <= --rovers <= 16, 1 <= --uavs <= 8")
    result = soak(args.seconds, args.rovers, args.uavs, args.profile)
    if args.json:
        print(json.dumps(result))
    else:
        brief = {k: v for k, v in result.items() if k != "memory_samples"}
        print(json.dumps(brief, indent=1))
    receivers_ok = all(receiver_ok(r) for r in result["receivers"].values())
    return 0 if result["unexplained_drops"] == 0 and receivers_ok else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
