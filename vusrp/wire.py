"""The native vusrp wire format: a 56-byte little-endian header frame plus a sample frame.

Every message is a ZeroMQ multipart message. Part 0 is the header (``FrameHeader``),
part 1 (data frames only) holds exactly ``num_samps`` samples in the header's format,
``cf32_le`` (8 bytes per sample) or ``ci16_le`` (4 bytes per sample). Keeping the samples
in their own part lets both ends move them without copying (``copy=False``) and keeps
them aligned. The layout is specified, with test vectors, in ``docs/wire.md``.

``decode_frame`` never trusts its input: every check failure raises ``FrameError``
naming the field, so a service can count the frame, log it and carry on.
"""

from __future__ import annotations

import enum
import math
import struct
from typing import Any, NamedTuple

import numpy as np

from .errors import FrameError

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER",
    "HEADER_SIZE",
    "MAX_SAMPS",
    "Kind",
    "Format",
    "Flag",
    "FrameHeader",
    "encode_frame",
    "decode_frame",
    "sample_bytes",
]

MAGIC = b"VUSP"
VERSION = 1
# magic, version, kind, format, flags, stream_id, num_samps, seq, time_ticks, lost_samps, rate_hz, center_freq_hz
HEADER = struct.Struct("<4sBBBBIIQqQdd")
HEADER_SIZE = HEADER.size  # 56
_PACK = HEADER.pack
_UNPACK = HEADER.unpack
MAX_SAMPS = 1 << 24  # 16 Mi samples per frame: 128 MiB of fc32, the hard upper bound


class Kind(enum.IntEnum):
    """What a frame is."""

    DATA = 0  # samples travelling downstream
    CREDIT = 1  # lockstep flow control travelling upstream: num_samps more samples may be sent


class Format(enum.IntEnum):
    """Sample format of a data frame (SigMF names in the comments)."""

    FC32 = 1  # cf32_le: complex64
    SC16 = 2  # ci16_le: int16 I, int16 Q


class Flag(enum.IntFlag):
    """Frame flags."""

    SOB = 0x1  # start of burst
    EOB = 0x2  # end of burst
    GAP = 0x4  # samples were lost before this frame (lost_samps says how many)


_KNOWN_FLAGS = int(Flag.SOB | Flag.EOB | Flag.GAP)
_DTYPES = {Format.FC32: np.dtype("<c8"), Format.SC16: np.dtype("<i2")}
_BYTES_PER_SAMPLE = {Format.FC32: 8, Format.SC16: 4}
FORMAT_NAMES = {"fc32": Format.FC32, "sc16": Format.SC16}


def sample_bytes(fmt: Format) -> int:
    """Bytes per complex sample of *fmt*."""
    return _BYTES_PER_SAMPLE[Format(fmt)]


class FrameHeader(NamedTuple):
    """The metadata frame of a vusrp message (a named tuple: cheap to build and compare).

    The fields follow the wire order after magic and version; ``kind``, ``fmt`` and
    ``flags`` compare equal to ``Kind``, ``Format`` and ``Flag`` members.

    Attributes
    ----------
    kind : int
        ``Kind.DATA`` or ``Kind.CREDIT``.
    fmt : int
        ``Format`` of the data part.
    flags : int
        ``Flag`` bits: ``SOB``, ``EOB``, ``GAP``.
    stream_id : int
        Which stream (uint32) the frame belongs to.
    num_samps : int
        Samples in the data part (for ``CREDIT``: samples granted).
    seq : int
        Per-stream sequence number (uint64), +1 per frame.
    time_ticks : int
        Time of the first sample, in samples at ``rate_hz`` since the stream's epoch.
    lost_samps : int
        Samples lost just before this frame (non-zero only with ``GAP``).
    rate_hz : float
        Sample rate.
    center_freq_hz : float
        RF centre frequency the samples are referred to.
    """

    kind: int = Kind.DATA
    fmt: int = Format.FC32
    flags: int = 0
    stream_id: int = 0
    num_samps: int = 0
    seq: int = 0
    time_ticks: int = 0
    lost_samps: int = 0
    rate_hz: float = 1.0
    center_freq_hz: float = 0.0

    def pack(self) -> bytes:
        """The 56 header bytes."""
        return _PACK(MAGIC, VERSION, *self)


def encode_frame(header: FrameHeader, samples: np.ndarray | None = None) -> list[Any]:
    """Encode one message: ``[header_bytes]`` or ``[header_bytes, sample_buffer]``.

    Parameters
    ----------
    header : FrameHeader
        Its ``num_samps`` must equal the number of samples.
    samples : ndarray, optional
        complex64 (``FC32``) or int16 of shape (n, 2) (``SC16``), C-contiguous; sent without
        a copy. Omitted for ``CREDIT`` frames.
    """
    if header.kind == Kind.CREDIT:
        return [header.pack()]
    if samples is None:
        raise FrameError("encode_frame: a DATA frame needs samples")
    dtype = _DTYPES[Format(header.fmt)]
    count = samples.shape[0]
    if samples.dtype != dtype or (header.fmt == Format.SC16 and samples.shape[1:] != (2,)):
        raise FrameError(f"encode_frame: samples of dtype {samples.dtype} shape {samples.shape} "
                         f"do not match format {Format(header.fmt).name}")
    if count != header.num_samps:
        raise FrameError(f"encode_frame: header.num_samps={header.num_samps} but {count} samples given")
    return [_PACK(MAGIC, VERSION, *header), np.ascontiguousarray(samples)]


def decode_frame(parts: list[Any], max_samps: int = MAX_SAMPS) -> tuple[FrameHeader, np.ndarray]:
    """Decode and validate one message.

    Parts may be ``bytes``, ``zmq.Frame`` or anything with the buffer protocol.

    Returns
    -------
    (FrameHeader, ndarray)
        The samples as a read-only zero-copy view (complex64, or int16 (n, 2)); empty for
        ``CREDIT`` frames.

    Raises
    ------
    FrameError
        On any malformed field: part count, sizes, magic, version, kind, format, flags,
        sample count above *max_samps*, a non-finite or non-positive rate.
    """
    nparts = len(parts)
    if not 1 <= nparts <= 2:
        raise FrameError(f"frame has {nparts} parts, expected 1 or 2")
    head = parts[0]
    head_bytes = memoryview(head).nbytes
    if head_bytes != HEADER_SIZE:
        raise FrameError(f"header is {head_bytes} bytes, expected {HEADER_SIZE}")
    values = _UNPACK(head)
    magic, version, kind, fmt, flags = values[:5]
    rate_hz, freq_hz = values[10], values[11]
    if magic != MAGIC:
        raise FrameError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise FrameError(f"unknown wire version {version} (this end speaks {VERSION})")
    if kind not in _KINDS:
        raise FrameError(f"unknown frame kind {kind}")
    if fmt not in _DTYPES_BY_INT:
        raise FrameError(f"unknown sample format {fmt}")
    if flags & ~_KNOWN_FLAGS:
        raise FrameError(f"unknown flag bits 0x{flags & ~_KNOWN_FLAGS:02x}")
    if not (0.0 < rate_hz < math.inf):
        raise FrameError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if not -math.inf < freq_hz < math.inf:
        raise FrameError(f"center_freq_hz must be finite, got {freq_hz!r}")
    if values[9] and not flags & _GAP:
        raise FrameError(f"lost_samps={values[9]} without the GAP flag")
    header = _MAKE(values[2:])
    num_samps = values[6]
    if kind == _CREDIT:
        if nparts != 1:
            raise FrameError("a CREDIT frame has one part")
        return header, _EMPTY
    if num_samps > max_samps:
        raise FrameError(f"num_samps={num_samps} exceeds the limit {max_samps}")
    if nparts != 2:
        raise FrameError("a DATA frame needs a sample part")
    body = memoryview(parts[1])
    dtype, size = _DTYPES_BY_INT[fmt]
    expected = num_samps * size
    if body.nbytes != expected:
        raise FrameError(f"sample part is {body.nbytes} bytes, header says {num_samps} samples = {expected} bytes")
    if body.format != "B" or body.ndim != 1:
        body = body.cast("B")
    samples = np.frombuffer(body, dtype=dtype)
    if fmt == _SC16:
        samples = samples.reshape(-1, 2)
    return header, samples


_MAKE = FrameHeader._make
_KINDS = frozenset(int(k) for k in Kind)
_DTYPES_BY_INT = {int(f): (_DTYPES[f], _BYTES_PER_SAMPLE[f]) for f in Format}
_CREDIT = int(Kind.CREDIT)
_SC16 = int(Format.SC16)
_GAP = int(Flag.GAP)
_EMPTY = np.empty(0, np.complex64)
_EMPTY.flags.writeable = False
