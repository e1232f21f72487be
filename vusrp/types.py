"""UHD's radio types, in pure Python, with UHD's names, values and semantics.

These mirror ``uhd.types`` / ``uhd.usrp`` of UHD 4.x (``TimeSpec``, ``TuneRequest``,
``StreamArgs``, ``StreamCMD``, ``RXMetadata`` ...) so that code written against a real
USRP runs unchanged against a virtual one. Enum values equal UHD's (checked against the
real ``uhd`` module in ``tests/test_vusrp_uhd.py``). Where vusrp adds something UHD lacks
it says so (``RXMetadata.lost_samples``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from fractions import Fraction

from .errors import ConfigError

__all__ = [
    "TimeSpec",
    "TuneRequestPolicy",
    "TuneRequest",
    "TuneResult",
    "StreamArgs",
    "StreamMode",
    "StreamCMD",
    "RXMetadataErrorCode",
    "RXMetadata",
    "TXMetadata",
    "TXMetadataEventCode",
    "TXAsyncMetadata",
    "CPU_FORMATS",
    "rescale_ticks",
]

CPU_FORMATS = ("fc32", "sc16")


_RATE_RATIOS: dict[float, tuple[int, int]] = {}


def _rate_ratio(tick_rate: float, where: str) -> tuple[int, int]:
    """``(num, den)`` with ``num / den == tick_rate`` exactly (cached: a stream has few rates)."""
    ratio = _RATE_RATIOS.get(tick_rate)
    if ratio is not None:
        return ratio
    rate = float(tick_rate)
    if not (math.isfinite(rate) and rate > 0.0):
        raise ConfigError(f"TimeSpec.{where}: tick_rate must be finite and > 0 Hz, got {tick_rate!r}")
    exact = Fraction(rate)  # exact: a float is a dyadic rational
    if len(_RATE_RATIOS) >= 64:  # bounded: rates swept in a loop must not grow it forever
        _RATE_RATIOS.clear()
    ratio = _RATE_RATIOS[rate] = (exact.numerator, exact.denominator)
    return ratio


def rescale_ticks(ticks: int, from_rate_hz: float, to_rate_hz: float) -> int:
    """Tick *ticks* counted at *from_rate_hz* as the nearest tick at *to_rate_hz*, exactly.

    The rates are taken as the exact values of their floats; a float product would be off by
    samples at UNIX-time tick counts (~1e17).
    """
    return round(Fraction(int(ticks)) * Fraction(to_rate_hz) / Fraction(from_rate_hz))


class TimeSpec:
    """A time in seconds held as whole seconds plus a fraction (UHD's ``time_spec_t``).

    Parameters
    ----------
    full_secs : float
        Seconds; if *frac_secs* is omitted this may carry a fraction.
    frac_secs : float
        Fractional seconds added to *full_secs*.
    """

    __slots__ = ("_full", "_frac")

    def __init__(self, full_secs: float = 0.0, frac_secs: float = 0.0) -> None:
        total_full = math.floor(full_secs)
        frac = (full_secs - total_full) + frac_secs
        carry = math.floor(frac)
        self._full = int(total_full + carry)
        self._frac = float(frac - carry)

    @classmethod
    def from_ticks(cls, ticks: int, tick_rate: float) -> TimeSpec:
        """The time of tick *ticks* at *tick_rate*.

        Whole seconds are exact at any rate; the fraction is the nearest float. A
        non-integer rate (``200e6/3``) is taken as the exact value of its float.

        Raises
        ------
        ConfigError
            If *tick_rate* is not finite and > 0.
        """
        ticks = int(ticks)
        try:
            rate_int = int(tick_rate)
        except (OverflowError, ValueError):  # inf, nan: refused below
            rate_int = 0
        if rate_int == tick_rate and rate_int > 0:
            full, rem = divmod(ticks, rate_int)
            return cls(full, rem / rate_int)
        # ticks / (num/den) in integers: a float quotient loses samples at UNIX-time tick counts
        num, den = _rate_ratio(tick_rate, "from_ticks")
        full, rem = divmod(ticks * den, num)
        return cls(full, rem / num)

    def get_full_secs(self) -> int:
        """Whole seconds."""
        return self._full

    def get_frac_secs(self) -> float:
        """Fractional seconds in [0, 1)."""
        return self._frac

    def get_real_secs(self) -> float:
        """The time as one float in seconds."""
        return self._full + self._frac

    def to_ticks(self, tick_rate: float) -> int:
        """The time in ticks of *tick_rate*, rounded to the nearest tick.

        Exact for the whole seconds at any rate (a non-integer rate is taken as the exact
        value of its float), so ``from_ticks(n, r).to_ticks(r) == n`` at any time.

        Raises
        ------
        ConfigError
            If a non-integer *tick_rate* is not finite and > 0.
        """
        if float(tick_rate).is_integer():
            return self._full * int(tick_rate) + round(self._frac * tick_rate)
        # full secs * num/den split into whole ticks and a remainder < 1 tick, exactly
        num, den = _rate_ratio(tick_rate, "to_ticks")
        whole, rem = divmod(self._full * num, den)
        return whole + round(rem / den + self._frac * tick_rate)

    def get_tick_count(self, tick_rate: float) -> int:
        """Ticks of the fractional part only (UHD's meaning)."""
        return round(self._frac * tick_rate)

    def __add__(self, other: TimeSpec | float) -> TimeSpec:
        other = other if isinstance(other, TimeSpec) else TimeSpec(other)
        return TimeSpec(self._full + other._full, self._frac + other._frac)

    def __sub__(self, other: TimeSpec | float) -> TimeSpec:
        other = other if isinstance(other, TimeSpec) else TimeSpec(other)
        return TimeSpec(self._full - other._full, self._frac - other._frac)

    def _key(self) -> tuple[int, float]:
        return (self._full, self._frac)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TimeSpec) and self._key() == other._key()

    def __lt__(self, other: TimeSpec) -> bool:
        return self._key() < other._key()

    def __le__(self, other: TimeSpec) -> bool:
        return self._key() <= other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return f"TimeSpec({self.get_real_secs()!r})"


class TuneRequestPolicy(enum.IntEnum):
    """How a tune request sets a stage (UHD's ``tune_request_t::policy_t``, same values)."""

    none = ord("N")
    auto = ord("A")
    manual = ord("M")


@dataclass
class TuneRequest:
    """A request to tune a chain (UHD's ``tune_request_t``).

    ``TuneRequest(f)`` tunes to *f* automatically; ``TuneRequest(f, lo_off)`` puts the
    LO at ``f + lo_off`` (manual RF policy) and lets the DSP take up the offset.
    """

    target_freq: float = 0.0
    lo_off: float = 0.0
    rf_freq_policy: TuneRequestPolicy = TuneRequestPolicy.auto
    dsp_freq_policy: TuneRequestPolicy = TuneRequestPolicy.auto
    rf_freq: float = 0.0
    dsp_freq: float = 0.0
    args: str = ""

    def __post_init__(self) -> None:
        if not math.isfinite(self.target_freq) or self.target_freq < 0:
            raise ConfigError(f"TuneRequest.target_freq must be a finite frequency >= 0 Hz, got {self.target_freq!r}")
        if self.lo_off != 0.0 and self.rf_freq == 0.0:
            self.rf_freq = self.target_freq + self.lo_off
            self.rf_freq_policy = TuneRequestPolicy.manual


@dataclass
class TuneResult:
    """What a tune achieved (UHD's ``tune_result_t``), in Hz."""

    clipped_rf_freq: float = 0.0
    target_rf_freq: float = 0.0
    actual_rf_freq: float = 0.0
    target_dsp_freq: float = 0.0
    actual_dsp_freq: float = 0.0


@dataclass
class StreamArgs:
    """Streamer arguments (UHD's ``stream_args_t``): host format, wire format, args, channels."""

    cpu_format: str = "fc32"
    otw_format: str = "sc16"
    args: str = ""
    channels: list[int] = field(default_factory=lambda: [0])

    def __post_init__(self) -> None:
        if self.cpu_format not in CPU_FORMATS:
            raise ConfigError(f"StreamArgs.cpu_format must be one of {CPU_FORMATS}, got {self.cpu_format!r}")
        if self.otw_format not in ("sc16", "sc12", "sc8", "fc32", ""):
            raise ConfigError(f"StreamArgs.otw_format {self.otw_format!r} is not a UHD wire format")
        if list(self.channels) != [0]:
            raise ConfigError(f"StreamArgs.channels: vusrp devices have one channel [0], got {self.channels!r}")


class StreamMode(enum.IntEnum):
    """RX stream command modes (UHD's ``stream_cmd_t::stream_mode_t``, same values)."""

    start_cont = ord("a")
    stop_cont = ord("o")
    num_done = ord("d")
    num_more = ord("m")


@dataclass
class StreamCMD:
    """An RX stream command (UHD's ``stream_cmd_t``)."""

    stream_mode: StreamMode = StreamMode.start_cont
    num_samps: int = 0
    stream_now: bool = True
    time_spec: TimeSpec = field(default_factory=TimeSpec)


class RXMetadataErrorCode(enum.IntEnum):
    """RX error codes (UHD's ``rx_metadata_t::error_code_t``, same values)."""

    none = 0x0
    timeout = 0x1
    late = 0x2
    broken_chain = 0x4
    overflow = 0x8
    alignment = 0xC
    bad_packet = 0xF


_STRERROR = {
    RXMetadataErrorCode.none: "ERROR_CODE_NONE",
    RXMetadataErrorCode.timeout: "ERROR_CODE_TIMEOUT",
    RXMetadataErrorCode.late: "ERROR_CODE_LATE_COMMAND",
    RXMetadataErrorCode.broken_chain: "ERROR_CODE_BROKEN_CHAIN",
    RXMetadataErrorCode.overflow: "ERROR_CODE_OVERFLOW",
    RXMetadataErrorCode.alignment: "ERROR_CODE_ALIGNMENT",
    RXMetadataErrorCode.bad_packet: "ERROR_CODE_BAD_PACKET",
}


@dataclass
class RXMetadata:
    """What came with a ``recv`` (UHD's ``rx_metadata_t``).

    ``time_spec`` is the time of the first sample returned. On an overflow UHD reports
    ``error_code == overflow`` and the next ``recv`` carries the time of the next good
    sample; vusrp also gives the exact count in ``lost_samples`` (a vusrp addition).
    """

    has_time_spec: bool = False
    time_spec: TimeSpec = field(default_factory=TimeSpec)
    more_fragments: bool = False
    fragment_offset: int = 0
    start_of_burst: bool = False
    end_of_burst: bool = False
    error_code: RXMetadataErrorCode = RXMetadataErrorCode.none
    out_of_sequence: bool = False
    lost_samples: int = 0

    def reset(self) -> None:
        """Back to the defaults (UHD's ``reset``)."""
        self.__init__()  # type: ignore[misc]

    def strerror(self) -> str:
        """The error code's name as UHD prints it."""
        return _STRERROR[self.error_code]

    def to_pp_string(self, compact: bool = True) -> str:
        """A one-line (or multi-line) human summary."""
        parts = [
            f"time={self.time_spec.get_real_secs():.9f}" if self.has_time_spec else "time=none",
            f"sob={int(self.start_of_burst)}", f"eob={int(self.end_of_burst)}",
            f"error={self.strerror()}", f"oos={int(self.out_of_sequence)}", f"lost={self.lost_samples}",
        ]
        return (" " if compact else "\n").join(parts)


@dataclass
class TXMetadata:
    """What goes with a ``send`` (UHD's ``tx_metadata_t``)."""

    has_time_spec: bool = False
    time_spec: TimeSpec = field(default_factory=TimeSpec)
    start_of_burst: bool = False
    end_of_burst: bool = False


class TXMetadataEventCode(enum.IntEnum):
    """TX async event codes (UHD's ``async_metadata_t::event_code_t``, same values)."""

    burst_ack = 0x1
    underflow = 0x2
    seq_error = 0x4
    time_error = 0x8
    underflow_in_packet = 0x10
    seq_error_in_packet = 0x20
    user_payload = 0x40


@dataclass
class TXAsyncMetadata:
    """An asynchronous TX event (UHD's ``async_metadata_t``)."""

    channel: int = 0
    has_time_spec: bool = False
    time_spec: TimeSpec = field(default_factory=TimeSpec)
    event_code: TXMetadataEventCode = TXMetadataEventCode.burst_ack
