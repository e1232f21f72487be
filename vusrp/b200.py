"""``type=b200``: the vusrp device API backed by the real UHD library (a USRP B205mini).

The adapter converts vusrp's UHD-shaped types to and from the real ``uhd`` module's
types (``to_uhd_*`` / ``from_uhd_*``), so application code is the same for a virtual and
a real radio. Without hardware, opening raises ``DeviceNotFound`` with UHD's reason.

NumPy ABI: Debian 12's ``python3-uhd`` (``libpyuhd``) is compiled against NumPy 1.x. Imported
into an interpreter running NumPy 2, NumPy prints "A module that was compiled using NumPy 1.x
cannot be run in NumPy 2..." and the module's NumPy C API stays uninitialised: the plain types
(``TimeSpec``, ``TuneRequest``, metadata) work, but ``recv``/``send`` on numpy buffers would
crash the interpreter. ``numpy_abi_problem`` detects this from the binary itself (a module
built against NumPy 2 headers names ``numpy._core``; one built against 1.x only ``numpy.core``)
and the in-process adapter's ``get_rx_stream``/``get_tx_stream`` refuse with ``UHDCompatError``
naming cause and fix.

So ``B200USRP(args)`` (what ``vusrp.open("type=b200,...")`` builds) picks where UHD runs:

* ``bridge=auto`` (default): in this process if ``uhd`` imports here without the ABI problem,
  otherwise through ``vusrp.uhd_bridge.BridgeUSRP``, a bridge process under an interpreter
  where uhd streams (``python=``, else ``$FOXHUNT_UHD_PYTHON``, else ``/usr/bin/python3``);
* ``bridge=1`` (or any ``python=``): always the bridge; ``bridge=0``: always in process.

Both give the same API and the same ``DeviceNotFound`` (UHD's message) without hardware:
the same sample buffers (complex64 for ``fc32``, int16 ``(n, 2)`` for ``sc16``, handed to UHD
as one element per sample), the same ``RXMetadata.lost_samples`` at an overflow
(``uhd_bridge_values.RxLookahead``), and vusrp's ``TimeSpec``/``TuneRequest``/``StreamCMD``
mapped to and from UHD's in every ``MultiUSRP`` method, keyword arguments included.
"""

from __future__ import annotations

import contextlib
import io
import logging
import mmap
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .args import DeviceArgs
from .errors import DeviceNotFound, InputError, UHDCompatError
from .types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                    TuneRequestPolicy, TuneResult, TXAsyncMetadata, TXMetadata, TXMetadataEventCode)
from .uhd_bridge_values import RxLookahead, flat_buffer

__all__ = [
    "B200USRP",
    "use_bridge",
    "load_uhd",
    "numpy_abi_problem",
    "check_streaming",
    "to_uhd_time_spec",
    "from_uhd_time_spec",
    "to_uhd_tune_request",
    "from_uhd_tune_result",
    "to_uhd_stream_args",
    "to_uhd_stream_cmd",
    "from_uhd_rx_metadata",
    "to_uhd_tx_metadata",
    "from_uhd_async_metadata",
]


log = logging.getLogger(__name__)
_NUMPY1_NOTE = "compiled using NumPy 1.x"
_import_note = ""  # what NumPy printed while we imported uhd (empty if someone imported it first)


def load_uhd():
    """The real ``uhd`` module, or ``DeviceNotFound`` saying how to get it.

    NumPy's ABI complaint during the import is captured (logged at debug level) rather than
    printed: ``check_streaming`` turns it into a clear error where it matters.
    """
    global _import_note
    if "uhd" in sys.modules:
        return sys.modules["uhd"]
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            import uhd
    except Exception as exc:  # ImportError, or a broken binary module
        raise DeviceNotFound(f"type=b200 needs the uhd python module (Debian's python3-uhd): {exc}") from exc
    _import_note = captured.getvalue()
    if _import_note:
        log.debug("importing uhd printed: %s", _import_note)
    return uhd


def _libpyuhd_path(uhd) -> Path | None:
    lib = sys.modules.get("uhd.libpyuhd") or getattr(uhd, "libpyuhd", None)
    path = getattr(lib, "__file__", None)
    return Path(path) if path else None


def numpy_abi_problem(library: str | Path | None = None, numpy_version: str | None = None) -> str | None:
    """Why the uhd binary cannot stream numpy buffers in this interpreter, or None if it can.

    Parameters
    ----------
    library : path, optional
        The compiled bindings (default: the loaded ``uhd.libpyuhd``).
    numpy_version : str, optional
        The running NumPy's version (default: ``numpy.__version__``).
    """
    numpy_version = numpy_version or np.__version__
    if int(numpy_version.split(".")[0]) < 2:
        return None  # NumPy 1.x runs modules built against 1.x and against 2.x headers
    if library is None:
        library = _libpyuhd_path(load_uhd())
        if library is None:
            return None
    library = Path(library)
    with open(library, "rb") as handle, mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as image:
        built_for_numpy2 = image.find(b"numpy._core") >= 0
        uses_numpy = image.find(b"numpy.core") >= 0
    if built_for_numpy2 or not uses_numpy:
        return None
    return (f"the uhd python bindings {library.resolve()} were compiled against NumPy 1.x, but this interpreter runs "
            f"NumPy {numpy_version}: their NumPy C API is not initialised, so recv/send on numpy buffers would "
            f"crash. Fix: run under an interpreter with NumPy < 2 (e.g. Debian's /usr/bin/python3 with "
            f"python3-numpy, or a virtual environment with 'numpy<2'), or rebuild UHD's python bindings "
            f"(libpyuhd) against NumPy >= 2.")


def check_streaming(library: str | Path | None = None, numpy_version: str | None = None) -> None:
    """Raise ``UHDCompatError`` if the uhd bindings cannot stream here (see ``numpy_abi_problem``)."""
    problem = numpy_abi_problem(library, numpy_version)
    if problem is not None:
        raise UHDCompatError(problem)


def to_uhd_time_spec(ts: TimeSpec):
    return load_uhd().types.TimeSpec(ts.get_full_secs(), ts.get_frac_secs())


def from_uhd_time_spec(uts) -> TimeSpec:
    return TimeSpec(uts.get_full_secs(), uts.get_frac_secs())


def _uhd_policy(uhd, policy: TuneRequestPolicy):
    return uhd.types.TuneRequestPolicy.__members__[TuneRequestPolicy(policy).name]


def to_uhd_tune_request(request: TuneRequest):
    uhd = load_uhd()
    out = uhd.types.TuneRequest(request.target_freq)
    out.rf_freq_policy = _uhd_policy(uhd, request.rf_freq_policy)
    out.dsp_freq_policy = _uhd_policy(uhd, request.dsp_freq_policy)
    out.rf_freq = request.rf_freq
    out.dsp_freq = request.dsp_freq
    if request.args:
        out.args = uhd.types.DeviceAddr(request.args)
    return out


def from_uhd_tune_result(result) -> TuneResult:
    return TuneResult(result.clipped_rf_freq, result.target_rf_freq, result.actual_rf_freq, result.target_dsp_freq,
                      result.actual_dsp_freq)


def to_uhd_stream_args(stream_args: StreamArgs):
    uhd = load_uhd()
    out = uhd.usrp.StreamArgs(stream_args.cpu_format, stream_args.otw_format)
    out.args = uhd.types.DeviceAddr(stream_args.args)
    out.channels = list(stream_args.channels)
    return out


def to_uhd_stream_cmd(cmd: StreamCMD):
    uhd = load_uhd()
    out = uhd.types.StreamCMD(uhd.types.StreamMode.__members__[StreamMode(cmd.stream_mode).name])
    out.num_samps = int(cmd.num_samps)
    out.stream_now = bool(cmd.stream_now)
    out.time_spec = to_uhd_time_spec(cmd.time_spec)
    return out


def from_uhd_rx_metadata(umd, metadata: RXMetadata | None = None) -> RXMetadata:
    """Copy a real ``uhd.types.RXMetadata`` into a vusrp one (error codes by value)."""
    metadata = metadata if metadata is not None else RXMetadata()
    metadata.reset()
    metadata.has_time_spec = bool(umd.has_time_spec)
    metadata.time_spec = from_uhd_time_spec(umd.time_spec)
    metadata.more_fragments = bool(umd.more_fragments)
    metadata.start_of_burst = bool(umd.start_of_burst)
    metadata.end_of_burst = bool(umd.end_of_burst)
    metadata.out_of_sequence = bool(umd.out_of_sequence)
    metadata.error_code = RXMetadataErrorCode(int(umd.error_code))
    return metadata


def to_uhd_tx_metadata(metadata: TXMetadata):
    out = load_uhd().types.TXMetadata()
    out.has_time_spec = bool(metadata.has_time_spec)
    out.time_spec = to_uhd_time_spec(metadata.time_spec)
    out.start_of_burst = bool(metadata.start_of_burst)
    out.end_of_burst = bool(metadata.end_of_burst)
    return out


def from_uhd_async_metadata(uam, metadata: TXAsyncMetadata | None = None) -> TXAsyncMetadata:
    metadata = metadata if metadata is not None else TXAsyncMetadata()
    metadata.channel = int(uam.channel)
    metadata.has_time_spec = bool(uam.has_time_spec)
    metadata.time_spec = from_uhd_time_spec(uam.time_spec)
    code = int(uam.event_code)
    if code not in TXMetadataEventCode._value2member_map_:
        raise InputError(f"UHD async event code {code} is not a TXMetadataEventCode")
    metadata.event_code = TXMetadataEventCode(code)
    return metadata


def _to_uhd_value(value: Any) -> Any:
    """A ``MultiUSRP`` argument: vusrp's UHD-shaped types become the real ones (as the bridge's codec does)."""
    if isinstance(value, TimeSpec):
        return to_uhd_time_spec(value)
    if isinstance(value, TuneRequest):
        return to_uhd_tune_request(value)
    if isinstance(value, StreamCMD):
        return to_uhd_stream_cmd(value)
    if isinstance(value, StreamArgs):
        return to_uhd_stream_args(value)
    if isinstance(value, TXMetadata):
        return to_uhd_tx_metadata(value)
    if isinstance(value, (list, tuple)):
        return type(value)(_to_uhd_value(v) for v in value)
    return value


def _from_uhd_value(value: Any) -> Any:
    """A ``MultiUSRP`` result: UHD's time and tune result become vusrp's (ranges, sensors stay UHD's)."""
    if isinstance(value, (list, tuple)):
        return type(value)(_from_uhd_value(v) for v in value)
    types = load_uhd().types
    if isinstance(value, types.TimeSpec):
        return from_uhd_time_spec(value)
    if isinstance(value, types.TuneResult):
        return from_uhd_tune_result(value)
    return value


def _uhd_array(rows: np.ndarray) -> np.ndarray:
    """C-contiguous *rows* (``flat_buffer``'s) as UHD's bindings count samples: a 1-D array, one element each.

    UHD 4.3's ``recv``/``send`` take a 2-D array as (channels, samples), so an sc16 ``(n, 2)``
    buffer would move 2 samples: it goes as its ``uint32`` view (as the bridge's buffers do).
    """
    return rows if rows.dtype == np.complex64 else rows.view(np.uint32).reshape(-1)


class _RxStreamer:
    """UHD's RX streamer in this process, with vusrp's buffers and ``RXMetadata.lost_samples``.

    Parameters
    ----------
    streamer : uhd.usrp.RXStreamer
    cpu_format : str
        The streamer's ``fc32`` (complex64 buffers) or ``sc16`` (int16 ``(n, 2)``).
    rate_hz : callable, optional
        The RX rate, to count the samples an overflow lost (without it: ``lost_samples`` 0).
    """

    def __init__(self, streamer, cpu_format: str = "fc32", rate_hz=None) -> None:
        self._s = streamer
        self._uhd = load_uhd()
        self._cpu_format = cpu_format
        self._lookahead = RxLookahead(self._fetch, rate_hz, cpu_format)

    def get_max_num_samps(self) -> int:
        return int(self._s.get_max_num_samps())

    def get_num_channels(self) -> int:
        return int(self._s.get_num_channels())

    def _fetch(self, dest: np.ndarray, metadata: RXMetadata, timeout: float) -> int:
        umd = self._uhd.types.RXMetadata()
        target = dest if dest.flags.c_contiguous else np.empty_like(dest)  # UHD would fill a copy of a strided one
        n = int(self._s.recv(_uhd_array(target), umd, timeout))
        if not 0 <= n <= dest.shape[0]:
            raise InputError(f"uhd recv: {n} samples for a {dest.shape[0]}-sample buffer")
        if target is not dest:
            dest[:n] = target[:n]
        from_uhd_rx_metadata(umd, metadata)
        return n

    def recv(self, buffer: np.ndarray, metadata: RXMetadata, timeout: float = 0.1) -> int:
        """UHD's ``recv``: fill *buffer* (complex64, or int16 ``(n, 2)``), return how many samples."""
        return self._lookahead.recv(buffer, metadata, timeout)

    def issue_stream_cmd(self, cmd: StreamCMD) -> None:
        self._s.issue_stream_cmd(to_uhd_stream_cmd(cmd))

    def close(self) -> None:
        self._s = None


class _TxStreamer:
    """UHD's TX streamer in this process, with vusrp's buffers (see ``_RxStreamer``)."""

    def __init__(self, streamer, cpu_format: str = "fc32") -> None:
        self._s = streamer
        self._uhd = load_uhd()
        self._cpu_format = cpu_format

    def get_max_num_samps(self) -> int:
        return int(self._s.get_max_num_samps())

    def get_num_channels(self) -> int:
        return int(self._s.get_num_channels())

    def send(self, buffer: np.ndarray, metadata: TXMetadata, timeout: float = 0.1) -> int:
        """UHD's ``send`` of *buffer* (complex64, or int16 ``(n, 2)``); returns how many samples UHD took."""
        rows = np.ascontiguousarray(flat_buffer(buffer, self._cpu_format, "send"))
        return int(self._s.send(_uhd_array(rows), to_uhd_tx_metadata(metadata), timeout))

    def recv_async_msg(self, async_metadata: TXAsyncMetadata, timeout: float = 0.1) -> bool:
        uam = self._uhd.types.TXAsyncMetadata()
        if not self._s.recv_async_msg(uam, timeout):
            return False
        from_uhd_async_metadata(uam, async_metadata)
        return True

    def close(self) -> None:
        self._s = None


def use_bridge(args: DeviceArgs) -> bool:
    """Whether ``type=b200`` with *args* runs UHD in a bridge process (see the module docstring)."""
    choice = args.str("bridge", "auto", ("auto", "0", "1"))
    if choice != "auto":
        return choice == "1"
    if args.get("python"):
        return True
    try:
        load_uhd()
    except DeviceNotFound:
        return True  # no usable uhd here: perhaps the bridge interpreter has one
    return numpy_abi_problem() is not None


class B200USRP:
    """A real USRP (B200 family) behind the vusrp device API.

    Constructing one returns a ``vusrp.uhd_bridge.BridgeUSRP`` instead where ``use_bridge``
    says so, so ``vusrp.open("type=b200")`` streams whichever way UHD can run here.
    """

    def __new__(cls, args: DeviceArgs | None = None):
        if cls is B200USRP and args is not None and use_bridge(args):
            from .uhd_bridge import BridgeUSRP

            return BridgeUSRP(args)
        return super().__new__(cls)

    def __init__(self, args: DeviceArgs) -> None:
        from .uhd_bridge import BRIDGE_KEYS

        uhd = load_uhd()
        uhd_args = ",".join(f"{k}={v}" for k, v in args.items() if k not in ("clock", *BRIDGE_KEYS))
        try:
            self._usrp = uhd.usrp.MultiUSRP(uhd_args)
        except (RuntimeError, LookupError, KeyError) as exc:
            raise DeviceNotFound(f"no USRP matches {uhd_args!r}: {exc}") from exc
        self.args = args

    def __getattr__(self, name: str) -> Any:
        # every other MultiUSRP method, its arguments (keywords too) and result mapped as the bridge does
        if name.startswith("_"):
            raise AttributeError(name)
        usrp = self.__dict__.get("_usrp")
        if usrp is None:
            raise AttributeError(f"{type(self).__name__} has no attribute {name!r} (the device is closed)")
        attr = getattr(usrp, name)
        if not callable(attr):
            return _from_uhd_value(attr)

        def method(*args: Any, **kwargs: Any) -> Any:
            return _from_uhd_value(attr(*(_to_uhd_value(a) for a in args),
                                        **{k: _to_uhd_value(v) for k, v in kwargs.items()}))

        method.__name__ = method.__qualname__ = name
        method.__doc__ = getattr(attr, "__doc__", None)
        return method

    def set_rx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        request = tune_request if isinstance(tune_request, TuneRequest) else TuneRequest(float(tune_request))
        return from_uhd_tune_result(self._usrp.set_rx_freq(to_uhd_tune_request(request), chan))

    def set_tx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        request = tune_request if isinstance(tune_request, TuneRequest) else TuneRequest(float(tune_request))
        return from_uhd_tune_result(self._usrp.set_tx_freq(to_uhd_tune_request(request), chan))

    def get_time_now(self, mboard: int = 0) -> TimeSpec:
        return from_uhd_time_spec(self._usrp.get_time_now(mboard))

    def set_time_now(self, time_spec: TimeSpec, mboard: int = 0) -> None:
        self._usrp.set_time_now(to_uhd_time_spec(time_spec), mboard)

    def get_rx_stream(self, stream_args: StreamArgs) -> _RxStreamer:
        check_streaming()
        usrp, chan = self._usrp, int(stream_args.channels[0])
        return _RxStreamer(usrp.get_rx_stream(to_uhd_stream_args(stream_args)), stream_args.cpu_format,
                           lambda: float(usrp.get_rx_rate(chan)))

    def get_tx_stream(self, stream_args: StreamArgs) -> _TxStreamer:
        check_streaming()
        return _TxStreamer(self._usrp.get_tx_stream(to_uhd_stream_args(stream_args)), stream_args.cpu_format)

    def issue_stream_cmd(self, cmd: StreamCMD, chan: int = 0) -> None:
        self._usrp.issue_stream_cmd(to_uhd_stream_cmd(cmd), chan)

    def close(self) -> None:
        self._usrp = None

    def __enter__(self) -> B200USRP:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
