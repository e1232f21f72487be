"""The native vusrp wire format: a 56-byte little-endian header, then the samples.

Every message is a ZeroMQ message whose part 0 starts with the header (``FrameHeader``).
A data frame carries exactly ``num_samps`` samples in the header's format, ``cf32_le``
(8 bytes per sample) or ``ci16_le`` (4 bytes per sample), in one of two layouts:

* two parts (version 1): the header alone in part 0, the samples in part 1. Both ends move
  large sample buffers without copying (``copy=False``).
* inline (version 2, flag ``INLINE``): one part, the header followed by the samples (at byte
  offset 56, a multiple of 8). For small frames: one ZeroMQ message part instead of two costs
  less than the copy it takes.

The sample array that ``decode_parts`` returns is aligned to the sample size: 8 bytes for
``fc32``, 4 for ``sc16``. The wire layout alone cannot promise it: over ``tcp`` and ``ipc``
libzmq hands out a message of less than its 8 KiB receive batch as a slice of the shared
receive buffer, at any address. Such a misaligned array (one flag test tells) is copied
into an aligned one; an aligned one (every large part, which libzmq allocates itself) is a
zero-copy view.

A frame is written in the lowest version that can express it (two-part frames and credit
as version 1), so a version-1 peer still reads everything but inline frames, which it
refuses as an unknown version. The layout is specified, with test vectors, in ``docs/wire.md``.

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
    "VERSION_INLINE",
    "VERSIONS",
    "HEADER",
    "HEADER_SIZE",
    "MAX_SAMPS",
    "Kind",
    "Format",
    "Flag",
    "FrameHeader",
    "encode_frame",
    "decode_frame",
    "decode_parts",
    "sample_bytes",
]

MAGIC = b"VUSP"
VERSION = 1  # the base version: two-part data frames and credit frames
VERSION_INLINE = 2  # version 1 plus the INLINE flag (header and samples in one part)
VERSIONS = (VERSION, VERSION_INLINE)  # what this end reads
# magic, version, kind, format, flags, stream_id, num_samps, seq, time_ticks, lost_samps, rate_hz, center_freq_hz
HEADER = struct.Struct("<4sBBBBIIQqQdd")
HEADER_SIZE = HEADER.size  # 56
_PACK = HEADER.pack
_UNPACK = HEADER.unpack
_UNPACK_FROM = HEADER.unpack_from
_PREFIX_FROM = struct.Struct("<Q").unpack_from  # magic, version, kind, format, flags as one integer
_FIELDS_FROM = struct.Struct("<BBBIIQqQdd").unpack_from  # the FrameHeader fields, from offset 5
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
    INLINE = 0x8  # version 2, DATA only: the samples follow the header in part 0 (one part)


_KNOWN_FLAGS = int(Flag.SOB | Flag.EOB | Flag.GAP)  # version 1
_INLINE = int(Flag.INLINE)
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
        ``Flag`` bits: ``SOB``, ``EOB``, ``GAP``, and ``INLINE`` (the layout it came in or
        is to be sent in; ``encode_frame`` follows it).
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
        """The 56 header bytes (version 2 if ``INLINE`` is set, else version 1)."""
        return _PACK(MAGIC, VERSION_INLINE if self.flags & _INLINE else VERSION, *self)


def encode_frame(header: FrameHeader, samples: np.ndarray | None = None) -> list[Any]:
    """Encode one message: ``[header_bytes]``, ``[header_bytes, sample_buffer]``, or, with
    ``Flag.INLINE`` in ``header.flags``, ``[header_bytes + sample_bytes]``.

    Parameters
    ----------
    header : FrameHeader
        Its ``num_samps`` must equal the number of samples.
    samples : ndarray, optional
        complex64 (``FC32``) or int16 of shape (n, 2) (``SC16``), C-contiguous; sent without
        a copy. Omitted for ``CREDIT`` frames.
    """
    if header.kind == Kind.CREDIT:
        if header.flags & _INLINE:
            raise FrameError("encode_frame: INLINE is for DATA frames only")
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
    samples = np.ascontiguousarray(samples)
    if header.flags & _INLINE:
        return [_PACK(MAGIC, VERSION_INLINE, *header) + samples.data]
    return [_PACK(MAGIC, VERSION, *header), samples]


def decode_frame(parts: list[Any], max_samps: int = MAX_SAMPS) -> tuple[FrameHeader, np.ndarray]:
    """Decode and validate one message given as the list of its parts.

    Parts may be ``bytes``, ``zmq.Frame`` or anything with the buffer protocol.

    Returns
    -------
    (FrameHeader, ndarray)
        The samples (complex64, or int16 (n, 2)), aligned to the sample size (8 bytes for
        fc32, 4 for sc16); empty for ``CREDIT`` frames. Normally a zero-copy view of the
        message; a copy where the message's buffer is not so aligned (a small message over
        ``tcp``/``ipc``, which libzmq hands out as a slice of its shared receive buffer). A
        two-part frame's array is read-only (over ``inproc`` its buffer is the sender's); an
        inline frame's is as writable as the buffer given.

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
    if not isinstance(head, bytes):
        head = _byte_view(head)
    body = None
    if nparts == 2:
        body = parts[1]
        if not isinstance(body, bytes):
            body = _byte_view(body)
    return decode_parts(head, body, max_samps)


def decode_parts(head: Any, body: Any = None, max_samps: int = MAX_SAMPS) -> tuple[FrameHeader, np.ndarray]:
    """Decode and validate a message from its first part and its second (``None``: one part).

    The fast path of ``decode_frame``, for endpoints that read a message part by part: the
    parts must report their size in bytes with ``len()`` (``bytes``, ``zmq.Frame``, a
    ``memoryview`` of format ``B``). A good frame costs one ``struct`` unpack, one dictionary
    look-up for magic, version, kind, format and flags together, and a handful of
    comparisons; only a bad one pays for finding out which field is wrong.

    Returns and raises as ``decode_frame``.
    """
    head_nbytes = len(head)
    if head_nbytes < HEADER_SIZE:
        raise FrameError(f"header is {head_nbytes} bytes, expected {HEADER_SIZE}")
    layout = _LAYOUTS.get(_PREFIX_FROM(head)[0])
    if layout is None:
        _refuse_prefix(_UNPACK_FROM(head))
    fields = _FIELDS_FROM(head, 5)  # kind, fmt, flags, stream_id, num_samps, seq, time_ticks, lost_samps, rate, freq
    rate_hz = fields[8]
    if not 0.0 < rate_hz < _INF:
        raise FrameError(f"rate_hz must be finite and > 0, got {rate_hz!r}")
    if not -_INF < fields[9] < _INF:
        raise FrameError(f"center_freq_hz must be finite, got {fields[9]!r}")
    if fields[7] and not fields[2] & _GAP:
        raise FrameError(f"lost_samps={fields[7]} without the GAP flag")
    view, size, inline, word, empty = layout
    if view is None:  # CREDIT
        if head_nbytes != HEADER_SIZE:
            raise FrameError(f"header is {head_nbytes} bytes, expected {HEADER_SIZE}")
        if body is not None:
            raise FrameError("a CREDIT frame has one part")
        return _NEW_HEADER(FrameHeader, fields), _EMPTY
    num_samps = fields[4]
    if num_samps > max_samps:
        raise FrameError(f"num_samps={num_samps} exceeds the limit {max_samps}")
    if inline:
        if body is not None:
            raise FrameError("an INLINE frame has one part")
        expected = HEADER_SIZE + num_samps * size
        if head_nbytes != expected:
            raise FrameError(f"inline frame is {head_nbytes} bytes, header says {num_samps} samples "
                             f"= {expected} bytes")
        # a view of the message itself: the receiver's own copy (never the sender's buffer), so it
        # is left as writable as the buffer is (bytes: read-only; zmq.Frame: writable). Made as
        # one unsigned word per sample (u8, u4), whose alignment is the sample size, so that one
        # flag test tells whether the samples are aligned, then viewed as the samples (complex64,
        # or int16 pairs: a subarray dtype, which makes the (n, 2) shape)
        samples = np.frombuffer(head, word, num_samps, HEADER_SIZE)
        if not samples.flags.aligned:  # a small message in libzmq's shared receive buffer
            samples = _aligned_copy(samples)
        return _NEW_HEADER(FrameHeader, fields), samples.view(view)
    else:
        if head_nbytes != HEADER_SIZE:
            raise FrameError(f"header is {head_nbytes} bytes, expected {HEADER_SIZE}")
        if body is None:
            raise FrameError("a DATA frame needs a sample part")
        body_nbytes = len(body)
        expected = num_samps * size
        if body_nbytes != expected:
            raise FrameError(f"sample part is {body_nbytes} bytes, header says {num_samps} samples "
                             f"= {expected} bytes")
        if not expected:
            return _NEW_HEADER(FrameHeader, fields), empty
        samples = np.frombuffer(body, word)  # one word per sample: see the inline case
        if not samples.flags.aligned:
            samples = _aligned_copy(samples)
        samples = samples.view(view)
        samples.setflags(write=False)  # over inproc a zero-copy part is the sender's own buffer
    return _NEW_HEADER(FrameHeader, fields), samples


def _aligned_copy(words: np.ndarray) -> np.ndarray:
    """A copy of *words* in memory aligned to their size (numpy allocates at least 16-byte aligned),
    as writable as *words*."""
    copy = words.copy()
    if not words.flags.writeable:
        copy.setflags(write=False)
    return copy


def _byte_view(part: Any) -> memoryview:
    view = memoryview(part)
    return view if view.format == "B" and view.ndim == 1 else view.cast("B")


def _refuse_prefix(values: tuple) -> None:
    """Raise the ``FrameError`` naming the first bad field among magic, version, kind, format, flags."""
    magic, version, kind, fmt, flags = values[:5]
    if magic != MAGIC:
        raise FrameError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version not in VERSIONS:
        raise FrameError(f"unknown wire version {version} (this end speaks {', '.join(map(str, VERSIONS))})")
    if kind not in _KINDS:
        raise FrameError(f"unknown frame kind {kind}")
    if fmt not in _DTYPES_BY_INT:
        raise FrameError(f"unknown sample format {fmt}")
    known = _KNOWN_FLAGS | (_INLINE if version >= VERSION_INLINE else 0)
    if flags & ~known:
        raise FrameError(f"unknown flag bits 0x{flags & ~known:02x} (version {version})")
    raise FrameError("INLINE is for DATA frames only, not CREDIT")


_NEW_HEADER = tuple.__new__
_INF = math.inf
_KINDS = frozenset(int(k) for k in Kind)
_DTYPES_BY_INT = {int(f): (_DTYPES[f], _BYTES_PER_SAMPLE[f]) for f in Format}
_CREDIT = int(Kind.CREDIT)
_SC16 = int(Format.SC16)
_GAP = int(Flag.GAP)
_EMPTY = np.empty(0, np.complex64)
_EMPTY.flags.writeable = False
_EMPTY_OF = {dtype: np.empty(0, dtype) for dtype, _ in _DTYPES_BY_INT.values()}
for _empty in _EMPTY_OF.values():
    _empty.flags.writeable = False


_WORDS = {8: np.dtype("<u8"), 4: np.dtype("<u4")}  # an unsigned word of each sample size (its alignment)
# what the words are viewed as: complex64; int16 pairs as a subarray dtype (the view is (n, 2) int16)
_VIEWS = {Format.FC32: _DTYPES[Format.FC32], Format.SC16: np.dtype((_DTYPES[Format.SC16], (2,)))}
_EMPTY_SAMPLES = {Format.FC32: _EMPTY_OF[_DTYPES[Format.FC32]],
                  Format.SC16: _EMPTY_OF[_DTYPES[Format.SC16]].reshape(0, 2)}


def _layouts() -> dict[tuple, tuple]:
    """Every valid header prefix (magic, version, kind, format, flags as a u64) -> (sample view dtype or None
    for CREDIT, bytes per sample, inline, the word dtype of one sample, the empty sample array)."""
    table = {}
    for version in VERSIONS:
        for kind in Kind:
            for fmt in Format:
                size = _DTYPES_BY_INT[int(fmt)][1]
                for flags in range(_KNOWN_FLAGS + _INLINE + 1):
                    inline = bool(flags & _INLINE)
                    if flags & ~(_KNOWN_FLAGS | _INLINE) or (inline and (version < VERSION_INLINE or kind != Kind.DATA)):
                        continue
                    prefix = _PREFIX_FROM(MAGIC + bytes([version, int(kind), int(fmt), flags]))[0]
                    table[prefix] = (None if kind == Kind.CREDIT else _VIEWS[fmt], size, inline, _WORDS[size],
                                     _EMPTY_SAMPLES[fmt])
    return table


_LAYOUTS = _layouts()
