"""A receiving probe: takes N samples from a vusrp device, counts overflows and lost samples, prints JSON.

``python -m search.nodes.rx_probe DEVICE_ARGS N [--timeout S] [--power] [--max-msps R]``

No sounder: it measures the transport (fault and load tests, the soak), not the signal; with
``--power`` it also reports the mean power of what it received (dBFS). Output (stdout, one
line): ``{"samples": n, "overflows": k, "lost_samples": m}`` (+ ``"power_dbfs"``, ``"max_rss_kib"``).
Exit status 0 when all N samples came (lost ones count as come: they are reported), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time

import numpy as np

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m search.nodes.rx_probe", description=__doc__.splitlines()[0])
    p.add_argument("device")
    p.add_argument("samples", type=int)
    p.add_argument("--timeout", type=float, default=20.0, help="give up after this long without samples")
    p.add_argument("--rate", type=float, default=2e6)
    p.add_argument("--power", action="store_true")
    p.add_argument("--rss", action="store_true", help="also print the peak memory (KiB)")
    p.add_argument("--max-msps", type=float, default=None,
                   help="take at most this many million samples per second (a slow consumer: in lockstep the "
                        "whole pipeline then runs at its pace)")
    args = p.parse_args(argv)
    import vusrp

    if args.samples < 1 or not (math.isfinite(args.rate) and args.rate > 0) \
            or not (math.isfinite(args.timeout) and args.timeout > 0):
        # -5 samples had exited 0, rate 0 ended in a traceback, timeout nan never gave up
        p.error("need samples >= 1, a finite --rate > 0 and a finite --timeout > 0")
    try:
        device = vusrp.open(args.device)
    except vusrp.VusrpError as exc:
        p.error(f"device {args.device!r}: {exc}")
    got = overflows = lost = 0
    energy = 0.0
    try:
        try:
            device.set_rx_rate(args.rate)
            streamer = device.get_rx_stream(vusrp.StreamArgs("fc32", "sc16"))
            streamer.issue_stream_cmd(vusrp.StreamCMD(vusrp.StreamMode.start_cont))
        except vusrp.VusrpError as exc:   # e.g. an address it cannot connect to
            print(f"rx_probe: error: {exc}", file=sys.stderr)
            return 2
        buffer = np.zeros(1 << 16, np.complex64)
        md = vusrp.RXMetadata()
        idle_since = started = time.monotonic()
        while got < args.samples:
            if args.max_msps:
                ahead_s = got / (args.max_msps * 1e6) - (time.monotonic() - started)
                if ahead_s > 0:
                    time.sleep(ahead_s)
            n = streamer.recv(buffer[: min(buffer.size, args.samples - got)], md, 0.2)
            if md.error_code == vusrp.RXMetadataErrorCode.overflow:
                overflows += 1
                lost += int(md.lost_samples)
                got += int(md.lost_samples)
                idle_since = time.monotonic()
                continue
            if n == 0:
                if time.monotonic() - idle_since > args.timeout:
                    break
                continue
            idle_since = time.monotonic()
            if args.power:
                energy += float(np.vdot(buffer[:n], buffer[:n]).real)
            got += n
    finally:
        device.close()
    out = {"samples": got, "overflows": overflows, "lost_samples": lost}
    if args.power:
        received = max(got - lost, 1)
        out["power_dbfs"] = 10 * np.log10(max(energy / received, 1e-30))
    if args.rss:
        out["max_rss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps(out))
    return 0 if got >= args.samples else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
