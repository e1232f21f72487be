"""``VirtualUSRP``: a MultiUSRP-shaped virtual radio (``type=zmq|gr|file``).

The device holds the tuning state of one RX and one TX channel (rate, centre frequency,
gain, antenna, bandwidth) and the device clock; ``get_rx_stream``/``get_tx_stream`` open the
transport (see ``endpoint``, ``gr``, ``sigmf_io``) and return UHD-shaped streamers.

Device arguments (all optional except where noted):

=================  =====================================================================
``type``           ``zmq`` (native wire format), ``gr`` (GNU Radio raw fc32), ``file`` (SigMF)
``addr``           ZeroMQ endpoint of both streams; ``rx_addr``/``tx_addr`` override it
``clock``          ``lockstep`` (default) or ``realtime``
``bind``           1/0; default: TX binds, RX connects (``rx_bind``/``tx_bind`` override)
``rate``           initial RX and TX sample rate, Hz (default 1e6; ``type=file``: the RX
                   default is the recording's ``core:sample_rate``)
``freq``           initial RX and TX centre frequency, Hz (default 3.4e9; ``type=file``: the
                   RX default is the recording's first ``core:frequency``, 0 without one)
``gain_ref_db``    RX gain at which samples pass unscaled (default 30)
``tx_gain_ref_db`` TX gain at which samples pass unscaled (default 0)
``noise_dbfs``     RX noise floor at the reference gain, dBFS, or ``off`` (default -100)
``adc_bits``       RX ADC resolution for sc16 (default 12)
``seed``           seed of the RX noise generator (default 0), when no ``rng`` is passed
``spp``            samples per frame sent (default 16384)
``stream_id``      written into every frame header (default 0)
``window``         lockstep credit window of a receiver, samples (default 2**22)
``max_samps``      largest frame accepted, samples (default 2**21)
``hwm``            ZeroMQ high-water mark, messages
``allow_wildcard`` 1 to permit binding every interface
``curve``          directory of CURVE keys (``python -m vusrp keys DIR``)
``pattern``        ``type=gr``: push|pull|pub|sub|req|rep
``path``           ``type=file``: the SigMF recording (``.sigmf-meta``, base name or a
                   ``.sigmf`` archive); RX replays it, TX writes it (not both at once)
=================  =====================================================================
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .args import CLOCKS, DeviceArgs
from .endpoint import DEFAULT_MAX_SAMPS, DEFAULT_SPP, DEFAULT_WINDOW, EndpointOptions, StreamReceiver, StreamSender
from .errors import ConfigError, InputError
from .frontend import RxFrontEnd, TxFrontEnd
from .rx import RXStreamer
from .security import CurveKeys, check_tcp_port
from .tx import TXStreamer
from .types import StreamArgs, StreamCMD, TimeSpec, TuneRequest, TuneRequestPolicy, TuneResult

__all__ = ["VirtualUSRP", "DeviceClock", "MetaRange", "GAIN_RANGE_RX_DB", "GAIN_RANGE_TX_DB"]

log = logging.getLogger(__name__)

GAIN_RANGE_RX_DB = (0.0, 76.0, 1.0)  # B205mini (AD9364) RX gain range and step
GAIN_RANGE_TX_DB = (0.0, 89.75, 0.25)
FREQ_RANGE_HZ = (70e6, 6e9)
ANTENNAS_RX = ["TX/RX", "RX2"]
ANTENNAS_TX = ["TX/RX"]


@dataclass(frozen=True)
class MetaRange:
    """A range with step (UHD's ``meta_range_t`` API: ``start()``, ``stop()``, ``step()``, ``clip()``)."""

    _start: float
    _stop: float
    _step: float = 0.0

    def start(self) -> float:
        return self._start

    def stop(self) -> float:
        return self._stop

    def step(self) -> float:
        return self._step

    def clip(self, value: float, clip_step: bool = False) -> float:
        """*value* clipped to the range (and, with *clip_step*, rounded to the nearest step).

        Raises
        ------
        ConfigError
            For a value that is not a finite number (NaN has no nearest step; UHD refuses it too).
        """
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{value} is not a finite number (range [{self._start}, {self._stop}])")
        value = min(max(value, self._start), self._stop)
        if clip_step and self._step:
            value = self._start + round((value - self._start) / self._step) * self._step
        return value


class DeviceClock:
    """The device time: wall clock (realtime) or the streams' sample time (lockstep).

    Held as a :class:`TimeSpec` (whole plus fractional seconds), not one float: at UNIX time
    (1.7e9 s) a float resolves 0.24 us, 15 samples at 61.44 MS/s, and ``get_time_now()`` would
    no longer be the next sample's tick. ``sets`` counts ``set`` calls (streams re-anchor on it).
    """

    def __init__(self, realtime: bool) -> None:
        self.realtime = realtime
        self._offset = TimeSpec(0.0) - TimeSpec(time.monotonic()) if realtime else TimeSpec(0.0)
        self._virtual = TimeSpec(0.0)
        self.sets = 0

    def now(self) -> TimeSpec:
        if self.realtime:
            return self._offset + time.monotonic()
        return self._virtual

    def set(self, t: TimeSpec) -> None:
        if self.realtime:
            self._offset = t - time.monotonic()
        else:
            self._virtual = t + 0.0  # a copy
        self.sets += 1

    def advance_to(self, t: TimeSpec | float) -> None:
        """Lockstep: time moves with the samples streamed (never backwards)."""
        if self.realtime:
            return
        t = t if isinstance(t, TimeSpec) else TimeSpec(t)
        if self._virtual < t:
            self._virtual = t


# the keys each device type reads (the table above); any other key is refused
_COMMON_KEYS = frozenset({"type", "clock", "rate", "freq", "gain_ref_db", "tx_gain_ref_db", "noise_dbfs", "adc_bits",
                          "seed", "spp"})
_NETWORK_KEYS = frozenset({"addr", "rx_addr", "tx_addr", "bind", "rx_bind", "tx_bind", "hwm", "max_samps",
                           "allow_wildcard", "curve"})
KNOWN_KEYS = {
    "zmq": _COMMON_KEYS | _NETWORK_KEYS | {"window", "stream_id"},
    "gr": _COMMON_KEYS | _NETWORK_KEYS | {"pattern"},
    "file": _COMMON_KEYS | {"path"},
}


class VirtualUSRP:
    """A virtual MultiUSRP with one RX and one TX channel (open it with ``vusrp.open``)."""

    def __init__(self, args: DeviceArgs, rng: np.random.Generator | None = None) -> None:
        self.args = args
        self.device_type = args.str("type", "zmq", ("zmq", "gr", "file"))
        args.check_keys(KNOWN_KEYS[self.device_type], f"type={self.device_type}")
        self.clock_mode = args.str("clock", "lockstep", CLOCKS)
        self.clock = DeviceClock(self.clock_mode == "realtime")
        rate = args.float("rate", 1e6, minimum=1.0, maximum=1e9)
        freq = args.float("freq", 3.4e9, minimum=0.0, maximum=1e11)
        rx_rate, rx_freq = rate, freq
        if self.device_type == "file" and ("rate" not in args or "freq" not in args):
            recorded = _recording_tuning(args.str("path"))
            if recorded is not None:  # the recording's own tuning, where the args do not give one
                rx_rate = rate if "rate" in args else recorded[0]
                rx_freq = freq if "freq" in args else recorded[1]
        noise = args.get("noise_dbfs", "-100")
        noise_dbfs = None if noise.lower() in ("off", "none") else args.float("noise_dbfs", -100.0, maximum=0.0)
        self._rng = rng if rng is not None else np.random.default_rng(args.int("seed", 0))
        gain_ref = args.float("gain_ref_db", 30.0, minimum=-100, maximum=200)
        self.rx_frontend = RxFrontEnd(self._rng, rx_rate, rx_freq, gain_ref, gain_ref, noise_dbfs,
                                      args.int("adc_bits", 12, minimum=2, maximum=16))
        tx_ref = args.float("tx_gain_ref_db", 0.0, minimum=-100, maximum=200)
        self.tx_frontend = TxFrontEnd(tx_ref, tx_ref)
        self._tx_rate = rate
        self._tx_freq = freq
        self._rx_antenna, self._tx_antenna = "RX2", "TX/RX"
        self._rx_bandwidth, self._tx_bandwidth = rx_rate, rate
        self._rx_streamers: list[RXStreamer] = []
        self._tx_streamers: list[TXStreamer] = []
        curve = args.get("curve")
        self._curve = CurveKeys(curve) if curve else None
        self._check_stream_args()

    def _check_stream_args(self) -> None:
        """Read every stream argument once now, so a bad one is refused at ``open``.

        They are used when a stream opens (``get_rx_stream``/``get_tx_stream``), and a key read
        only by the other direction (``spp`` by TX, ``window`` by RX) would otherwise never be
        checked at all.
        """
        a = self.args
        a.int("spp", DEFAULT_SPP, minimum=1, maximum=1 << 24)
        if self.device_type == "file":
            a.str("path")
            return
        for direction, bind_default in (("rx", False), ("tx", True)):
            self._options(direction, bind_default)
            check_tcp_port(self._addr(direction))  # a connect too: libzmq would wrap the port silently
        if self.device_type == "zmq":
            a.int("window", DEFAULT_WINDOW, minimum=1)
            a.int("stream_id", 0, maximum=0xFFFFFFFF)

    # --- identification ---------------------------------------------------------------
    def get_mboard_name(self, mboard: int = 0) -> str:
        return f"vusrp-{self.device_type}"

    def get_pp_string(self) -> str:
        return f"Virtual USRP ({self.args.to_string()})"

    def get_rx_num_channels(self) -> int:
        return 1

    def get_tx_num_channels(self) -> int:
        return 1

    # --- RX settings ------------------------------------------------------------------
    def set_rx_rate(self, rate: float, chan: int = 0) -> None:
        """Set the RX sample rate, Hz; allowed while streaming.

        A running stream restarts its timing at the new rate, as a real radio's does: samples
        already received at the old rate are still delivered with their own times (one
        ``recv`` never mixes rates), later ones come at the new rate with their true
        ``time_spec``, no silence or loss is inferred across the change, and a pending timed
        start keeps its time in seconds (see ``RXStreamer``).

        Raises
        ------
        ConfigError
            If *rate* is not finite and positive.
        """
        if not 0 < rate < math.inf:
            raise ConfigError(f"set_rx_rate: rate {rate} must be finite and > 0")
        self.rx_frontend.rate_hz = float(rate)

    def get_rx_rate(self, chan: int = 0) -> float:
        return self.rx_frontend.rate_hz

    def set_rx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        """Tune the RX chain (UHD's tune logic: the DSP takes up the LO offset, RX sign +1)."""
        result = _tune(tune_request, _RX_SIGN)
        self.rx_frontend.center_freq_hz = _derived_freq_hz(result, _RX_SIGN)
        return result

    def get_rx_freq(self, chan: int = 0) -> float:
        return self.rx_frontend.center_freq_hz

    def get_rx_freq_range(self, chan: int = 0) -> MetaRange:
        return MetaRange(*FREQ_RANGE_HZ)

    def set_rx_gain(self, gain: float, *rest) -> None:
        """``set_rx_gain(gain, chan=0)`` or ``set_rx_gain(gain, name, chan=0)``; clipped to the range.

        The gain is coerced as a B205mini does (1 dB steps, 0-76 dB): ``get_rx_gain`` says what was set.

        Raises
        ------
        ConfigError
            For a gain that is not a finite number.
        """
        self.rx_frontend.gain_db = _clip_gain("set_rx_gain", self.get_rx_gain_range(), gain)

    def get_rx_gain(self, *rest) -> float:
        return self.rx_frontend.gain_db

    def get_rx_gain_range(self, *rest) -> MetaRange:
        return MetaRange(*GAIN_RANGE_RX_DB)

    def get_rx_gain_names(self, chan: int = 0) -> list[str]:
        return ["PGA"]

    def set_rx_antenna(self, antenna: str, chan: int = 0) -> None:
        if antenna not in ANTENNAS_RX:
            raise ConfigError(f"set_rx_antenna: {antenna!r} is not one of {ANTENNAS_RX}")
        self._rx_antenna = antenna

    def get_rx_antenna(self, chan: int = 0) -> str:
        return self._rx_antenna

    def get_rx_antennas(self, chan: int = 0) -> list[str]:
        return list(ANTENNAS_RX)

    def set_rx_bandwidth(self, bandwidth: float, chan: int = 0) -> None:
        self._rx_bandwidth = float(bandwidth)

    def get_rx_bandwidth(self, chan: int = 0) -> float:
        return self._rx_bandwidth

    # --- TX settings ------------------------------------------------------------------
    def set_tx_rate(self, rate: float, chan: int = 0) -> None:
        if not 0 < rate < math.inf:
            raise ConfigError(f"set_tx_rate: rate {rate} must be finite and > 0")
        self._tx_rate = float(rate)

    def get_tx_rate(self, chan: int = 0) -> float:
        return self._tx_rate

    def set_tx_freq(self, tune_request: TuneRequest | float, chan: int = 0) -> TuneResult:
        """Tune the TX chain (UHD's tune logic with the TX sign -1).

        The DSP of a TX spins up, not down: with the auto DSP policy ``actual_dsp_freq`` is
        ``target - rf`` (UHD: ``(rf - target) * -1``) and the frequency transmitted, the one the
        frames carry and ``get_tx_freq`` returns, is ``rf + dsp``.
        """
        result = _tune(tune_request, _TX_SIGN)
        self._tx_freq = _derived_freq_hz(result, _TX_SIGN)
        return result

    def get_tx_freq(self, chan: int = 0) -> float:
        return self._tx_freq

    def get_tx_freq_range(self, chan: int = 0) -> MetaRange:
        return MetaRange(*FREQ_RANGE_HZ)

    def set_tx_gain(self, gain: float, *rest) -> None:
        """Set the TX gain, clipped to the range and rounded to its 0.25 dB steps.

        Raises
        ------
        ConfigError
            For a gain that is not a finite number.
        """
        self.tx_frontend.gain_db = _clip_gain("set_tx_gain", self.get_tx_gain_range(), gain)

    def get_tx_gain(self, *rest) -> float:
        return self.tx_frontend.gain_db

    def get_tx_gain_range(self, *rest) -> MetaRange:
        return MetaRange(*GAIN_RANGE_TX_DB)

    def set_tx_antenna(self, antenna: str, chan: int = 0) -> None:
        if antenna not in ANTENNAS_TX:
            raise ConfigError(f"set_tx_antenna: {antenna!r} is not one of {ANTENNAS_TX}")
        self._tx_antenna = antenna

    def get_tx_antenna(self, chan: int = 0) -> str:
        return self._tx_antenna

    def get_tx_antennas(self, chan: int = 0) -> list[str]:
        return list(ANTENNAS_TX)

    def set_tx_bandwidth(self, bandwidth: float, chan: int = 0) -> None:
        self._tx_bandwidth = float(bandwidth)

    def get_tx_bandwidth(self, chan: int = 0) -> float:
        return self._tx_bandwidth

    # --- time -------------------------------------------------------------------------
    def get_time_now(self, mboard: int = 0) -> TimeSpec:
        return self.clock.now()

    def set_time_now(self, time_spec: TimeSpec, mboard: int = 0) -> None:
        self.clock.set(time_spec)

    def get_time_last_pps(self, mboard: int = 0) -> TimeSpec:
        return TimeSpec(float(int(self.clock.now().get_real_secs())))

    # --- streams ----------------------------------------------------------------------
    def _options(self, direction: str, bind_default: bool) -> EndpointOptions:
        a = self.args
        bind = a.bool(f"{direction}_bind", a.bool("bind", bind_default))
        hwm = a.int("hwm", 0, minimum=0, maximum=1 << 20) or None
        return EndpointOptions(bind=bind, clock=self.clock_mode, max_samps=a.int("max_samps", DEFAULT_MAX_SAMPS,
                               minimum=1, maximum=1 << 24), hwm=hwm, allow_wildcard=a.bool("allow_wildcard", False),
                               curve=self._curve)

    def _addr(self, direction: str) -> str:
        return self.args.get(f"{direction}_addr") or self.args.str("addr", "tcp://127.0.0.1:55555")

    def _open_source(self):
        if self.device_type == "zmq":
            return StreamReceiver(self._addr("rx"), self._options("rx", False),
                                  window=self.args.int("window", DEFAULT_WINDOW, minimum=1))
        if self.device_type == "gr":
            from .gr import GrSource

            return GrSource(self._addr("rx"), self.args.str("pattern", "pull"), self._options("rx", False),
                            rate_hz=lambda: self.rx_frontend.rate_hz, center_freq_hz=lambda: self.rx_frontend.center_freq_hz)
        from .sigmf_io import SigMFSource

        return SigMFSource(self.args.str("path"), realtime=self.clock.realtime)

    def _open_sink(self, cpu_format: str):
        spp = self.args.int("spp", DEFAULT_SPP, minimum=1, maximum=1 << 24)
        if self.device_type == "zmq":
            return StreamSender(self._addr("tx"), self._options("tx", True), rate_hz=self._tx_rate,
                                center_freq_hz=self._tx_freq, fmt=cpu_format,
                                stream_id=self.args.int("stream_id", 0, maximum=0xFFFFFFFF), spp=spp)
        if self.device_type == "gr":
            from .gr import GrSink

            return GrSink(self._addr("tx"), self.args.str("pattern", "push"), self._options("tx", True),
                          rate_hz=self._tx_rate, spp=spp)
        from .sigmf_io import SigMFSink

        return SigMFSink(self.args.str("path"), fmt=cpu_format, rate_hz=self._tx_rate, center_freq_hz=self._tx_freq)

    def get_rx_stream(self, stream_args: StreamArgs) -> RXStreamer:
        """Open the RX transport and return an ``RXStreamer`` (issue a stream command to start)."""
        streamer = RXStreamer(self._open_source(), stream_args, self.rx_frontend, self.clock.advance_to)
        self._rx_streamers.append(streamer)
        return streamer

    def get_tx_stream(self, stream_args: StreamArgs) -> TXStreamer:
        """Open the TX transport and return a ``TXStreamer``."""
        if self.device_type == "gr" and stream_args.cpu_format != "fc32":
            raise ConfigError("type=gr carries raw fc32 items: use StreamArgs('fc32')")
        streamer = TXStreamer(self._open_sink(stream_args.cpu_format), stream_args, self.tx_frontend,
                              lambda: self._tx_rate, lambda: self._tx_freq, self.clock.advance_to, clock=self.clock)
        self._tx_streamers.append(streamer)
        return streamer

    def issue_stream_cmd(self, cmd: StreamCMD, chan: int = 0) -> None:
        """Forward a stream command to the RX streamers (MultiUSRP's ``issue_stream_cmd``)."""
        for streamer in self._rx_streamers:
            streamer.issue_stream_cmd(cmd)

    def close(self) -> None:
        """Close every streamer's transport."""
        for streamer in self._rx_streamers + self._tx_streamers:
            streamer.close()
        self._rx_streamers.clear()
        self._tx_streamers.clear()

    def __enter__(self) -> VirtualUSRP:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _recording_tuning(path: str) -> tuple[float, float] | None:
    """``(core:sample_rate, first core:frequency or 0)`` of the recording at *path*; None if there is none.

    A missing recording is not an error here, nor is a broken one (logged, the defaults kept):
    the device does not know yet whether a TX stream will write the path afresh; an RX stream
    refuses a broken recording when it opens it (``SigMFSource``), naming the file and the field.
    """
    from .sigmf_io import _ARCHIVE, _base, meta_path, probe

    if path.lower().endswith(_ARCHIVE):
        present = Path(path).is_file()
    else:
        present = meta_path(path).exists() or (_base(path) == path and Path(path + _ARCHIVE).is_file())
    if not present:
        return None
    try:
        info = probe(path)
    except InputError as exc:
        log.warning("type=file: %s; the rate and frequency defaults are kept (an RX stream will refuse it)", exc)
        return None
    # a recording without a frequency replays untuned (its frames say 0 Hz)
    return info.rate_hz, 0.0 if info.center_freq_hz is None else info.center_freq_hz


def _clip_gain(what: str, gain_range: MetaRange, gain) -> float:
    try:
        return gain_range.clip(gain, clip_step=True)
    except (TypeError, ValueError) as exc:  # ConfigError is a ValueError; float("abc") too
        raise ConfigError(f"{what}: gain {gain!r} must be a finite number of dB") from exc


# UHD's xx_sign in tune_xx_subdev_and_dsp: a TX DSP shifts the other way (spinning up vs down)
_RX_SIGN = 1.0
_TX_SIGN = -1.0


def _derived_freq_hz(result: TuneResult, xx_sign: float) -> float:
    """The chain's centre frequency from its LO and DSP (UHD's ``derive_freq_from_xx_subdev_and_dsp``)."""
    return result.actual_rf_freq - result.actual_dsp_freq * xx_sign


def _tune(request: TuneRequest | float, xx_sign: float) -> TuneResult:
    """An ideal synthesiser: the LO lands where asked, the DSP takes up any LO offset.

    Parameters
    ----------
    request : TuneRequest or float
        The request (a bare number is ``TuneRequest(f)``).
    xx_sign : float
        ``_RX_SIGN`` (+1) or ``_TX_SIGN`` (-1): an auto DSP frequency is ``(rf - target) * xx_sign``,
        as UHD's tune helper computes it; a manual one is taken as given.

    Raises
    ------
    ConfigError
        For a frequency that is not finite (it would be clipped to nothing sensible).
    """
    if not isinstance(request, TuneRequest):
        request = TuneRequest(float(request))
    for name in ("target_freq", "rf_freq", "dsp_freq"):
        value = getattr(request, name)
        if not math.isfinite(value):
            raise ConfigError(f"tune request: {name}={value} must be a finite frequency in Hz")
    lo = request.rf_freq if request.rf_freq_policy == TuneRequestPolicy.manual else request.target_freq
    lo = min(max(lo, FREQ_RANGE_HZ[0]), FREQ_RANGE_HZ[1])
    if request.dsp_freq_policy == TuneRequestPolicy.manual:
        dsp = request.dsp_freq
    else:
        dsp = (lo - request.target_freq) * xx_sign + 0.0  # + 0.0: no -0.0 for a TX LO on target
    return TuneResult(clipped_rf_freq=lo, target_rf_freq=lo, actual_rf_freq=lo, target_dsp_freq=dsp,
                      actual_dsp_freq=dsp)
