"""IQ recordings: raw ``.cf32``/``.sc16`` files (by extension) and SigMF (via the ``sigmf`` package).

* ``.cf32`` / ``.fc32`` / ``.cfile``: interleaved little-endian float32 I/Q (GNU Radio's file_sink).
* ``.sc16``: interleaved little-endian int16 I/Q, full scale 32767 (UHD's wire format).
* ``.sigmf-meta`` / ``.sigmf-data`` / ``.sigmf`` (a base name): a SigMF pair, datatype
  ``cf32_le`` or ``ci16_le``; sample rate and centre frequency go into the metadata.
* ``NAME.sigmf`` that is a file: a SigMF archive (an uncompressed tar of one ``.sigmf-meta`` and
  its ``.sigmf-data``, as ``SigMFFile.archive`` writes), read in place (read only: the writers
  write pairs). A compressed archive, or one of several recordings, is refused: extract it.

Reading is streaming (memory-mapped), so hour-long recordings need no more memory than a chunk.

A SigMF recording's ``core:sha512``, when it has one, is checked at open (a truncated or
corrupt data file is an :class:`~sounder.errors.InputError`). Samples a recorder lost are not
in its data file; SigMF says where and how many by a capture whose ``core:global_index`` jumps
ahead, and vusrp also by an ``overflow`` annotation (comment ``lost=N``), counted once when
both say it. :attr:`IqFile.gaps` lists them, and :meth:`IqFile.timeline` reads the recording
with each gap filled with zeros (what the radio path does with an overflow), so the sample
indices and times after a gap are the recording's own.
"""

from __future__ import annotations

import hashlib
import math
import re
import stat
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .convert import fc32_to_sc16, sc16_to_fc32
from .errors import InputError

__all__ = ["FORMATS", "MAX_GAP_FILL", "IqFile", "format_of", "open_iq", "read_iq", "write_iq", "IqWriter"]

FORMATS = ("cf32", "sc16", "sigmf")
_EXT = {".cf32": "cf32", ".fc32": "cf32", ".cfile": "cf32", ".sc16": "sc16",
        ".sigmf-meta": "sigmf", ".sigmf-data": "sigmf", ".sigmf": "sigmf"}
_SIGMF_TYPES = {"cf32": "cf32_le", "sc16": "ci16_le"}
_LOST = re.compile(r"lost=(\d+)")
# a gap larger than this is not filled with zeros (a clock that jumped, not samples to wait through)
MAX_GAP_FILL = 1 << 28


def format_of(path: str | Path, fmt: str | None = None) -> str:
    """The format of *path*: *fmt* if given, else from its extension."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise InputError(f"{path}: unknown format {fmt!r} (choose from {FORMATS})")
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix not in _EXT:
        raise InputError(f"{path}: cannot tell the IQ format from the extension {suffix!r} "
                         f"(use one of {sorted(_EXT)} or give the format)")
    return _EXT[suffix]


def _sigmf_paths(path: str | Path) -> tuple[Path, Path]:
    """The ``(meta, data)`` pair for a SigMF name: ``NAME``, ``NAME.sigmf``, ``NAME.sigmf-meta`` or
    ``NAME.sigmf-data`` (suffix case-insensitive).

    The suffix is cut as a string: ``Path.with_suffix`` would also cut at a dot inside ``NAME``
    (``capture_3.4GHz`` -> ``capture_3``).
    """
    text = str(path)
    for suffix in (".sigmf-meta", ".sigmf-data", ".sigmf"):
        if text.lower().endswith(suffix):
            text = text[: -len(suffix)]
            break
    return Path(text + ".sigmf-meta"), Path(text + ".sigmf-data")


@dataclass
class IqFile:
    """An opened recording: ``raw`` is a read-only memory map of the raw data.

    Use :meth:`chunks` (complex64 pieces) or :meth:`read` (all of it, complex64), or
    :meth:`timeline` for the recording's own timeline: the same chunks with each of
    :attr:`gaps` (``(index in raw, samples lost before it)``, SigMF only) filled with zeros.
    :attr:`notes` says what a reader should be told (the gaps, losses that are not filled).
    """

    path: Path
    format: str
    raw: np.ndarray  # complex64 (n,) or int16 (n, 2)
    sample_rate_hz: float | None = None
    center_freq_hz: float | None = None
    metadata: dict = field(default_factory=dict)
    # (index in raw of the first sample after the gap, samples lost there), filled by timeline()
    gaps: list[tuple[int, int]] = field(default_factory=list)
    # what a reader should be told (losses not filled: before the first or after the last sample, too large)
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.raw.shape[0])

    @property
    def lost_samples(self) -> int:
        """Samples lost in the gaps :meth:`timeline` fills."""
        return sum(lost for _, lost in self.gaps)

    def timeline(self, chunk_samples: int = 1 << 18) -> Iterator[np.ndarray]:
        """The recording as consecutive complex64 chunks of at most *chunk_samples*, each gap
        (:attr:`gaps`) filled with that many zeros, so sample ``k`` of the stream is at the
        recording's own sample time ``k``."""
        if chunk_samples < 1:
            raise InputError(f"chunk_samples={chunk_samples!r} must be >= 1")
        position = 0
        for index, lost in [*self.gaps, (len(self), 0)]:
            for start in range(position, index, chunk_samples):
                yield self._convert(self.raw[start: min(index, start + chunk_samples)])
            for start in range(0, lost, chunk_samples):
                yield np.zeros(min(chunk_samples, lost - start), np.complex64)
            position = index

    def lost_in(self, start: int, count: int) -> int:
        """Zero-filled samples of :meth:`timeline` within its samples ``start .. start+count``."""
        total, shift = 0, 0
        for index, lost in self.gaps:
            first = index + shift  # where the gap's zeros begin in the timeline
            total += max(0, min(first + lost, start + count) - max(first, start))
            shift += lost
        return total

    def _convert(self, part: np.ndarray) -> np.ndarray:
        if self.raw.dtype == np.int16:
            return sc16_to_fc32(np.ascontiguousarray(part))
        return np.array(part, dtype=np.complex64)

    def read(self, start: int = 0, count: int | None = None) -> np.ndarray:
        """Samples ``start .. start+count`` as complex64 (all by default)."""
        stop = len(self) if count is None else min(len(self), start + count)
        return self._convert(self.raw[start:stop])

    def chunks(self, chunk_samples: int = 1 << 18) -> Iterator[np.ndarray]:
        """The recording as consecutive complex64 chunks."""
        if chunk_samples < 1:
            raise InputError(f"chunk_samples={chunk_samples!r} must be >= 1")
        for start in range(0, len(self), chunk_samples):
            yield self._convert(self.raw[start: start + chunk_samples])


def _map_raw(data_path: Path, fmt: str, offset_bytes: int = 0, size_bytes: int | None = None,
             what: str | None = None) -> np.ndarray:
    """Memory-map *size_bytes* (default: the rest of the file) from *offset_bytes* of *data_path*;
    *what* names the data in messages (an archive's member)."""
    try:
        info = data_path.stat()
    except OSError as exc:
        raise InputError(f"{data_path}: cannot open IQ file ({exc})") from exc
    if not stat.S_ISREG(info.st_mode):
        # stat() succeeds on a directory (or a FIFO); memory-mapping it would not
        kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
        raise InputError(f"{data_path}: cannot open IQ file (it is {kind})")
    name = what or str(data_path)
    if size_bytes is None:
        size = info.st_size - offset_bytes
    elif offset_bytes + size_bytes > info.st_size:
        raise InputError(f"{name}: truncated ({size_bytes} bytes announced from byte {offset_bytes}, "
                         f"the file has {info.st_size})")
    else:
        size = size_bytes
    item = 8 if fmt == "cf32" else 4
    if size % item:
        raise InputError(f"{name}: {size} bytes is not a whole number of {fmt} samples ({item} bytes each)")
    n = size // item
    if n == 0:
        return np.zeros(0, np.complex64) if fmt == "cf32" else np.zeros((0, 2), np.int16)
    try:
        if fmt == "cf32":
            return np.memmap(data_path, dtype="<c8", mode="r", offset=offset_bytes, shape=(n,))
        return np.memmap(data_path, dtype="<i2", mode="r", offset=offset_bytes, shape=(n, 2))
    except OSError as exc:  # e.g. no read permission
        raise InputError(f"{data_path}: cannot open IQ file ({exc})") from exc


def open_iq(path: str | Path, fmt: str | None = None) -> IqFile:
    """Open a recording for streaming reads (see :class:`IqFile`)."""
    fmt = format_of(path, fmt)
    if fmt != "sigmf":
        return IqFile(Path(path), fmt, _map_raw(Path(path), fmt))
    from sigmf import sigmffile
    from sigmf.error import SigMFError

    archive = Path(path)
    if str(archive).lower().endswith(".sigmf") and archive.is_file():
        return _open_archive(archive)
    meta_path, data_path = _sigmf_paths(path)
    try:
        # the checksum is checked below, on the bytes mapped (the package's check reads the data in 4 KiB)
        handle = sigmffile.fromfile(str(meta_path), skip_checksum=True)
    except (SigMFError, OSError, ValueError) as exc:
        raise InputError(f"{meta_path}: not a readable SigMF recording ({exc})") from exc
    kind = _sigmf_kind(handle, str(meta_path))
    raw = _map_raw(data_path, kind)
    _check_sha512(handle, data_path, 0, data_path.stat().st_size, str(meta_path))
    return _sigmf_iq(handle, data_path, raw, str(meta_path))


def _check_sha512(handle, data_path: Path, offset: int, size: int, where: str) -> None:
    """Raise :class:`InputError` if the data do not match the recording's ``core:sha512``."""
    expected = handle.get_global_field("core:sha512")
    if expected is None:
        return
    digest = hashlib.sha512()
    try:
        with open(data_path, "rb") as fh:
            fh.seek(offset)
            left = size
            while left:
                block = fh.read(min(left, 1 << 22))
                if not block:
                    break
                digest.update(block)
                left -= len(block)
    except OSError as exc:
        raise InputError(f"{data_path}: cannot read the data to check its core:sha512 ({exc})") from exc
    if digest.hexdigest() != expected:
        raise InputError(f"{where}: the data ({data_path}) do not match core:sha512 (truncated or corrupt)")


def _sigmf_gaps(captures: list[dict], annotations: list[dict], total: int, rate_hz, where: str
                ) -> tuple[list[tuple[int, int]], list[str]]:
    """The gaps of a SigMF recording: ``([(index, lost), ...], notes)``.

    A capture with ``core:global_index`` sets the running sample count; after sample 0 a jump
    ahead of the samples before it is a gap (an ``overflow`` annotation at that sample says the
    same and is not counted again). Elsewhere the ``overflow`` annotations say it (two at one
    sample add up). Losses before the first sample, after the last one, or larger than
    :data:`MAX_GAP_FILL` are in the notes instead.
    """
    noted: dict[int, int] = {}
    for note in annotations:
        start = note.get("core:sample_start")
        comment = note.get("core:comment", "")
        match = _LOST.search(comment) if isinstance(comment, str) else None
        if note.get("core:label") == "overflow" and match and isinstance(start, int) and start >= 0:
            noted[start] = noted.get(start, 0) + int(match.group(1))
    ticks: dict[int, int] = {}
    for capture in captures:
        start, index = capture.get("core:sample_start"), capture.get("core:global_index")
        if isinstance(start, int) and isinstance(index, int) and not isinstance(index, bool) and index >= 0:
            ticks[start] = index
    gaps: list[tuple[int, int]] = []
    notes: list[str] = []
    unit = f" ({{:.6g}} s)" if rate_hz else ""
    tick, position = 0, 0
    for index in sorted(set(noted) | set(ticks)):
        if index > total:
            continue
        expected = tick + (index - position)
        if index in ticks:
            jump = ticks[index] - expected
            tick = ticks[index]
            lost = noted.get(index, 0) if index == 0 or jump < 0 else jump
        else:
            lost = noted.get(index, 0)
            tick = expected + lost
        position = index
        if not lost:
            continue
        span = unit.format(lost / rate_hz) if rate_hz else ""
        if index == 0:
            notes.append(f"{where}: {lost} samples{span} were lost before the first sample recorded")
        elif index == total:
            notes.append(f"{where}: {lost} samples{span} were lost after the last sample recorded")
        elif lost > MAX_GAP_FILL:
            notes.append(f"{where}: a gap of {lost} samples{span} at sample {index} is too large to fill with "
                         "zeros; later sample indices count the recorded samples only")
        else:
            gaps.append((index, lost))
    if gaps:
        lost = sum(n for _, n in gaps)
        span = unit.format(lost / rate_hz) if rate_hz else ""
        notes.append(f"{where}: {lost} samples{span} were lost in {len(gaps)} gap(s) (first at sample {gaps[0][0]}); "
                     "they are read as zeros, so later sample indices keep the recording's timeline")
    return gaps, notes


def _sigmf_kind(handle, where: str) -> str:
    """The raw format (``cf32``/``sc16``) of a SigMF recording, after the checks this reader needs."""
    datatype = handle.get_global_field("core:datatype")
    kinds = {v: k for k, v in _SIGMF_TYPES.items()}
    if datatype not in kinds:
        raise InputError(f"{where}: SigMF datatype {datatype!r} not supported (use cf32_le or ci16_le)")
    if handle.get_global_field("core:num_channels", 1) != 1:
        raise InputError(f"{where}: only single-channel recordings are supported")
    return kinds[datatype]


def _sigmf_iq(handle, data_path: Path, raw: np.ndarray, where: str) -> IqFile:
    captures = handle.get_captures()
    freq = captures[0].get("core:frequency") if captures else None
    rate = handle.get_global_field("core:sample_rate")
    usable_rate = rate if isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate) \
        and rate > 0 else None
    gaps, notes = _sigmf_gaps(captures, handle.get_annotations(), int(raw.shape[0]), usable_rate, where)
    return IqFile(data_path, "sigmf", raw, rate, freq, dict(handle.get_global_info()), gaps, notes)


def _open_archive(path: Path) -> IqFile:
    """A SigMF archive: the metadata parsed by ``sigmf``, the data member memory-mapped in place.

    Only an uncompressed tar holds its members as byte ranges of the file, so only it is read
    (``SigMFFile.archive`` writes one); a compressed archive or one holding several recordings
    is an :class:`InputError` saying how to extract it.
    """
    import json
    import tarfile

    from sigmf import SigMFFile
    from sigmf.error import SigMFError

    extract = f"extract it (tar -xf {path}) and open the NAME.sigmf-meta inside"
    try:
        with tarfile.open(path, "r:") as tar:  # "r:": no decompression
            members = [m for m in tar.getmembers() if m.isfile()]
            metas = [m for m in members if m.name.lower().endswith(".sigmf-meta")]
            if len(metas) != 1:
                raise InputError(f"{path}: a SigMF archive with {len(metas)} recordings (.sigmf-meta members); "
                                 f"this reader takes one: {extract}")
            meta = metas[0]
            data_name = meta.name[: -len(".sigmf-meta")] + ".sigmf-data"
            data = next((m for m in members if m.name == data_name), None)
            if data is None:
                raise InputError(f"{path}: the SigMF archive has no {data_name} for {meta.name}: {extract}")
            if data.issparse():
                raise InputError(f"{path}: {data_name} is a sparse tar member, not readable in place: {extract}")
            fh = tar.extractfile(meta)
            text = fh.read() if fh is not None else b""
    except tarfile.ReadError as exc:
        raise InputError(f"{path}: not an uncompressed SigMF archive (a tar; compressed archives are not "
                         f"supported) ({exc}): {extract}") from exc
    except (tarfile.TarError, OSError) as exc:
        raise InputError(f"{path}: cannot read the SigMF archive ({exc})") from exc
    where = f"{path}:{meta.name}"
    try:
        handle = SigMFFile(metadata=json.loads(text.decode("utf-8")))
    except (SigMFError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{where}: not readable SigMF metadata ({exc})") from exc
    kind = _sigmf_kind(handle, where)
    raw = _map_raw(path, kind, offset_bytes=data.offset_data, size_bytes=data.size, what=f"{path}:{data_name}")
    _check_sha512(handle, path, data.offset_data, data.size, where)
    return _sigmf_iq(handle, path, raw, where)


def read_iq(path: str | Path, fmt: str | None = None) -> np.ndarray:
    """Read a whole recording as complex64."""
    return open_iq(path, fmt).read()


class IqWriter:
    """Append chunks (complex, or int16 I/Q; see :meth:`write`) to a recording; a SigMF pair gets
    its metadata on :meth:`close`.

    Parameters
    ----------
    path : str or Path
        Output path; the format comes from the extension unless *fmt* is given.
    fmt : {"cf32", "sc16", "sigmf"} or None
        Output format.
    sample_rate_hz, center_freq_hz : float or None
        Recorded in SigMF metadata.
    sigmf_datatype : {"cf32", "sc16"}
        Sample type inside a SigMF recording.
    description : str
        SigMF ``core:description``.
    """

    def __init__(self, path: str | Path, fmt: str | None = None, *, sample_rate_hz: float | None = None,
                 center_freq_hz: float | None = None, sigmf_datatype: str = "cf32", description: str = "") -> None:
        self.format = format_of(path, fmt)
        if sigmf_datatype not in _SIGMF_TYPES:
            raise InputError(f"sigmf_datatype={sigmf_datatype!r} must be one of {sorted(_SIGMF_TYPES)}")
        self.sample_type = sigmf_datatype if self.format == "sigmf" else self.format
        if self.format == "sigmf":
            self.meta_path, self.data_path = _sigmf_paths(path)
        else:
            self.meta_path, self.data_path = None, Path(path)
        self.sample_rate_hz = sample_rate_hz
        self.center_freq_hz = center_freq_hz
        self.description = description
        self.samples_written = 0
        try:
            self._fh = open(self.data_path, "wb")
        except OSError as exc:
            raise InputError(f"{self.data_path}: cannot write ({exc})") from exc

    def write(self, samples: np.ndarray) -> None:
        """Append *samples*; :attr:`samples_written` counts complex samples (I/Q pairs).

        Accepted, for every format:

        * a 1-D complex array: written as is to cf32, converted with
          :func:`~sounder.convert.fc32_to_sc16` (rounding, saturating) to sc16;
        * int16 I/Q of shape ``(n, 2)``, or flat interleaved of even length ``2n``: written as is
          to sc16, converted with :func:`~sounder.convert.sc16_to_fc32` (full scale 32767) to cf32.

        Raises
        ------
        InputError
            Any other dtype or shape (a real float array, 2-D complex, int32 pairs, an odd number
            of int16 values), or a NaN written to sc16; nothing is written then.
        """
        samples = np.asarray(samples)
        if samples.dtype.kind == "c":
            if samples.ndim != 1:
                raise InputError(f"{self.data_path}: write expects a 1-D complex array, got {samples.dtype} of "
                                 f"shape {samples.shape}")
            if self.sample_type == "sc16":
                data = fc32_to_sc16(samples)
            else:
                data = np.ascontiguousarray(samples, dtype="<c8")
        elif samples.dtype.kind == "i" and samples.dtype.itemsize == 2:
            pairs = samples.reshape(-1, 2) if samples.ndim == 1 and samples.size % 2 == 0 else samples
            if pairs.ndim != 2 or pairs.shape[1] != 2:
                raise InputError(f"{self.data_path}: write expects int16 I/Q of shape (n, 2) or flat interleaved "
                                 f"of even length, got {samples.dtype} of shape {samples.shape}")
            pairs = np.ascontiguousarray(pairs, dtype=np.int16)
            data = pairs if self.sample_type == "sc16" else sc16_to_fc32(pairs)
        else:
            raise InputError(f"{self.data_path}: write expects complex samples or int16 I/Q pairs, got "
                             f"{samples.dtype} of shape {samples.shape}")
        # one row of (n, 2) int16 or one complex64 is one sample
        data = np.ascontiguousarray(data, dtype="<i2" if self.sample_type == "sc16" else "<c8")
        data.tofile(self._fh)
        self.samples_written += int(data.shape[0])

    def close(self) -> None:
        """Flush the data and, for SigMF, write the metadata file."""
        if self._fh.closed:
            return
        self._fh.close()
        if self.format != "sigmf":
            return
        from sigmf import SigMFFile

        info = {"core:datatype": _SIGMF_TYPES[self.sample_type], "core:recorder": "foxhunt sounder",
                "core:description": self.description or "foxhunt PN channel sounder waveform"}
        if self.sample_rate_hz is not None:
            info["core:sample_rate"] = float(self.sample_rate_hz)
        handle = SigMFFile(data_file=str(self.data_path), global_info=info)
        capture = {} if self.center_freq_hz is None else {"core:frequency": float(self.center_freq_hz)}
        handle.add_capture(0, metadata=capture)
        handle.tofile(str(self.meta_path), overwrite=True)

    def __enter__(self) -> IqWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_iq(path: str | Path, samples: np.ndarray, fmt: str | None = None, **options) -> Path:
    """Write *samples* to *path* in one go (see :class:`IqWriter` for the options); returns the data path."""
    with IqWriter(path, fmt, **options) as writer:
        writer.write(samples)
    return writer.data_path
