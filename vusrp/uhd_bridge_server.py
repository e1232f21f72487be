"""The UHD bridge process: owns the real ``uhd.usrp.MultiUSRP`` where the uhd bindings work.

Run by ``vusrp.uhd_bridge`` as ``PYTHON -I uhd_bridge_server.py --control ADDR --parent PID``
under an interpreter whose NumPy matches the uhd bindings (Debian's ``/usr/bin/python3``
for Debian's ``python3-uhd``). It imports only the standard library, numpy, pyzmq, uhd and
``uhd_bridge_protocol.py`` (loaded by path; nothing of the vusrp package, so the project's
own NumPy never enters this interpreter).

It connects a PAIR socket to the client's control address, says hello, then serves
requests (see ``uhd_bridge_protocol``). Each streamer gets its own PAIR socket and thread,
so RX and TX stream at once. It exits when told, when the control socket reports a broken
message it cannot answer, or when its parent process is gone. If the interpreter cannot
import uhd, numpy or zmq it exits with ``EXIT_MISSING_MODULE`` (the client's ``DeviceNotFound``).

Test hook: ``--device-module PATH`` loads a Python file whose ``MultiUSRP`` replaces
``uhd.usrp.MultiUSRP`` (it may also provide ``RXMetadata`` / ``TXAsyncMetadata``
factories, since the real types' fields are read-only from Python). The tests use it to
stream a known sequence without hardware; real hardware is never needed for it.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

__all__ = ["main", "Bridge"]

_HERE = Path(__file__).resolve().parent


def _load_file(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


proto = _load_file("foxhunt_uhd_bridge_protocol", _HERE / "uhd_bridge_protocol.py")
TAG = proto.TAG


class Codec:
    """Tagged JSON values to and from the real ``uhd`` types."""

    def __init__(self, uhd) -> None:
        self.uhd = uhd
        self.types = uhd.types

    # to uhd -------------------------------------------------------------------------
    def time_spec(self, value: dict):
        return self.types.TimeSpec(int(value["full"]), float(value["frac"]))

    def tune_request(self, value: dict):
        out = self.types.TuneRequest(float(value["target_freq"]))
        out.rf_freq_policy = self.types.TuneRequestPolicy.__members__[value["rf_freq_policy"]]
        out.dsp_freq_policy = self.types.TuneRequestPolicy.__members__[value["dsp_freq_policy"]]
        out.rf_freq = float(value["rf_freq"])
        out.dsp_freq = float(value["dsp_freq"])
        if value.get("args"):
            out.args = self.types.DeviceAddr(str(value["args"]))
        return out

    def stream_cmd(self, value: dict):
        out = self.types.StreamCMD(self.types.StreamMode.__members__[value["stream_mode"]])
        out.num_samps = int(value["num_samps"])
        out.stream_now = bool(value["stream_now"])
        out.time_spec = self.time_spec(value["time_spec"])
        return out

    def stream_args(self, value: dict):
        out = self.uhd.usrp.StreamArgs(str(value["cpu_format"]), str(value["otw_format"]))
        out.args = self.types.DeviceAddr(str(value.get("args", "")))
        out.channels = [int(c) for c in value.get("channels", [0])]
        return out

    def tx_metadata(self, value: dict):
        out = self.types.TXMetadata()
        out.has_time_spec = bool(value["has_time_spec"])
        out.time_spec = self.time_spec(value["time_spec"])
        out.start_of_burst = bool(value["start_of_burst"])
        out.end_of_burst = bool(value["end_of_burst"])
        return out

    def tune_result(self, value: dict):
        out = self.types.TuneResult()
        for name in ("clipped_rf_freq", "target_rf_freq", "actual_rf_freq", "target_dsp_freq", "actual_dsp_freq"):
            setattr(out, name, float(value[name]))
        return out

    def to_uhd(self, value: Any) -> Any:
        """A JSON argument to what a ``MultiUSRP`` method takes (tagged objects become uhd types)."""
        if isinstance(value, list):
            return [self.to_uhd(v) for v in value]
        if not isinstance(value, dict):
            return value
        kind = value.get(TAG)
        makers = {"TimeSpec": self.time_spec, "TuneRequest": self.tune_request, "StreamCMD": self.stream_cmd,
                  "TuneResult": self.tune_result}
        if kind in makers:
            return makers[kind](value)
        if kind == "DeviceAddr":
            return self.types.DeviceAddr(",".join(f"{k}={v}" for k, v in value["items"].items()))
        raise ValueError(f"uhd bridge: argument tag {kind!r} is not a known UHD type")

    # from uhd -----------------------------------------------------------------------
    @staticmethod
    def from_time_spec(ts) -> dict:
        return {TAG: "TimeSpec", "full": int(ts.get_full_secs()), "frac": float(ts.get_frac_secs())}

    def from_tune_request(self, request) -> dict:
        return {TAG: "TuneRequest", "target_freq": float(request.target_freq), "rf_freq": float(request.rf_freq),
                "dsp_freq": float(request.dsp_freq), "rf_freq_policy": request.rf_freq_policy.name,
                "dsp_freq_policy": request.dsp_freq_policy.name, "args": request.args.to_string()}

    def from_stream_args(self, args) -> dict:
        return {"cpu_format": args.cpu_format, "otw_format": args.otw_format, "args": args.args.to_string(),
                "channels": [int(c) for c in args.channels]}

    def from_stream_cmd(self, cmd, mode) -> dict:
        # the bindings do not expose stream_mode for reading: the member the struct was built with is reported
        return {TAG: "StreamCMD", "stream_mode": mode.name, "num_samps": int(cmd.num_samps),
                "stream_now": bool(cmd.stream_now), "time_spec": self.from_time_spec(cmd.time_spec)}

    def from_tx_metadata(self, md) -> dict:
        return {"has_time_spec": bool(md.has_time_spec), "time_spec": self.from_time_spec(md.time_spec),
                "start_of_burst": bool(md.start_of_burst), "end_of_burst": bool(md.end_of_burst)}

    def from_rx_metadata(self, md) -> dict:
        return {"has_time_spec": bool(md.has_time_spec), "time_spec": self.from_time_spec(md.time_spec),
                "more_fragments": bool(md.more_fragments), "start_of_burst": bool(md.start_of_burst),
                "end_of_burst": bool(md.end_of_burst), "out_of_sequence": bool(md.out_of_sequence),
                "error_code": int(md.error_code)}

    def from_async_metadata(self, md) -> dict:
        return {"channel": int(md.channel), "has_time_spec": bool(md.has_time_spec),
                "time_spec": self.from_time_spec(md.time_spec), "event_code": int(md.event_code)}

    def from_uhd(self, value: Any) -> Any:
        """A ``MultiUSRP`` method's result as JSON (uhd types become tagged objects)."""
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        if isinstance(value, (list, tuple)):
            return [self.from_uhd(v) for v in value]
        if isinstance(value, dict):
            return {str(k): self.from_uhd(v) for k, v in value.items()}
        t = self.types
        if isinstance(value, t.TimeSpec):
            return self.from_time_spec(value)
        if isinstance(value, t.TuneResult):
            return {TAG: "TuneResult", **{name: float(getattr(value, name)) for name in (
                "clipped_rf_freq", "target_rf_freq", "actual_rf_freq", "target_dsp_freq", "actual_dsp_freq")}}
        if isinstance(value, t.TuneRequest):
            return self.from_tune_request(value)
        if isinstance(value, (t.MetaRange, t.Range)):  # these bindings do not iterate a meta range's parts
            return {TAG: "MetaRange", "ranges": [[float(value.start()), float(value.stop()), float(value.step())]]}
        if isinstance(value, t.SensorValue):
            return {TAG: "SensorValue", "name": value.name, "value": value.value, "unit": value.unit,
                    "type": str(value.type).rsplit(".", 1)[-1], "pp": str(value)}
        if isinstance(value, t.DeviceAddr):
            return {TAG: "DeviceAddr", "items": dict(value.to_dict())}
        raise TypeError(f"a {type(value).__name__} cannot cross the uhd bridge")


class Bridge:
    """Serves one client: the device, its streamers and the control socket."""

    def __init__(self, control_addr: str, parent_pid: int, device_module: str | None) -> None:
        import numpy as np
        import uhd
        import zmq

        self.np, self.uhd, self.zmq = np, uhd, zmq
        self.codec = Codec(uhd)
        self.parent_pid = parent_pid
        self.module = _load_file("foxhunt_uhd_bridge_device", Path(device_module)) if device_module else None
        source = self.module if self.module is not None else uhd.usrp
        self.factory = source.MultiUSRP
        self.rx_metadata = getattr(self.module, "RXMetadata", uhd.types.RXMetadata)
        self.async_metadata = getattr(self.module, "TXAsyncMetadata", uhd.types.TXAsyncMetadata)
        self.methods = {n for n in dir(self.factory) if not n.startswith("_") and callable(getattr(self.factory, n))}
        self.context = zmq.Context()
        self.control = self._socket(control_addr)
        self.usrp = None
        self.streams: dict[int, threading.Thread] = {}
        self.stopping = threading.Event()

    def _socket(self, addr: str):
        sock = self.context.socket(self.zmq.PAIR)
        sock.setsockopt(self.zmq.LINGER, 0)
        sock.setsockopt(self.zmq.MAXMSGSIZE, proto.MAX_PAYLOAD_BYTES + proto.MAX_CONTROL_BYTES)
        sock.connect(addr)
        return sock

    @staticmethod
    def _error(request_id: Any, exc: BaseException) -> dict:
        return {"id": request_id, "ok": False, "error": type(exc).__name__, "message": str(exc) or repr(exc)}

    def serve(self) -> int:
        """The control loop; returns the exit status."""
        zmq = self.zmq
        self.control.send_multipart(proto.encode_message({
            "op": "hello", "pid": os.getpid(), "protocol": proto.PROTOCOL_VERSION, "python": sys.version.split()[0],
            "numpy": self.np.__version__, "uhd": str(getattr(self.uhd, "__version__", "")),
            "device_module": bool(self.module), "methods": sorted(self.methods)}))
        poller = zmq.Poller()
        poller.register(self.control, zmq.POLLIN)
        while not self.stopping.is_set():
            if not poller.poll(200):
                if os.getppid() != self.parent_pid:
                    return 3  # the client is gone: nobody to serve
                continue
            try:
                request, _ = proto.decode_message(self.control.recv_multipart())
            except ValueError as exc:
                self.control.send_multipart(proto.encode_message(self._error(None, exc)))
                continue
            reply = self._handle_control(request)
            try:
                self.control.send_multipart(proto.encode_message(reply))
            except ValueError as exc:
                self.control.send_multipart(proto.encode_message(self._error(request.get("id"), exc)))
        return 0

    def _handle_control(self, request: dict) -> dict:
        request_id = request.get("id")
        op = request.get("op")
        try:
            if op == "open":
                self.usrp = self.factory(str(request["args"]))
                result: Any = {"pp_string": _safe(lambda: self.usrp.get_pp_string())}
            elif op == "call":
                result = self._call(str(request["method"]), request.get("args", []), request.get("kwargs", {}))
            elif op in ("get_rx_stream", "get_tx_stream"):
                result = self._open_stream(op, request)
            elif op == "mirror":
                result = self._mirror(str(request["kind"]), request["value"])
            elif op == "exit":
                self.stopping.set()
                result = None
            else:
                raise ValueError(f"uhd bridge: unknown op {op!r}")
        except Exception as exc:  # noqa: BLE001 - every failure goes back to the client, named
            return self._error(request_id, exc)
        return {"id": request_id, "ok": True, "result": result}

    def _need_usrp(self):
        if self.usrp is None:
            raise RuntimeError("uhd bridge: no device is open")
        return self.usrp

    def _call(self, method: str, args: list, kwargs: dict) -> Any:
        if method not in self.methods or method in ("get_rx_stream", "get_tx_stream"):
            raise AttributeError(f"MultiUSRP has no method {method!r} callable through the bridge")
        usrp = self._need_usrp()
        out = getattr(usrp, method)(*self.codec.to_uhd(args), **{k: self.codec.to_uhd(v) for k, v in kwargs.items()})
        return self.codec.from_uhd(out)

    def _mirror(self, kind: str, value: Any) -> Any:
        """Build the real uhd type from *value* and read it back (the protocol's round-trip check)."""
        c = self.codec
        if kind == "time_spec":
            return c.from_time_spec(c.time_spec(value))
        if kind == "tune_request":
            return c.from_tune_request(c.tune_request(value))
        if kind == "tune_result":
            return c.from_uhd(c.tune_result(value))
        if kind == "stream_args":
            return c.from_stream_args(c.stream_args(value))
        if kind == "stream_cmd":
            return c.from_stream_cmd(c.stream_cmd(value), c.types.StreamMode.__members__[value["stream_mode"]])
        if kind == "tx_metadata":
            return c.from_tx_metadata(c.tx_metadata(value))
        if kind == "rx_metadata":  # a fresh struct, as recv starts from
            md = c.types.RXMetadata()
            return {**c.from_rx_metadata(md), "strerror": md.strerror()}
        if kind == "enums":
            return {name: {k: int(v) for k, v in getattr(c.types, name).__members__.items()} for name in value}
        raise ValueError(f"uhd bridge: nothing to mirror for {kind!r}")

    def _open_stream(self, op: str, request: dict) -> dict:
        usrp = self._need_usrp()
        stream_args = request["stream_args"]
        cpu_format = str(stream_args["cpu_format"])
        if cpu_format not in proto.SAMPLE_BYTES:
            raise ValueError(f"uhd bridge: cpu_format {cpu_format!r} must be one of {sorted(proto.SAMPLE_BYTES)}")
        streamer = getattr(usrp, op)(self.codec.stream_args(stream_args))
        sock = self._socket(str(request["addr"]))
        serve = self._serve_rx if op == "get_rx_stream" else self._serve_tx
        thread = threading.Thread(target=self._stream_loop, args=(sock, serve, streamer, cpu_format),
                                  name=f"uhd-bridge-{op}", daemon=True)
        self.streams[id(thread)] = thread
        thread.start()
        return {"max_num_samps": int(streamer.get_max_num_samps()), "num_channels": _safe(
            lambda: int(streamer.get_num_channels()))}

    def _stream_loop(self, sock, serve, streamer, cpu_format: str) -> None:
        zmq = self.zmq
        poller = zmq.Poller()
        poller.register(sock, zmq.POLLIN)
        try:
            while not self.stopping.is_set():
                if not poller.poll(200):
                    continue
                try:
                    request, payload = proto.decode_message(sock.recv_multipart(copy=False))
                except ValueError as exc:
                    sock.send_multipart(proto.encode_message(self._error(None, exc)))
                    continue
                if request.get("op") == "close":
                    sock.send_multipart(proto.encode_message({"id": request.get("id"), "ok": True, "result": None}))
                    return
                try:
                    result, out = serve(streamer, cpu_format, request, payload)
                    parts = proto.encode_message({"id": request.get("id"), "ok": True, "result": result}, out)
                except Exception as exc:  # noqa: BLE001 - named back to the client
                    parts = proto.encode_message(self._error(request.get("id"), exc))
                sock.send_multipart(parts, copy=False)
        finally:
            sock.close(0)

    def _buffer(self, cpu_format: str, n: int):
        # one element per sample: UHD's bindings count a 1-D buffer's elements as samples
        return self.np.empty(n, self.np.complex64 if cpu_format == "fc32" else self.np.uint32)

    def _serve_rx(self, streamer, cpu_format: str, request: dict, payload) -> tuple[Any, Any]:
        op = request.get("op")
        if op == "recv":
            n = int(request["nsamps"])
            if not 0 <= n <= proto.MAX_SAMPLES_PER_CALL:
                raise ValueError(f"uhd bridge: recv of {n} samples is outside [0, {proto.MAX_SAMPLES_PER_CALL}]")
            buffer = self._buffer(cpu_format, n)
            md = self.rx_metadata()
            got = int(streamer.recv(buffer, md, float(request["timeout"])))
            return {"n": got, "md": self.codec.from_rx_metadata(md)}, memoryview(buffer[:got]).cast("B")
        if op == "issue_stream_cmd":
            streamer.issue_stream_cmd(self.codec.stream_cmd(request["cmd"]))
            return None, None
        raise ValueError(f"uhd bridge: unknown RX stream op {op!r}")

    def _serve_tx(self, streamer, cpu_format: str, request: dict, payload) -> tuple[Any, Any]:
        op = request.get("op")
        if op == "send":
            raw = memoryview(payload if payload is not None else b"")
            size = proto.SAMPLE_BYTES[cpu_format]
            if raw.nbytes % size:
                raise ValueError(f"uhd bridge: send payload of {raw.nbytes} bytes is not whole {cpu_format} samples")
            buffer = self.np.frombuffer(raw, self.np.complex64 if cpu_format == "fc32" else self.np.uint32)
            sent = int(streamer.send(buffer, self.codec.tx_metadata(request["md"]), float(request["timeout"])))
            return {"n": sent}, None
        if op == "recv_async_msg":
            md = self.async_metadata()
            got = bool(streamer.recv_async_msg(md, float(request["timeout"])))
            return {"got": got, "md": self.codec.from_async_metadata(md) if got else None}, None
        raise ValueError(f"uhd bridge: unknown TX stream op {op!r}")

    def close(self) -> None:
        self.stopping.set()
        for thread in list(self.streams.values()):
            thread.join(timeout=1.0)
        self.usrp = None
        self.control.close(0)
        self.context.term()


def _safe(fn):
    try:
        return fn()
    except Exception:  # noqa: BLE001 - an optional extra (a fake may lack it)
        return None


def main(argv: list[str] | None = None) -> int:
    """Run the bridge (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--control", required=True, help="the client's control address (ipc:// or tcp://127.0.0.1)")
    parser.add_argument("--parent", type=int, required=True, help="the client's pid: exit when it is gone")
    parser.add_argument("--device-module", help="test hook: a Python file whose MultiUSRP replaces uhd's")
    parser.add_argument("--private-dir", help="the client's socket directory: removed here if the client dies")
    args = parser.parse_args(argv)
    try:
        import numpy  # noqa: F401 - what the bridge needs, before anything else
        import uhd  # noqa: F401
        import zmq  # noqa: F401
    except ImportError as exc:  # this interpreter has no uhd (or numpy, or zmq): no device here
        print(f"uhd bridge: {sys.executable} cannot import {exc.name or 'a module it needs'}: {exc}", flush=True)
        return proto.EXIT_MISSING_MODULE
    try:
        bridge = Bridge(args.control, args.parent, args.device_module)
    except Exception:  # noqa: BLE001 - the client shows this output when the bridge exits
        traceback.print_exc()
        return 2
    try:
        status = bridge.serve()
    finally:
        bridge.close()
    if status == 3 and args.private_dir:  # the client died without cleaning up: do it for it
        shutil.rmtree(args.private_dir, ignore_errors=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
