"""The bridge's value mapping: vusrp's UHD-shaped types to and from the bridge's tagged JSON.

The other half (JSON to and from the real ``uhd`` types) is in ``uhd_bridge_server.Codec``;
the format is described in ``uhd_bridge_protocol``. Also here, shared by the bridge client
(``vusrp.uhd_bridge``) and the in-process adapter (``vusrp.b200``): ``flat_buffer`` (the
sample buffer check) and ``RxLookahead`` (UHD's ``recv`` plus ``RXMetadata.lost_samples``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from . import uhd_bridge_protocol as proto
from .errors import ConfigError, InputError
from .types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                    TuneRequestPolicy, TuneResult, TXAsyncMetadata, TXMetadata, TXMetadataEventCode)

__all__ = [
    "BridgeMetaRange",
    "BridgeSensorValue",
    "RxLookahead",
    "decode_async_metadata",
    "decode_rx_metadata",
    "decode_value",
    "encode_value",
    "flat_buffer",
]

_TAG = proto.TAG


def _time_spec(ts: TimeSpec) -> dict:
    return {_TAG: "TimeSpec", "full": ts.get_full_secs(), "frac": ts.get_frac_secs()}


def _policy_name(policy: Any) -> str:
    try:
        return TuneRequestPolicy(policy).name  # a member or its plain value
    except ValueError:
        raise ConfigError(f"TuneRequest: {policy!r} is not a TuneRequestPolicy") from None


def encode_value(value: Any) -> Any:
    """A vusrp value as the bridge's JSON (UHD types become tagged objects)."""
    if isinstance(value, TimeSpec):
        return _time_spec(value)
    if isinstance(value, TuneRequest):
        return {_TAG: "TuneRequest", "target_freq": float(value.target_freq), "rf_freq": float(value.rf_freq),
                "dsp_freq": float(value.dsp_freq), "rf_freq_policy": _policy_name(value.rf_freq_policy),
                "dsp_freq_policy": _policy_name(value.dsp_freq_policy), "args": value.args}
    if isinstance(value, StreamCMD):
        return {_TAG: "StreamCMD", "stream_mode": StreamMode(value.stream_mode).name,
                "num_samps": int(value.num_samps), "stream_now": bool(value.stream_now),
                "time_spec": _time_spec(value.time_spec)}
    if isinstance(value, TuneResult):
        return {_TAG: "TuneResult", **vars(value)}
    if isinstance(value, StreamArgs):
        return {"cpu_format": value.cpu_format, "otw_format": value.otw_format, "args": value.args,
                "channels": list(value.channels)}
    if isinstance(value, TXMetadata):
        return {"has_time_spec": bool(value.has_time_spec), "time_spec": _time_spec(value.time_spec),
                "start_of_burst": bool(value.start_of_burst), "end_of_burst": bool(value.end_of_burst)}
    if isinstance(value, (list, tuple)):
        return [encode_value(v) for v in value]
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ConfigError(f"uhd bridge: a {type(value).__name__} argument cannot cross to the bridge")


class BridgeMetaRange:
    """A UHD ``meta_range_t`` that came through the bridge (``start()``, ``stop()``, ``step()``, ``clip()``)."""

    def __init__(self, ranges: list[list[float]]) -> None:
        self.ranges = [tuple(float(x) for x in r) for r in ranges]

    def start(self) -> float:
        return self.ranges[0][0]

    def stop(self) -> float:
        return self.ranges[-1][1]

    def step(self) -> float:
        return self.ranges[0][2]

    def clip(self, value: float, clip_step: bool = False) -> float:
        start, stop, step = self.ranges[0][0], self.ranges[-1][1], self.ranges[0][2]
        value = min(max(value, start), stop)
        if clip_step and step:
            value = start + round((value - start) / step) * step
        return value

    def __repr__(self) -> str:
        return f"BridgeMetaRange({self.ranges!r})"


class BridgeSensorValue:
    """A UHD ``sensor_value_t`` that came through the bridge."""

    def __init__(self, name: str, value: str, unit: str, kind: str, pp: str) -> None:
        self.name, self.value, self.unit, self.type, self._pp = name, value, unit, kind, pp

    def to_bool(self) -> bool:
        return self.value == "true"

    def to_int(self) -> int:
        return int(self.value)

    def to_real(self) -> float:
        return float(self.value)

    def __str__(self) -> str:
        return self._pp


def decode_value(value: Any) -> Any:
    """The bridge's JSON as vusrp values (tagged objects become vusrp/UHD-shaped types)."""
    if isinstance(value, list):
        return [decode_value(v) for v in value]
    if not isinstance(value, dict):
        return value
    kind = value.get(_TAG)
    if kind is None:
        return {k: decode_value(v) for k, v in value.items()}
    if kind == "TimeSpec":
        return TimeSpec(int(value["full"]), float(value["frac"]))
    if kind == "TuneResult":
        return TuneResult(*(float(value[k]) for k in ("clipped_rf_freq", "target_rf_freq", "actual_rf_freq",
                                                        "target_dsp_freq", "actual_dsp_freq")))
    if kind == "TuneRequest":
        return TuneRequest(float(value["target_freq"]), rf_freq_policy=TuneRequestPolicy[value["rf_freq_policy"]],
                           dsp_freq_policy=TuneRequestPolicy[value["dsp_freq_policy"]],
                           rf_freq=float(value["rf_freq"]), dsp_freq=float(value["dsp_freq"]), args=value["args"])
    if kind == "StreamCMD":
        return StreamCMD(StreamMode[value["stream_mode"]], int(value["num_samps"]), bool(value["stream_now"]),
                         decode_value(value["time_spec"]))
    if kind == "MetaRange":
        return BridgeMetaRange(value["ranges"])
    if kind == "SensorValue":
        return BridgeSensorValue(value["name"], value["value"], value["unit"], value["type"], value["pp"])
    if kind == "DeviceAddr":
        return dict(value["items"])
    raise InputError(f"uhd bridge: result tag {kind!r} is not a known UHD type")


def decode_rx_metadata(md: dict, metadata: RXMetadata) -> RXMetadata:
    """Fill *metadata* from the bridge's copy of a real ``rx_metadata_t`` (error code by value)."""
    metadata.reset()
    code = int(md["error_code"])
    if code not in RXMetadataErrorCode._value2member_map_:
        raise InputError(f"uhd bridge: RX error code {code:#x} is not an RXMetadataErrorCode")
    metadata.has_time_spec = bool(md["has_time_spec"])
    metadata.time_spec = decode_value(md["time_spec"])
    metadata.more_fragments = bool(md["more_fragments"])
    metadata.start_of_burst = bool(md["start_of_burst"])
    metadata.end_of_burst = bool(md["end_of_burst"])
    metadata.out_of_sequence = bool(md["out_of_sequence"])
    metadata.error_code = RXMetadataErrorCode(code)
    return metadata


def decode_async_metadata(md: dict, metadata: TXAsyncMetadata) -> TXAsyncMetadata:
    """Fill *metadata* from the bridge's copy of a real ``async_metadata_t``."""
    code = int(md["event_code"])
    if code not in TXMetadataEventCode._value2member_map_:
        raise InputError(f"uhd bridge: async event code {code} is not a TXMetadataEventCode")
    metadata.channel = int(md["channel"])
    metadata.has_time_spec = bool(md["has_time_spec"])
    metadata.time_spec = decode_value(md["time_spec"])
    metadata.event_code = TXMetadataEventCode(code)
    return metadata


def flat_buffer(buffer: np.ndarray, cpu_format: str, where: str) -> np.ndarray:
    """*buffer* as one sample per row: complex64 ``(n,)`` for fc32, int16 ``(n, 2)`` for sc16.

    A view of *buffer* where its layout allows (a reshape that must copy gives a copy: see
    ``RxLookahead.recv``, which writes such a copy back).

    Raises
    ------
    InputError
        If *buffer* is not a numpy array of the streamer's format (complex64; int16 pairs).
    """
    if not isinstance(buffer, np.ndarray):
        raise InputError(f"{where}: the sample buffer must be a numpy array, got {type(buffer).__name__}")
    if cpu_format == "fc32":
        if buffer.dtype != np.complex64:
            raise InputError(f"{where}: an fc32 streamer needs a complex64 buffer, got {buffer.dtype}")
        return buffer.reshape(-1)
    if cpu_format != "sc16":
        raise InputError(f"{where}: cpu_format {cpu_format!r} is not fc32 or sc16")
    if buffer.dtype != np.int16 or buffer.shape[-1:] != (2,):
        raise InputError(f"{where}: an sc16 streamer needs an int16 buffer of shape (n, 2), got "
                         f"{buffer.dtype} {buffer.shape}")
    return buffer.reshape(-1, 2)


def _copy_metadata(source: RXMetadata, target: RXMetadata) -> RXMetadata:
    for f in dataclasses.fields(RXMetadata):
        setattr(target, f.name, getattr(source, f.name))
    return target


class RxLookahead:
    """UHD's ``recv`` with vusrp's ``RXMetadata.lost_samples`` counted at an overflow.

    UHD reports an overflow with no count; the next ``recv`` carries the time of the next
    good sample. To give ``lost_samples`` at the overflow itself (as the virtual devices
    do), the overflow's ``recv`` makes that next ``recv`` at once, holds its result for the
    caller's next call (split if that buffer is smaller), and reports the gap in samples.

    Parameters
    ----------
    fetch : callable
        ``fetch(dest, metadata, timeout) -> n``: one UHD ``recv`` into *dest* (rows as
        ``flat_buffer`` gives them) that fills the vusrp *metadata*.
    rate_hz : callable or None
        The RX sample rate (asked only at an overflow or a split); None: no look-ahead
        (``lost_samples`` stays 0).
    cpu_format : str
        ``fc32`` or ``sc16``.
    limit : int, optional
        The most samples one ``fetch`` may ask for.
    """

    def __init__(self, fetch: Callable[[np.ndarray, RXMetadata, float], int], rate_hz: Callable[[], float] | None,
                 cpu_format: str, limit: int | None = None) -> None:
        self._fetch = fetch
        self._rate_hz = rate_hz
        self._cpu_format = cpu_format
        self._limit = limit
        self._last: tuple[TimeSpec, int] | None = None  # (time, count) of the last samples handed out
        self._held: tuple[np.ndarray, RXMetadata] | None = None

    def _take_held(self, dest: np.ndarray, metadata: RXMetadata) -> int:
        samples, md = self._held  # type: ignore[misc]
        self._held = None
        want = dest.shape[0]
        if samples.shape[0] > want:  # a smaller buffer this time: keep the rest, with its own time
            rest = dataclasses.replace(md, time_spec=md.time_spec + want / self._rate_hz(), start_of_burst=False)
            self._held = (samples[want:], rest)
            md = dataclasses.replace(md, end_of_burst=False)
            samples = samples[:want]
        _copy_metadata(md, metadata)
        n = samples.shape[0]
        dest[:n] = samples
        return n

    def recv(self, buffer: np.ndarray, metadata: RXMetadata, timeout: float) -> int:
        """Fill *buffer* (checked with ``flat_buffer``) and *metadata*; return how many samples."""
        out = flat_buffer(buffer, self._cpu_format, "recv")
        want = out.shape[0] if self._limit is None else min(out.shape[0], self._limit)
        dest = out[:want]
        n = self._take_held(dest, metadata) if self._held is not None else int(self._fetch(dest, metadata, timeout))
        if metadata.error_code == RXMetadataErrorCode.overflow and self._last is not None and self._rate_hz:
            scratch, after = np.empty_like(dest), RXMetadata()
            got = int(self._fetch(scratch, after, timeout))
            self._held = (scratch[:got], after)
            if got and after.has_time_spec:
                rate_hz = self._rate_hz()
                last_time, last_n = self._last
                gap = after.time_spec.to_ticks(rate_hz) - (last_time.to_ticks(rate_hz) + last_n)
                metadata.lost_samples = max(0, gap)
        if n and metadata.has_time_spec:
            self._last = (metadata.time_spec, n)
        if n and not np.may_share_memory(out, buffer):  # the reshape had to copy: hand the samples back
            buffer[...] = out.reshape(buffer.shape)
        return n
