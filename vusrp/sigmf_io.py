"""SigMF recording and replay (``type=file``) with the ``sigmf`` package.

A recording is ``NAME.sigmf-data`` (raw ``cf32_le`` or ``ci16_le``) plus ``NAME.sigmf-meta``
(sample rate, a capture per centre frequency with its datetime, and an annotation per gap
or overflow). Lost samples are not in the data file; their annotation (label
``overflow``, comment ``lost=N``) at the index of the next good sample lets a replay report
the same overflow, with the same count, at the same place.

A TX recording (``SigMFSink``) starts at its first burst, an RX recording (``record``) at its
first sample: each capture's ``core:global_index`` is the stream tick of its first sample
(``time = ticks / rate``), lost samples counted. A replay (``SigMFSource``) stamps each
capture's first sample with its ``core:global_index`` (tick 0 and on from there when there is
none), so a recording made with the radio clock at UNIX time replays at that time. A
recording of 0 samples is valid (an empty data file and the ``core:sha512`` of no bytes).
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import re
import time
from pathlib import Path

import numpy as np
from sigmf import SigMFFile

from .endpoint import EndpointStats
from .errors import ConfigError, InputError
from .types import rescale_ticks
from .wire import Flag, Format, FrameHeader, Kind

__all__ = ["SigMFRecorder", "SigMFSource", "SigMFSink", "meta_path", "data_path", "record"]

log = logging.getLogger(__name__)

_DATATYPES = {"fc32": "cf32_le", "sc16": "ci16_le"}
_FORMATS = {"cf32_le": Format.FC32, "ci16_le": Format.SC16}
_LOST = re.compile(r"lost=(\d+)")
_REPLAY_SPP = 16384
_MAX_FILL = 1 << 26
_MAX_GLOBAL_INDEX = (1 << 63) - 1  # the SigMF schema's bound on core:global_index
_EMPTY_SHA512 = hashlib.sha512(b"").hexdigest()


def _base(path: str | Path) -> str:
    text = str(path)
    for suffix in (".sigmf-meta", ".sigmf-data"):
        if text.endswith(suffix):
            return text[: -len(suffix)]
    return text


def meta_path(path: str | Path) -> Path:
    """``NAME.sigmf-meta`` for NAME, NAME.sigmf-meta or NAME.sigmf-data."""
    return Path(_base(path) + ".sigmf-meta")


def data_path(path: str | Path) -> Path:
    """``NAME.sigmf-data`` for NAME, NAME.sigmf-meta or NAME.sigmf-data."""
    return Path(_base(path) + ".sigmf-data")


def _now_iso() -> str:
    return dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class SigMFRecorder:
    """Write a stream into a SigMF recording, chunk by chunk.

    Parameters
    ----------
    path : str or Path
        Base name (``.sigmf-meta``/``.sigmf-data`` are added).
    fmt : str
        ``fc32`` (complex64 input) or ``sc16`` (int16 (n, 2) input).
    rate_hz, center_freq_hz : float
        The stream's sample rate and first centre frequency.
    description : str
        ``core:description``.

    Attributes
    ----------
    start_ticks : int or None
        The stream tick of the first sample (``set_start_ticks``); each capture's
        ``core:global_index`` is it plus the capture's ``sample_start`` plus the samples
        lost (``annotate_overflow``) after sample 0 and up to the capture. None when unknown
        (the field is left out).
    """

    def __init__(self, path: str | Path, fmt: str, rate_hz: float, center_freq_hz: float,
                 description: str = "vusrp recording") -> None:
        if fmt not in _DATATYPES:
            raise ConfigError(f"SigMF recorder: fmt={fmt!r} must be fc32 or sc16")
        self.fmt = fmt
        self.rate_hz = float(rate_hz)
        self.description = description
        self.meta = meta_path(path)
        self.data = data_path(path)
        self.data.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.data, "wb")  # noqa: SIM115 - closed in close()
        self.samples_written = 0
        self.start_ticks: int | None = None
        self._lost_after_first = 0  # samples lost after sample 0: they move the later captures' ticks
        # (sample_start, frequency, datetime, samples lost after sample 0 before sample_start)
        self._captures: list[tuple[int, float, str, int]] = [(0, float(center_freq_hz), _now_iso(), 0)]
        self._annotations: list[tuple[int, int, str, str]] = []
        self.closed = False

    def write(self, samples: np.ndarray) -> None:
        """Append samples (complex64, or int16 (n, 2))."""
        if self.fmt == "fc32":
            arr = np.ascontiguousarray(samples, dtype="<c8")
        else:
            arr = np.ascontiguousarray(samples, dtype="<i2").reshape(-1, 2)
        self._file.write(memoryview(arr).cast("B"))
        self.samples_written += arr.shape[0]

    def set_start_ticks(self, ticks: int) -> None:
        """Record that the first sample is at stream tick *ticks* (``core:global_index``).

        The samples must then be contiguous in ticks except where ``annotate_overflow``
        says how many are missing: capture *k* gets ``global_index = ticks + sample_start +
        lost``. A tick SigMF cannot hold (< 0 or >= 2**63) is not recorded.
        """
        ticks = int(ticks)
        if self.samples_written:
            raise ConfigError(f"SigMF recorder {self.data}: set_start_ticks after {self.samples_written} samples "
                              "were written (it sets the first sample's tick)")
        if not 0 <= ticks <= _MAX_GLOBAL_INDEX:
            log.warning("SigMF recorder %s: start tick %d is outside SigMF's core:global_index range; not recorded",
                        self.data, ticks)
            self.start_ticks = None
            return
        self.start_ticks = ticks

    def set_frequency(self, center_freq_hz: float) -> None:
        """Start a new capture segment if the centre frequency changed."""
        if float(center_freq_hz) != self._captures[-1][1]:
            self._captures.append((self.samples_written, float(center_freq_hz), _now_iso(), self._lost_after_first))

    def annotate_overflow(self, lost: int) -> None:
        """Record that *lost* samples were lost just before the next sample written."""
        self._annotations.append((self.samples_written, 0, "overflow", f"lost={int(lost)}"))
        if self.samples_written:  # a loss before sample 0 is in start_ticks (the first sample's own tick)
            self._lost_after_first += int(lost)

    def annotate(self, start: int, count: int, label: str, comment: str = "") -> None:
        """Any other annotation."""
        self._annotations.append((int(start), int(count), label, comment))

    def close(self) -> Path:
        """Finish the data file and write the metadata; return the ``.sigmf-meta`` path."""
        if self.closed:
            return self.meta
        self._file.close()
        self.closed = True
        # sigmf mmaps data_file and mmap refuses an empty file: give none and set the hash of b""
        empty = self.data.stat().st_size == 0
        handle = SigMFFile(global_info={
            "core:datatype": _DATATYPES[self.fmt],
            "core:sample_rate": self.rate_hz,
            "core:version": "1.0.0",
            "core:description": self.description,
            "core:recorder": "vusrp",
        }, data_file=None if empty else str(self.data))
        if empty:
            handle.set_global_field("core:sha512", _EMPTY_SHA512)
        for start, freq, when, lost in self._captures:
            meta = {"core:frequency": freq, "core:datetime": when}
            if self.start_ticks is not None and self.start_ticks + start + lost <= _MAX_GLOBAL_INDEX:
                meta["core:global_index"] = self.start_ticks + start + lost
            handle.add_capture(start, metadata=meta)
        for start, count, label, comment in self._annotations:
            meta = {"core:label": label}
            if comment:
                meta["core:comment"] = comment
            # a gap holds no samples: write no sample_count (old recordings' count 1 still reads)
            handle.add_annotation(start, length=count or None, metadata=meta)
        handle.tofile(str(self.meta), overwrite=True)
        return self.meta

    def __enter__(self) -> SigMFRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SigMFSource:
    """Replay a SigMF recording as a frame source (paced by the wall clock in realtime)."""

    def __init__(self, path: str | Path, realtime: bool = False, spp: int = _REPLAY_SPP) -> None:
        meta = meta_path(path)
        if not meta.exists():
            raise InputError(f"SigMF recording {meta} not found")
        raw = data_path(meta)
        try:
            # parse here rather than sigmffile.fromfile, which leaks its file handle on bad JSON
            metadata = json.loads(meta.read_text(encoding="utf-8"))
            # sigmf mmaps data_file and mmap refuses an empty file, yet 0 samples is a valid recording
            empty = raw.is_file() and raw.stat().st_size == 0
            handle = SigMFFile(metadata=metadata, data_file=None if empty else str(raw), skip_checksum=True)
        except Exception as exc:  # the sigmf package raises several kinds for a broken file
            raise InputError(f"SigMF recording {meta} is malformed: {exc}") from exc
        datatype = handle.get_global_field("core:datatype")
        if datatype not in _FORMATS:
            raise InputError(f"SigMF recording {meta}: datatype {datatype!r} is not cf32_le or ci16_le")
        self.fmt = _FORMATS[datatype]
        self.rate_hz = float(handle.get_global_field("core:sample_rate"))
        self._captures = [(c["core:sample_start"], float(c.get("core:frequency", 0.0))) for c in handle.get_captures()]
        # the stream tick of a capture's first sample, where the recording says (core:global_index)
        self._capture_ticks: dict[int, int] = {}
        for c in handle.get_captures():
            index = c.get("core:global_index")
            if index is None:
                continue
            if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= _MAX_GLOBAL_INDEX:
                raise InputError(f"SigMF recording {meta}: capture at sample {c['core:sample_start']} has "
                                 f"core:global_index {index!r}, expected an integer in 0..2**63-1")
            self._capture_ticks[c["core:sample_start"]] = index
        self._gaps: dict[int, int] = {}
        for note in handle.get_annotations():
            match = _LOST.search(note.get("core:comment", ""))
            if note.get("core:label") == "overflow" and match:
                self._gaps[note["core:sample_start"]] = int(match.group(1))
        dtype = np.dtype("<c8") if self.fmt == Format.FC32 else np.dtype("<i2")
        size = raw.stat().st_size
        per = 8 if self.fmt == Format.FC32 else 4
        if size % per:
            raise InputError(f"SigMF data {raw} is {size} bytes, not whole {datatype} samples")
        expected_hash = handle.get_global_field("core:sha512")
        if expected_hash:
            from sigmf import hashing

            if hashing.calculate_sha512(filename=str(raw)) != expected_hash:
                raise InputError(f"SigMF data {raw} does not match the core:sha512 of {meta} (truncated or corrupt)")
        total = size // per
        for what, items in (("capture", handle.get_captures()), ("annotation", handle.get_annotations())):
            for item in items:
                start = item.get("core:sample_start", 0)
                if start > total:
                    raise InputError(f"SigMF recording {meta}: {what} sample_start {start} is past the end of "
                                     f"{raw} ({total} samples)")
        self._data = np.memmap(raw, dtype=dtype, mode="r") if size else np.zeros(0, dtype)
        if self.fmt == Format.SC16:
            self._data = self._data.reshape(-1, 2)
        self.total = self._data.shape[0]
        self._end_gap_sent = False
        self.realtime = realtime
        self.spp = int(spp)
        self.stats = EndpointStats()
        self._index = 0
        self._ticks = 0
        self._seq = 0
        self._pace_origin: float | None = None

    def _freq_at(self, index: int) -> float:
        freq = self._captures[0][1] if self._captures else 0.0
        for start, f in self._captures:
            if start <= index:
                freq = f
        return freq

    def start(self) -> None:
        """Nothing to do: a file is always ready."""

    def discard(self) -> int:
        """Nothing queues in a file."""
        return 0

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next chunk of the recording, or None at its end (after *timeout_s*)."""
        if self._index >= self.total:
            lost = self._gaps.get(self.total, 0)
            if lost and not self._end_gap_sent:
                # an overflow annotated at the very end: report it as a zero-sample GAP|EOB frame
                self._end_gap_sent = True
                self._ticks += lost
                flags = Flag.GAP | Flag.EOB | (Flag.SOB if self.total == 0 else Flag(0))
                header = FrameHeader(Kind.DATA, self.fmt, flags, 0, 0, self._seq, self._ticks, lost,
                                     self.rate_hz, self._freq_at(self.total))
                self._seq += 1
                self.stats.frames += 1
                return header, np.asarray(self._data[self.total:self.total])
            if timeout_s:
                time.sleep(min(timeout_s, 0.05))
            return None
        stop = min(self.total, self._index + self.spp)
        for gap_at in self._gaps:
            if self._index < gap_at < stop:
                stop = gap_at
        for start, _ in self._captures:
            if self._index < start < stop:
                stop = start
        lost = self._gaps.get(self._index, 0)
        self._ticks += lost
        if self._index in self._capture_ticks:  # the recording's own clock (losses already in it)
            self._ticks = self._capture_ticks[self._index]
        flags = Flag.GAP if lost else Flag(0)
        if stop == self.total:
            flags |= Flag.EOB
        if self._index == 0:
            flags |= Flag.SOB
        samples = np.asarray(self._data[self._index:stop])
        header = FrameHeader(Kind.DATA, self.fmt, flags, 0, samples.shape[0], self._seq, self._ticks, lost,
                             self.rate_hz, self._freq_at(self._index))
        if self.realtime:
            now = time.monotonic()
            if self._pace_origin is None:
                self._pace_origin = now - self._ticks / self.rate_hz
            due = self._pace_origin + self._ticks / self.rate_hz
            if due > now:
                time.sleep(due - now)
        self._index = stop
        self._ticks += samples.shape[0]
        self._seq += 1
        self.stats.frames += 1
        self.stats.samples += samples.shape[0]
        return header, samples

    def close(self) -> None:
        self._data = np.zeros(0, np.complex64)


class SigMFSink:
    """Write what a TX streamer sends into a SigMF recording (``type=file`` TX).

    The recording starts at the first burst: a timed first burst at tick *T* is sample 0
    (``core:global_index`` *T*), not *T* samples of silence after tick 0. Later forward time
    jumps are written as silence; an untimed first burst starts the count at tick 0.
    """

    def __init__(self, path: str | Path, fmt: str, rate_hz: float, center_freq_hz: float) -> None:
        self.recorder = SigMFRecorder(path, fmt, rate_hz, center_freq_hz, description="vusrp TX recording")
        self.rate_hz = float(rate_hz)
        self.center_freq_hz = float(center_freq_hz)
        self.stats = EndpointStats()
        self.next_ticks = 0
        self._started = False
        self.spp = _REPLAY_SPP

    def send(self, samples: np.ndarray, *, time_ticks: int | None = None, sob: bool = False, eob: bool = False,
             timeout_s: float | None = None, owned: bool = False) -> int:
        """Append *samples*; a forward time jump after the first burst is written as silence (zeros).

        Raises
        ------
        ConfigError
            The TX rate changed (``set_tx_rate``) after samples were written: a SigMF recording
            has one ``core:sample_rate``, and the samples after the change would be read at the
            old rate. Before the first sample the recording takes the new rate.
        """
        if self.rate_hz != self.recorder.rate_hz:
            if self.recorder.samples_written:
                raise ConfigError(f"SigMF TX recording {self.recorder.data}: the rate changed from "
                                  f"{self.recorder.rate_hz:g} to {self.rate_hz:g} Hz after "
                                  f"{self.recorder.samples_written} samples; a recording has one sample rate "
                                  "(close it and open a new one)")
            if self.recorder.start_ticks is not None:  # an empty timed SOB came first: its tick, at the new rate
                self.recorder.start_ticks = rescale_ticks(self.recorder.start_ticks, self.recorder.rate_hz,
                                                          self.rate_hz)
            self.recorder.rate_hz = self.rate_hz
        if not self._started:
            self._started = True
            if time_ticks is not None:
                # anchor at the first burst: filling back to tick 0 is ~1e15 zeros at UNIX time
                self.next_ticks = int(time_ticks)
                self.recorder.set_start_ticks(self.next_ticks)
        if time_ticks is not None and time_ticks > self.next_ticks:
            gap = time_ticks - self.next_ticks
            if gap > _MAX_FILL:
                raise InputError(f"SigMF TX: a time jump of {gap} samples is too large to fill with silence")
            shape = (gap,) if self.recorder.fmt == "fc32" else (gap, 2)
            self.recorder.write(np.zeros(shape, np.complex64 if self.recorder.fmt == "fc32" else np.int16))
            self.next_ticks = time_ticks
        self.recorder.set_frequency(self.center_freq_hz)
        self.recorder.write(samples)
        self.next_ticks += samples.shape[0]
        self.stats.frames += 1
        self.stats.samples += samples.shape[0]
        return samples.shape[0]

    def close(self) -> None:
        self.recorder.close()


def record(device, path: str | Path, num_samps: int, *, cpu_format: str = "fc32", timeout_s: float = 1.0,
           progress=None) -> dict:
    """Record *num_samps* from *device*'s RX into a SigMF recording; return a summary.

    Overflows become ``overflow`` annotations; the recording stops early after a timeout.
    The first sample's time (``RXMetadata.time_spec``) is written as ``core:global_index``.
    """
    from .types import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode

    streamer = device.get_rx_stream(StreamArgs(cpu_format, "sc16"))
    rec = SigMFRecorder(path, cpu_format, device.get_rx_rate(), device.get_rx_freq())
    shape = (16384,) if cpu_format == "fc32" else (16384, 2)
    buffer = np.zeros(shape, np.complex64 if cpu_format == "fc32" else np.int16)
    md = RXMetadata()
    streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))
    got = overflows = lost = 0
    try:
        while got < num_samps:
            want = min(buffer.shape[0], num_samps - got)
            n = streamer.recv(buffer[:want], md, timeout_s)
            if md.error_code == RXMetadataErrorCode.overflow:
                overflows += 1
                lost += md.lost_samples
                rec.annotate_overflow(md.lost_samples)
                continue
            if md.error_code == RXMetadataErrorCode.timeout and n == 0:
                log.warning("record: timed out after %d samples", got)
                break
            if not rec.samples_written and n and md.has_time_spec:
                rec.set_start_ticks(md.time_spec.to_ticks(rec.rate_hz))  # the first sample's tick
            rec.set_frequency(device.get_rx_freq())
            rec.write(buffer[:n])
            got += n
            if progress is not None:
                progress(n)
    finally:
        streamer.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
        meta = rec.close()
    return {"path": str(meta), "samples": got, "overflows": overflows, "lost_samples": lost}
