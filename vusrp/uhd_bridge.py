"""``type=b200`` through a bridge process: the real UHD library under an interpreter where it works.

Debian 12's ``python3-uhd`` is built against NumPy 1.x and cannot stream numpy buffers in
foxhunt's NumPy 2 interpreter (see ``vusrp.b200.numpy_abi_problem``). ``BridgeUSRP`` then
starts ``uhd_bridge_server.py`` under ``python=`` (device arg), else ``$FOXHUNT_UHD_PYTHON``,
else ``/usr/bin/python3``, in isolated mode (``-I``: no ``PYTHONPATH``, nothing of the
project's environment). The bridge owns the real ``uhd.usrp.MultiUSRP`` and its streamers;
this side keeps vusrp's UHD-shaped API, so code is the same whichever way the device runs.

Transport: PAIR sockets over ``ipc://`` in a private (0700) temporary directory, one for
control and one per streamer; JSON messages plus raw sample parts (``uhd_bridge_protocol``),
JSON and raw samples only (no Python object serialisation), bounded sizes. Every wait has a deadline and checks that the bridge is alive, so
a dead or stuck bridge is a ``UHDCompatError`` naming it, never a hang (also in another
thread using another of its streamers). The process is reaped on ``close()``, when the last
object using it is collected, and at interpreter exit; the bridge itself exits when its
parent process is gone. An interpreter that cannot import uhd, numpy or zmq is a
``DeviceNotFound`` naming it.

Test hook: ``$FOXHUNT_UHD_BRIDGE_DEVICE=/path/file.py`` (or ``device_module=``) makes the
bridge load that file's ``MultiUSRP`` instead of UHD's (see ``uhd_bridge_server``).
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zmq

from . import uhd_bridge_protocol as proto
from .args import DeviceArgs
from .errors import ConfigError, DeviceNotFound, InputError, UHDCompatError
from .types import RXMetadata, StreamArgs, StreamCMD, TimeSpec, TuneRequest, TuneResult, TXAsyncMetadata, TXMetadata
from .uhd_bridge_values import (BridgeMetaRange, BridgeSensorValue, RxLookahead, decode_async_metadata,
                                decode_rx_metadata, decode_value, encode_value, flat_buffer)

__all__ = [
    "BridgeUSRP",
    "BridgeProcess",
    "BridgeMetaRange",
    "BridgeSensorValue",
    "bridge_python",
    "DEFAULT_PYTHON",
    "PYTHON_ENV",
    "DEVICE_MODULE_ENV",
    "BRIDGE_KEYS",
    "encode_value",
    "decode_value",
    "decode_rx_metadata",
    "decode_async_metadata",
]

DEFAULT_PYTHON = "/usr/bin/python3"
PYTHON_ENV = "FOXHUNT_UHD_PYTHON"
DEVICE_MODULE_ENV = "FOXHUNT_UHD_BRIDGE_DEVICE"
BRIDGE_KEYS = ("bridge", "python", "bridge_timeout", "device_module")  # device args for vusrp, not for UHD
SERVER = Path(__file__).resolve().parent / "uhd_bridge_server.py"
_SLICE_MS = 100  # how often a wait checks that the bridge is still alive
# starting the interpreter and importing uhd is not a request: it may take longer than a short
# bridge_timeout on a loaded machine (over 1 s beside a two-worker test run, 2026-12-18)
START_TIMEOUT_S = 30.0
_RELEASE_S = 10.0  # how long shutdown waits for another thread to let go of a link (it does within a slice)


def bridge_python(args: DeviceArgs | None = None) -> str:
    """The interpreter for the bridge: ``python=`` arg, else ``$FOXHUNT_UHD_PYTHON``, else ``/usr/bin/python3``."""
    if args is not None and args.get("python"):
        return args["python"]
    return os.environ.get(PYTHON_ENV) or DEFAULT_PYTHON


# the process -------------------------------------------------------------------------
class _State:
    """What must be released when the bridge goes (kept apart so a finalizer can hold it)."""

    def __init__(self) -> None:
        self.popen: subprocess.Popen | None = None
        self.context = zmq.Context()
        self.sockets: list[tuple[zmq.Socket, threading.RLock]] = []  # each with the lock of the link using it
        self.tmpdir = tempfile.mkdtemp(prefix="foxhunt-uhd-")  # mode 0700: only this user reaches the sockets
        self.log_path = Path(self.tmpdir) / "bridge.log"
        self.log = open(self.log_path, "wb")  # noqa: SIM115 - closed in shutdown
        self.lock = threading.Lock()
        self.closed = False

    def log_tail(self, limit: int = 1500) -> str:
        try:
            self.log.flush()
            text = self.log_path.read_bytes()[-limit:].decode(errors="replace").strip()
        except OSError:
            return ""
        return text

    def shutdown(self) -> None:
        """Ask the bridge to exit, close the sockets, reap the process (from any thread, once).

        ZeroMQ sockets are not thread-safe: each is closed holding its link's lock. A link
        in use by another thread is let go within one poll slice (its wait sees ``closed``
        and raises ``UHDCompatError``); the calling thread may hold its own link's lock.
        """
        with self.lock:
            if self.closed:
                return
            self.closed = True
            sockets = list(self.sockets)
        held = [entry for entry in sockets if entry[1].acquire(timeout=_RELEASE_S)]
        popen = self.popen
        try:
            if popen is not None and popen.poll() is None and held and held[0] is sockets[0]:  # the control socket
                try:  # ask first: the bridge releases the radio cleanly
                    sockets[0][0].send_multipart(proto.encode_message({"id": 0, "op": "exit"}), zmq.NOBLOCK)
                except zmq.ZMQError:
                    pass
            for sock, _ in held:
                sock.close(0)
        finally:
            for _, lock in held:
                lock.release()
        if popen is not None:
            for action in (None, popen.terminate, popen.kill):
                if action is not None and popen.poll() is None:
                    action()
                try:
                    popen.wait(timeout=2.0)
                    break
                except subprocess.TimeoutExpired:
                    continue
            if popen.poll() is None:
                popen.wait()
        if len(held) == len(sockets):  # term() would wait for a socket still open
            self.context.term()
        self.log.close()
        shutil.rmtree(self.tmpdir, ignore_errors=True)


class _Link:
    """One PAIR socket to the bridge with deadline-bounded, liveness-checked request/reply."""

    def __init__(self, process: BridgeProcess, sock: zmq.Socket, lock: threading.RLock, what: str) -> None:
        self.process = process
        self.sock = sock
        self.what = what
        self.lock = lock  # shared with _State.shutdown, which closes the socket holding it
        self._ids = itertools.count(1)

    def call(self, op: str, wait_s: float, payload: Any = None, **fields: Any) -> tuple[Any, Any]:
        """Send ``op`` and return (result, payload); remote failures come back as ``_RemoteError``.

        A ZeroMQ failure is a ``UHDCompatError`` (saying the bridge is closed or gone where it is).
        """
        with self.lock:
            try:
                return self._call(op, wait_s, payload, fields)
            except zmq.ZMQError as exc:
                self.process.check_alive(f"{self.what} {op}")
                raise UHDCompatError(f"{self.what} {op}: {self.process.describe()}: {exc}") from exc

    def _call(self, op: str, wait_s: float, payload: Any, fields: dict[str, Any]) -> tuple[Any, Any]:
        self.process.check_alive(f"{self.what} {op}")
        request_id = next(self._ids)
        try:
            parts = proto.encode_message({"id": request_id, "op": op, **fields}, payload)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        deadline = time.monotonic() + wait_s
        self._wait(zmq.POLLOUT, deadline, op)
        self.sock.send_multipart(parts, copy=False)
        while True:
            self._wait(zmq.POLLIN, deadline, op)
            try:
                reply, data = proto.decode_message(self.sock.recv_multipart(copy=False))
            except ValueError as exc:
                raise InputError(f"{self.what} {op}: {exc}") from exc
            if reply.get("id") == request_id:
                break
        if not reply.get("ok"):
            raise _RemoteError(str(reply.get("error")), str(reply.get("message")))
        return reply.get("result"), data

    def _wait(self, event: int, deadline: float, op: str) -> None:
        while not self.sock.poll(_SLICE_MS, event):
            self.process.check_alive(f"{self.what} {op}")
            if time.monotonic() > deadline:
                self.process.fail(f"did not answer {self.what} {op} in time (bridge_timeout=)")


class _RemoteError(Exception):
    """An exception raised in the bridge (class name and message); turned into a vusrp error by the caller."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind, self.message = kind, message

    def to_vusrp(self, where: str) -> Exception:
        if self.kind in ("ValueError", "TypeError", "KeyError", "IndexError", "AttributeError"):
            return ConfigError(f"{where}: {self.kind}: {self.message}")
        return UHDCompatError(f"{where}: {self.kind}: {self.message}")


class BridgeProcess:
    """The bridge process and its control link.

    Parameters
    ----------
    python : str
        The interpreter that runs ``uhd_bridge_server.py`` (its uhd must work with its numpy).
    timeout_s : float
        The longest any request may take beyond its own timeout (opening a B205mini loads
        its FPGA image: several seconds). The bridge's start (its hello) may take the longer of
        this and ``START_TIMEOUT_S``.
    device_module : str, optional
        Test hook: a Python file whose ``MultiUSRP`` the bridge uses instead of UHD's.
    """

    def __init__(self, python: str, timeout_s: float = 60.0, device_module: str | None = None) -> None:
        self.python = python
        self.timeout_s = timeout_s
        self._state = _State()
        self._finalizer = weakref.finalize(self, _State.shutdown, self._state)
        self._stream_ids = itertools.count(1)
        self.hello: dict[str, Any] = {}
        try:
            self.control = _Link(self, *self._bind("control"), "uhd bridge control")
            self._start(device_module)
        except BaseException:
            self.close()
            raise

    @property
    def pid(self) -> int | None:
        return self._state.popen.pid if self._state.popen is not None else None

    def _bind(self, name: str) -> tuple[zmq.Socket, threading.RLock]:
        state = self._state
        lock = threading.RLock()
        with state.lock:
            if state.closed:
                raise UHDCompatError(f"uhd bridge {name}: {self.describe()} is closed")
            sock = state.context.socket(zmq.PAIR)
            state.sockets.append((sock, lock))
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, proto.MAX_PAYLOAD_BYTES + proto.MAX_CONTROL_BYTES)
        sock.bind(f"ipc://{state.tmpdir}/{name}")
        return sock, lock

    def _start(self, device_module: str | None) -> None:
        if not (Path(self.python).is_file() and os.access(self.python, os.X_OK)):
            raise DeviceNotFound(f"type=b200: the uhd bridge interpreter {self.python!r} is not an executable file "
                                 f"(set python= or ${PYTHON_ENV})")
        command = [self.python, "-I", str(SERVER), "--control", f"ipc://{self._state.tmpdir}/control",
                   "--parent", str(os.getpid()), "--private-dir", self._state.tmpdir]
        if device_module:
            command += ["--device-module", str(Path(device_module).resolve())]
        self._state.popen = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=self._state.log,
                                             stderr=subprocess.STDOUT, cwd=self._state.tmpdir)
        deadline = time.monotonic() + max(self.timeout_s, START_TIMEOUT_S)
        sock = self.control.sock
        while not sock.poll(_SLICE_MS, zmq.POLLIN):
            if self._state.popen.poll() == proto.EXIT_MISSING_MODULE:
                tail = self._state.log_tail()
                raise DeviceNotFound(f"type=b200: the uhd bridge interpreter {self.python} cannot import the modules "
                                     f"the bridge needs (uhd, numpy, zmq: Debian's python3-uhd, python3-numpy, "
                                     f"python3-zmq); set python= or ${PYTHON_ENV}"
                                     + (f"; it said:\n{tail}" if tail else ""))
            self.check_alive("uhd bridge start")
            if time.monotonic() > deadline:
                self.fail("did not say hello in time")
        try:
            hello, _ = proto.decode_message(sock.recv_multipart())
        except ValueError as exc:
            raise UHDCompatError(f"uhd bridge ({self.python}): bad hello: {exc}") from exc
        if hello.get("op") != "hello" or hello.get("protocol") != proto.PROTOCOL_VERSION:
            raise UHDCompatError(f"uhd bridge ({self.python}): speaks {hello!r}, not protocol {proto.PROTOCOL_VERSION}")
        self.hello = hello

    def describe(self) -> str:
        return f"the uhd bridge ({self.python}, pid {self.pid})"

    def check_alive(self, during: str) -> None:
        """Raise ``UHDCompatError`` (with the bridge's last output) if the bridge is gone or closed."""
        if self._state.closed:
            raise UHDCompatError(f"{during}: {self.describe()} is closed")
        popen = self._state.popen
        if popen is not None and popen.poll() is not None:
            tail = self._state.log_tail()
            raise UHDCompatError(f"{during}: {self.describe()} exited with status {popen.returncode}"
                                 + (f"; its last output:\n{tail}" if tail else ""))

    def fail(self, why: str) -> None:
        """Stop a bridge that stopped answering, and raise ``UHDCompatError`` saying so."""
        what = self.describe()
        tail = self._state.log_tail()
        self.close()
        raise UHDCompatError(f"{what} {why}; it was stopped" + (f"; its last output:\n{tail}" if tail else ""))

    def open_stream(self, direction: str, stream_args: StreamArgs) -> tuple[_Link, dict]:
        """A new streamer in the bridge and the link that serves it."""
        link = _Link(self, *self._bind(f"{direction}-{next(self._stream_ids)}"), f"uhd bridge {direction} streamer")
        addr = link.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        try:
            result, _ = self.control.call(f"get_{direction}_stream", self.timeout_s,
                                          stream_args=encode_value(stream_args), addr=addr)
        except _RemoteError as exc:
            raise exc.to_vusrp(f"get_{direction}_stream") from None
        return link, result

    def mirror(self, kind: str, value: Any) -> Any:
        """Build the real uhd type of *kind* from the JSON *value* in the bridge and read it back.

        The protocol's round-trip check (no device needed): kinds ``time_spec``, ``tune_request``,
        ``tune_result``, ``stream_args``, ``stream_cmd``, ``tx_metadata``, ``rx_metadata`` (a
        fresh struct) and ``enums`` (*value*: names of ``uhd.types`` enums).
        """
        try:
            result, _ = self.control.call("mirror", self.timeout_s, kind=kind, value=value)
        except _RemoteError as exc:
            raise exc.to_vusrp(f"mirror {kind}") from None
        return result

    @property
    def closed(self) -> bool:
        return self._state.closed

    def close(self) -> None:
        """Stop the bridge (asks, then terminates, then kills) and release everything."""
        self._finalizer()


# the device ------------------------------------------------------------------------------
class _BridgeStreamer:
    def __init__(self, link: _Link, info: dict, cpu_format: str) -> None:
        self._link = link
        self._max = int(info["max_num_samps"])
        self._cpu_format = cpu_format
        self._margin_s = link.process.timeout_s

    def get_max_num_samps(self) -> int:
        """Samples per packet of the real streamer."""
        return self._max

    def get_num_channels(self) -> int:
        """Always 1 (vusrp devices have one channel)."""
        return 1

    def close(self) -> None:
        """End the streamer in the bridge (the device stays open)."""
        if not self._link.process.closed:
            try:
                self._link.call("close", self._margin_s)
            except (_RemoteError, UHDCompatError):
                pass


class _BridgeRxStreamer(_BridgeStreamer):
    """UHD's RX streamer in the bridge; on an overflow it also counts the lost samples.

    UHD reports an overflow with no count; the next ``recv`` carries the time of the next
    good sample. To give vusrp's ``RXMetadata.lost_samples`` at the overflow itself (as the
    virtual devices do), the overflow's ``recv`` makes that next ``recv`` at once, holds its
    result for the caller's next call, and reports the gap in samples (``RxLookahead``, the
    same as the in-process adapter's).
    """

    def __init__(self, link: _Link, info: dict, cpu_format: str, rate_hz: Callable[[], float]) -> None:
        super().__init__(link, info, cpu_format)
        self._lookahead = RxLookahead(self._fetch, rate_hz, cpu_format, proto.MAX_SAMPLES_PER_CALL)

    def _fetch(self, dest: np.ndarray, metadata: RXMetadata, timeout: float) -> int:
        want = dest.shape[0]
        try:
            result, data = self._link.call("recv", float(timeout) + self._margin_s, nsamps=want,
                                           timeout=float(timeout))
        except _RemoteError as exc:
            raise exc.to_vusrp("recv") from None
        n = int(result["n"])
        raw = memoryview(data if data is not None else b"")
        size = proto.SAMPLE_BYTES[self._cpu_format]
        if not 0 <= n <= want or raw.nbytes != n * size:
            raise InputError(f"uhd bridge recv: {n} samples in {raw.nbytes} bytes for a {want}-sample request")
        decode_rx_metadata(result["md"], metadata)
        samples = np.frombuffer(raw, np.complex64 if self._cpu_format == "fc32" else np.int16)
        dest[:n] = samples if self._cpu_format == "fc32" else samples.reshape(-1, 2)
        return n

    def recv(self, buffer: np.ndarray, metadata: RXMetadata, timeout: float = 0.1) -> int:
        """UHD's ``recv`` in the bridge: fill *buffer*, return how many samples."""
        return self._lookahead.recv(buffer, metadata, timeout)

    def issue_stream_cmd(self, cmd: StreamCMD) -> None:
        try:
            self._link.call("issue_stream_cmd", self._margin_s, cmd=encode_value(cmd))
        except _RemoteError as exc:
            raise exc.to_vusrp("issue_stream_cmd") from None


class _BridgeTxStreamer(_BridgeStreamer):
    def send(self, buffer: np.ndarray, metadata: TXMetadata, timeout: float = 0.1) -> int:
        """UHD's ``send`` in the bridge; returns how many samples UHD took.

        A buffer over one message's limit (``MAX_SAMPLES_PER_CALL``) goes as several sends
        of one burst: start of burst and time on the first, end of burst on the last. It
        stops early only where UHD takes fewer samples than it was given (its timeout).
        """
        samples = flat_buffer(buffer, self._cpu_format, "send")
        total, limit, sent = samples.shape[0], proto.MAX_SAMPLES_PER_CALL, 0
        while True:
            piece = np.ascontiguousarray(samples[sent:sent + limit])
            first, last = sent == 0, sent + piece.shape[0] >= total
            md = metadata if first and last else TXMetadata(
                has_time_spec=metadata.has_time_spec and first, time_spec=metadata.time_spec if first else TimeSpec(),
                start_of_burst=metadata.start_of_burst and first, end_of_burst=metadata.end_of_burst and last)
            n = self._send(piece, md, timeout)
            sent += n
            if last or n < piece.shape[0]:
                return sent

    def _send(self, piece: np.ndarray, metadata: TXMetadata, timeout: float) -> int:
        try:
            result, _ = self._link.call("send", float(timeout) + self._margin_s,
                                        payload=piece.reshape(-1).view(np.uint8), md=encode_value(metadata),
                                        timeout=float(timeout))
        except _RemoteError as exc:
            raise exc.to_vusrp("send") from None
        n = int(result["n"])
        if not 0 <= n <= piece.shape[0]:
            raise InputError(f"uhd bridge send: UHD took {n} of {piece.shape[0]} samples")
        return n

    def recv_async_msg(self, async_metadata: TXAsyncMetadata, timeout: float = 0.1) -> bool:
        try:
            result, _ = self._link.call("recv_async_msg", float(timeout) + self._margin_s, timeout=float(timeout))
        except _RemoteError as exc:
            raise exc.to_vusrp("recv_async_msg") from None
        if not result["got"]:
            return False
        decode_async_metadata(result["md"], async_metadata)
        return True


class BridgeUSRP:
    """A real USRP (B200 family) behind the vusrp device API, run by a bridge process.

    Parameters
    ----------
    args : DeviceArgs
        ``type=b200`` and UHD's own keys (``serial=``, ``master_clock_rate=`` ...), plus
        vusrp's ``python=`` (the bridge interpreter), ``bridge_timeout=`` (seconds, default
        60) and ``device_module=`` (test hook); these and ``clock=``/``bridge=`` are not
        passed to UHD.

    Raises
    ------
    DeviceNotFound
        No USRP matches (UHD's message), or no interpreter to run the bridge.
    UHDCompatError
        The bridge could not start or died.
    """

    def __init__(self, args: DeviceArgs) -> None:
        self.args = args
        timeout_s = args.float("bridge_timeout", 60.0, minimum=1.0, maximum=3600.0)
        module = args.get("device_module") or os.environ.get(DEVICE_MODULE_ENV) or None
        self._process = BridgeProcess(bridge_python(args), timeout_s, module)
        self._methods = frozenset(self._process.hello.get("methods", ()))
        uhd_args = ",".join(f"{k}={v}" for k, v in args.items() if k not in ("clock", *BRIDGE_KEYS))
        try:
            self._process.control.call("open", timeout_s, args=uhd_args)
        except _RemoteError as exc:
            self._process.close()
            raise DeviceNotFound(f"no USRP matches {uhd_args!r}: {exc.message}") from None
        except BaseException:
            self._process.close()
            raise

    @property
    def bridge_pid(self) -> int | None:
        """The bridge process's id (None once closed)."""
        return None if self._process.closed else self._process.pid

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        try:
            result, _ = self._process.control.call("call", self._process.timeout_s, method=method,
                                                   args=encode_value(list(args)),
                                                   kwargs={str(k): encode_value(v) for k, v in kwargs.items()})
        except _RemoteError as exc:
            raise exc.to_vusrp(f"MultiUSRP.{method}") from None
        return decode_value(result)

    def __getattr__(self, name: str) -> Any:
        # every other MultiUSRP method runs in the bridge, its arguments (keywords too) and result mapped
        if name.startswith("_") or name not in self.__dict__.get("_methods", ()):
            raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

        def method(*args: Any, **kwargs: Any) -> Any:
            return self._call(name, *args, **kwargs)

        method.__name__ = method.__qualname__ = name
        return method

    def set_rx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        request = tune_request if isinstance(tune_request, TuneRequest) else TuneRequest(float(tune_request))
        return self._call("set_rx_freq", request, chan)

    def set_tx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        request = tune_request if isinstance(tune_request, TuneRequest) else TuneRequest(float(tune_request))
        return self._call("set_tx_freq", request, chan)

    def get_rx_stream(self, stream_args: StreamArgs) -> _BridgeRxStreamer:
        link, info = self._process.open_stream("rx", stream_args)
        chan = int(stream_args.channels[0])
        return _BridgeRxStreamer(link, info, stream_args.cpu_format, lambda: float(self._call("get_rx_rate", chan)))

    def get_tx_stream(self, stream_args: StreamArgs) -> _BridgeTxStreamer:
        link, info = self._process.open_stream("tx", stream_args)
        return _BridgeTxStreamer(link, info, stream_args.cpu_format)

    def close(self) -> None:
        """Release the radio and stop the bridge process."""
        self._process.close()

    def __enter__(self) -> BridgeUSRP:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

