"""SigMF recording and replay (``type=file``) with the ``sigmf`` package.

A recording is ``NAME.sigmf-data`` (raw ``cf32_le`` or ``ci16_le``) plus ``NAME.sigmf-meta``
(sample rate, a capture per centre frequency and per gap, and an annotation per gap or
overflow), or a SigMF archive ``NAME.sigmf`` (an uncompressed tar of such a pair, read in
place; the suffixes are matched in any case). Lost samples are not in the data file. Each
loss is written twice, both read back: an annotation (label ``overflow``, comment ``lost=N``)
at the index of the next good sample, and, after sample 0, a new capture segment there whose
``core:global_index`` (and ``core:datetime``) jump by the samples lost, as the SigMF spec's
global index convention prescribes. A replay reports the same overflow, with the same count,
at the same place, counted once.

A TX recording (``SigMFSink``) starts at its first burst, an RX recording (``record``) at its
first sample: each capture's ``core:global_index`` is the stream tick of its first sample
(``time = ticks / rate``), lost samples counted, and its ``core:datetime`` the wall time of
the first sample written plus the same offset. A replay (``SigMFSource``) stamps each
capture's first sample with its ``core:global_index`` (tick 0 and on from there when there is
none); a capture whose index jumps ahead of the samples before it is a gap (an overflow of
that many samples, not silence). A recording of 0 samples is valid (an empty data file and
the ``core:sha512`` of no bytes).

A recording open for replay in this process cannot be written over (``ConfigError``), nor
one being recorded replayed; a recorder replaces an existing data file with a new one rather
than truncating it, so a replay in another process keeps the samples it maps.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import math
import os
import re
import stat
import tarfile
import threading
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sigmf import SigMFFile

from .endpoint import EndpointStats
from .errors import ConfigError, InputError, VusrpError
from .types import rescale_ticks
from .wire import Flag, Format, FrameHeader, Kind

__all__ = ["SigMFRecorder", "SigMFSource", "SigMFSink", "SigMFWriteError", "RecordingInfo", "probe", "meta_path",
           "data_path", "record", "SIGMF_MAX_HZ"]

log = logging.getLogger(__name__)

_DATATYPES = {"fc32": "cf32_le", "sc16": "ci16_le"}
_FORMATS = {"cf32_le": Format.FC32, "ci16_le": Format.SC16}
_ITEM_BYTES = {Format.FC32: 8, Format.SC16: 4}
_LOST = re.compile(r"lost=(\d+)")
_REPLAY_SPP = 16384
_MAX_FILL = 1 << 26
_MAX_GLOBAL_INDEX = (1 << 63) - 1  # the SigMF schema's bound on core:global_index
_EMPTY_SHA512 = hashlib.sha512(b"").hexdigest()
_META, _DATA, _ARCHIVE = ".sigmf-meta", ".sigmf-data", ".sigmf"
_INCOMPLETE = "incomplete"  # the annotation label of a recording whose data write failed


#: SigMF's bound on core:sample_rate and on |core:frequency| (Hz)
SIGMF_MAX_HZ = 1e12


def _check_frequency(center_freq_hz: float) -> float:
    freq = float(center_freq_hz)
    if not (math.isfinite(freq) and abs(freq) <= SIGMF_MAX_HZ):
        raise ConfigError(f"SigMF recorder: centre frequency {freq!r} Hz must be within +-{SIGMF_MAX_HZ:g} "
                          "(SigMF's core:frequency)")
    return freq


class SigMFWriteError(VusrpError, OSError):
    """Writing a recording failed (disk full, file size limit, I/O error); names the file."""


# the data files open in this process, by (st_dev, st_ino): a recorder must not truncate what
# a replay maps (SIGBUS there, the recording lost), nor a replay read what is being written
_OPEN_LOCK = threading.Lock()
_REPLAYING: dict[tuple[int, int], int] = {}
_RECORDING: dict[tuple[int, int], int] = {}


def _file_key(path: str | Path) -> tuple[int, int] | None:
    try:
        info = os.stat(path)
    except OSError:
        return None
    return info.st_dev, info.st_ino


def _hold(table: dict[tuple[int, int], int], key: tuple[int, int]) -> None:
    with _OPEN_LOCK:
        table[key] = table.get(key, 0) + 1


def _drop_recording(file, key: tuple[int, int]) -> None:
    """What a recorder holds, let go: its data file closed (a no-op after ``close``) and its entry."""
    try:
        file.close()
    except OSError:
        pass  # a write that failed is reported by close() or write(); a dropped recorder has no one to tell
    finally:
        _release(_RECORDING, key)


def _release(table: dict[tuple[int, int], int], key: tuple[int, int]) -> None:
    with _OPEN_LOCK:
        left = table.get(key, 0) - 1
        if left > 0:
            table[key] = left
        else:
            table.pop(key, None)


def _strip(text: str, suffixes: tuple[str, ...]) -> str:
    """*text* without the first of *suffixes* it ends with, matched in any case."""
    lower = text.lower()
    for suffix in suffixes:
        if lower.endswith(suffix):
            return text[: -len(suffix)]
    return text


def _base(path: str | Path) -> str:
    return _strip(str(path), (_META, _DATA))


def meta_path(path: str | Path) -> Path:
    """``NAME.sigmf-meta`` for NAME, NAME.sigmf-meta or NAME.sigmf-data (suffix in any case)."""
    return Path(_base(path) + _META)


def data_path(path: str | Path) -> Path:
    """``NAME.sigmf-data`` for NAME, NAME.sigmf-meta or NAME.sigmf-data (suffix in any case)."""
    return Path(_base(path) + _DATA)


def _iso(epoch_s: float) -> str:
    return dt.datetime.fromtimestamp(epoch_s, dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _sha512(path: Path, offset: int, size: int) -> str:
    """The SHA-512 of *size* bytes of *path* from *offset* (an archive member's, or a whole file)."""
    digest = hashlib.sha512()
    with open(path, "rb") as fh:
        fh.seek(offset)
        left = size
        while left:
            block = fh.read(min(left, 1 << 22))
            if not block:
                break  # shorter than announced: the digest will not match
            digest.update(block)
            left -= len(block)
    return digest.hexdigest()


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
    failure : str or None
        Why writing the data failed (then ``write`` raised :class:`SigMFWriteError`), or None.

    Raises
    ------
    ConfigError
        *fmt* unknown, or the data file is open for replay in this process (writing it would
        destroy the recording being played).
    SigMFWriteError
        The data file cannot be created.

    Notes
    -----
    An existing regular data file is replaced (unlinked, then created), not truncated: a
    replay of it elsewhere keeps reading the old samples. If a write fails, the samples that
    reached the file are kept (the file is cut to whole samples) and :meth:`close` still writes
    the metadata, marked incomplete: no ``core:sha512``, ``core:description`` saying
    ``INCOMPLETE`` and why, and an annotation labelled ``incomplete`` at the end of the data.
    No metadata of a failed recording claims it is whole.
    """

    def __init__(self, path: str | Path, fmt: str, rate_hz: float, center_freq_hz: float,
                 description: str = "vusrp recording") -> None:
        if fmt not in _DATATYPES:
            raise ConfigError(f"SigMF recorder: fmt={fmt!r} must be fc32 or sc16")
        # SigMF's schema bounds, checked before the file exists: a rate of 1e300 or a frequency
        # of 2e12 had recorded every sample and then failed the schema at close (a traceback)
        rate_hz = float(rate_hz)
        if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= SIGMF_MAX_HZ):
            raise ConfigError(f"SigMF recorder: sample rate {rate_hz!r} Hz must be in (0, {SIGMF_MAX_HZ:g}] "
                              "(SigMF's core:sample_rate)")
        _check_frequency(center_freq_hz)
        self.fmt = fmt
        self.rate_hz = rate_hz
        self.description = description
        self.meta = meta_path(path)
        self.data = data_path(path)
        self.closed = False
        self.failure: str | None = None
        key = _file_key(self.data)
        if key is not None and key in _REPLAYING:
            raise ConfigError(f"SigMF recorder: {self.data} is open for replay in this process (a type=file RX "
                              "stream or SigMFSource); writing it would destroy the recording being played: close "
                              "that stream first, or record to another path")
        try:
            self.data.parent.mkdir(parents=True, exist_ok=True)
            if not self.data.is_symlink() and self.data.is_file():
                self.data.unlink()  # a new file: whoever maps the old one keeps its samples
            self._file = open(self.data, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise SigMFWriteError(f"SigMF recorder: cannot create {self.data}: {exc}") from exc
        info = os.fstat(self._file.fileno())
        self._key = (info.st_dev, info.st_ino)
        _hold(_RECORDING, self._key)
        # a recorder dropped without close() (an exception in the caller) lets go of its file
        # too: else the inode, which the file system reuses once the file is deleted, would stay
        # locked for the process's life
        self._unhold = weakref.finalize(self, _drop_recording, self._file, self._key)
        self._item = 8 if fmt == "fc32" else 4
        self.samples_written = 0
        self.start_ticks: int | None = None
        self._lost_after_first = 0  # samples lost after sample 0: they move the later captures' ticks
        self._created = time.time()
        self._first_time: float | None = None  # UNIX time of sample 0 (core:datetime)
        # [sample_start, frequency, samples lost after sample 0 before sample_start]
        self._captures: list[list] = [[0, float(center_freq_hz), 0]]
        self._annotations: list[tuple[int, int, str, str]] = []

    def write(self, samples: np.ndarray) -> None:
        """Append samples (complex64, or int16 (n, 2)).

        The first sample written sets ``core:datetime`` (the wall clock now) unless
        :meth:`set_start_time` gave it.

        Raises
        ------
        SigMFWriteError
            The write failed (disk full, file size limit...), now or before; the recording
            stops there (see the class notes).
        ConfigError
            The recorder is closed.
        InputError
            *samples* is not complex64 (``fc32``) or int16 pairs (``sc16``).
        """
        if self.closed:
            raise ConfigError(f"SigMF recorder {self.data}: write after close")
        if self.failure is not None:
            raise SigMFWriteError(f"SigMF recorder: writing {self.data} failed earlier ({self.failure}); the "
                                  f"recording stopped at {self.samples_written} samples")
        samples = np.asarray(samples)
        # a silent cast would write what the caller did not mean: complex128 halved in
        # precision, real floats as I only, floats truncated to int16
        want = np.complex64 if self.fmt == "fc32" else np.int16
        if samples.dtype != want or (self.fmt == "sc16" and (samples.ndim != 2 or samples.shape[-1] != 2)):
            shape = "(n,)" if self.fmt == "fc32" else "(n, 2)"
            raise InputError(f"SigMF recorder {self.data}: a {self.fmt} recording takes {np.dtype(want).name} "
                             f"samples of shape {shape}, got {samples.dtype} {samples.shape}")
        if self.fmt == "fc32":
            arr = np.ascontiguousarray(samples, dtype="<c8").reshape(-1)
        else:
            arr = np.ascontiguousarray(samples, dtype="<i2").reshape(-1, 2)
        if arr.shape[0] == 0:
            return
        if self._first_time is None:
            self._first_time = time.time()
        view = memoryview(arr).cast("B")
        done = 0
        try:
            while done < len(view):
                n = self._file.write(view[done:])  # unbuffered: what it returns is in the file
                if not n:
                    raise OSError("the write stored no bytes")
                done += n
        except OSError as exc:
            self._fail(done // self._item, exc)
            raise SigMFWriteError(f"SigMF recorder: writing {self.data} failed after {self.samples_written} "
                                  f"samples: {exc}") from exc
        self.samples_written += arr.shape[0]

    def _fail(self, whole: int, exc: OSError) -> None:
        """Keep the *whole* samples of the failed write that reached the file; drop a partial one."""
        self.samples_written += whole
        self.failure = str(exc) or type(exc).__name__
        try:
            self._file.truncate(self.samples_written * self._item)
        except OSError:  # a device (/dev/full) or a file system that refuses: the count says what is valid
            pass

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

    def set_start_time(self, unix_s: float) -> None:
        """The UNIX time of the first sample (``core:datetime``), when the caller knows it.

        Without it the wall clock at the first :meth:`write` is used.
        """
        unix_s = float(unix_s)
        if not math.isfinite(unix_s) or not 0.0 <= unix_s < 253402300800.0:  # datetime's year 9999
            raise ConfigError(f"SigMF recorder {self.data}: start time {unix_s!r} s is not a UNIX time")
        self._first_time = unix_s

    def set_frequency(self, center_freq_hz: float) -> None:
        """Start a new capture segment if the centre frequency changed."""
        freq = _check_frequency(center_freq_hz)
        last = self._captures[-1]
        if freq == last[1]:
            return
        if last[0] == self.samples_written:  # a segment with no samples yet (sample 0, or a gap's): retune it
            last[1] = freq
        else:
            self._captures.append([self.samples_written, freq, self._lost_after_first])

    def annotate_overflow(self, lost: int) -> None:
        """Record that *lost* samples were lost just before the next sample written.

        An ``overflow`` annotation there and, after sample 0, a new capture segment whose
        ``core:global_index`` and ``core:datetime`` jump by *lost*. A loss before sample 0
        is in ``start_ticks`` (the first sample's own tick).
        """
        lost = int(lost)
        self._annotations.append((self.samples_written, 0, "overflow", f"lost={lost}"))
        if self.samples_written and lost > 0:
            self._lost_after_first += lost
            last = self._captures[-1]
            if last[0] == self.samples_written:
                last[2] = self._lost_after_first
            else:
                self._captures.append([self.samples_written, last[1], self._lost_after_first])

    def annotate(self, start: int, count: int, label: str, comment: str = "") -> None:
        """Any other annotation."""
        self._annotations.append((int(start), int(count), label, comment))

    def close(self) -> Path:
        """Finish the data file and write the metadata; return the ``.sigmf-meta`` path.

        The metadata is written to a temporary file and renamed, so a failure leaves none
        half written. A recording whose data write failed gets the incomplete metadata of
        the class notes (no ``core:sha512``).

        Raises
        ------
        SigMFWriteError
            The data file could not be finished or hashed, or the metadata not written.
        """
        if self.closed:
            return self.meta
        self.closed = True
        try:
            try:
                self._file.close()
            except OSError as exc:
                if self.failure is None:
                    self._fail(0, exc)
        finally:
            self._unhold()  # releases the file once, whichever of close() and the finaliser comes first
        info = {
            "core:datatype": _DATATYPES[self.fmt],
            "core:sample_rate": self.rate_hz,
            "core:version": "1.0.0",
            "core:description": self.description,
            "core:recorder": "vusrp",
        }
        if self.failure is not None:
            info["core:description"] = (f"{self.description} (INCOMPLETE: writing {self.data.name} failed after "
                                        f"{self.samples_written} samples: {self.failure})")
        handle = SigMFFile(global_info=info)
        if self.failure is None:
            size = self.samples_written * self._item
            try:
                digest = _sha512(self.data, 0, size) if size else _EMPTY_SHA512
            except OSError as exc:
                raise SigMFWriteError(f"SigMF recorder: cannot read back {self.data} to hash it: {exc}") from exc
            handle.set_global_field("core:sha512", digest)
        origin = self._first_time if self._first_time is not None else self._created
        # a segment that starts at the end of the data holds no samples (a loss after the last one)
        captures = [c for c in self._captures if c[0] < self.samples_written or c is self._captures[0]]
        for start, freq, lost in captures:
            meta = {"core:frequency": freq, "core:datetime": _iso(origin + (start + lost) / self.rate_hz)}
            if self.start_ticks is not None and self.start_ticks + start + lost <= _MAX_GLOBAL_INDEX:
                meta["core:global_index"] = self.start_ticks + start + lost
            handle.add_capture(start, metadata=meta)
        annotations = list(self._annotations)
        if self.failure is not None:
            annotations.append((self.samples_written, 0, _INCOMPLETE, f"writing the data failed: {self.failure}"))
        for start, count, label, comment in annotations:
            meta = {"core:label": label}
            if comment:
                meta["core:comment"] = comment
            # a gap holds no samples: write no sample_count (old recordings' count 1 still reads)
            handle.add_annotation(start, length=count or None, metadata=meta)
        handle.validate()
        partial = self.meta.with_name(self.meta.name + ".partial")
        try:
            partial.write_text(handle.dumps(pretty=True) + "\n", encoding="utf-8")
            os.replace(partial, self.meta)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise SigMFWriteError(f"SigMF recorder: cannot write {self.meta}: {exc}") from exc
        return self.meta

    def __enter__(self) -> SigMFRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RecordingInfo:
    """A SigMF recording's metadata, checked (see :func:`probe`).

    Attributes
    ----------
    where : str
        The metadata's name in messages (``NAME.sigmf-meta``, or ``ARCHIVE:MEMBER``).
    data : Path
        The file that holds the samples (the ``.sigmf-data``, or the archive).
    offset, nbytes : int
        Where the samples are in *data*, in bytes.
    fmt : Format
        ``Format.FC32`` (``cf32_le``) or ``Format.SC16`` (``ci16_le``).
    rate_hz : float
        ``core:sample_rate``.
    center_freq_hz : float or None
        The first capture's ``core:frequency`` (None without one).
    num_samples : int
        Samples in the data.
    captures, annotations : list of dict
        As in the metadata, sorted by ``core:sample_start``.
    sha512 : str or None
        ``core:sha512``.
    """

    where: str
    data: Path
    offset: int
    nbytes: int
    fmt: Format
    rate_hz: float
    center_freq_hz: float | None
    num_samples: int
    captures: list[dict] = field(default_factory=list)
    annotations: list[dict] = field(default_factory=list)
    sha512: str | None = None


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _locate(path: str | Path) -> tuple[str, Path, str, int, int | None, Path | None]:
    """Find a recording: ``(where, data file, metadata text, data offset, data size, meta file)``.

    *path* is ``NAME``, ``NAME.sigmf-meta``, ``NAME.sigmf-data`` or an archive ``NAME.sigmf``
    (any case); a bare ``NAME`` whose pair is missing opens ``NAME.sigmf`` if that is a file.
    The data size is None for a pair (the data file's own size).
    """
    text = str(path)
    archive = Path(text)
    if text.lower().endswith(_ARCHIVE) and archive.is_file():
        return _locate_archive(archive)
    if text.lower().endswith(_ARCHIVE):
        raise InputError(f"SigMF archive {archive} not found (or not a file)")
    meta = meta_path(path)
    if not meta.exists():
        archive = Path(_base(path) + _ARCHIVE)
        if _base(path) != text:
            raise InputError(f"SigMF recording {meta} not found")
        if archive.is_file():
            return _locate_archive(archive)
        raise InputError(f"SigMF recording {meta} not found (nor an archive {archive})")
    if not meta.is_file():
        raise InputError(f"SigMF recording {meta} is not a file")
    try:
        body = meta.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"SigMF recording {meta} cannot be read: {exc}") from exc
    return str(meta), data_path(meta), body, 0, None, meta


def _locate_archive(path: Path) -> tuple[str, Path, str, int, int | None, Path | None]:
    """An uncompressed SigMF archive of one recording: its metadata, and where its data lies."""
    extract = f"extract it (tar -xf {path}) and open the NAME.sigmf-meta inside"
    try:
        with tarfile.open(path, "r:") as tar:  # "r:": no decompression (the data is read in place)
            members = [m for m in tar.getmembers() if m.isfile()]
            metas = [m for m in members if m.name.lower().endswith(_META)]
            if len(metas) != 1:
                raise InputError(f"SigMF archive {path} holds {len(metas)} recordings (.sigmf-meta members); "
                                 f"type=file plays one: {extract}")
            meta = metas[0]
            data_name = (_strip(meta.name, (_META,)) + _DATA).lower()
            data = next((m for m in members if m.name.lower() == data_name), None)
            if data is None:
                raise InputError(f"SigMF archive {path} has no {data_name} for {meta.name}: {extract}")
            if data.issparse():
                raise InputError(f"SigMF archive {path}: {data.name} is a sparse member, not readable in place: "
                                 f"{extract}")
            fh = tar.extractfile(meta)
            raw = fh.read() if fh is not None else b""
    except tarfile.ReadError as exc:
        raise InputError(f"SigMF archive {path} is not an uncompressed tar (compressed archives are not read "
                         f"in place) ({exc}): {extract}") from exc
    except (tarfile.TarError, OSError) as exc:
        raise InputError(f"SigMF archive {path} cannot be read: {exc}") from exc
    try:
        body = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"SigMF archive {path}:{meta.name} is not UTF-8 text: {exc}") from exc
    return f"{path}:{meta.name}", path, body, data.offset_data, data.size, None


def _check_metadata(metadata, where: str) -> tuple[dict, list, list]:
    """The global object, captures and annotations of *metadata*, every field this reader uses checked."""
    if not isinstance(metadata, dict) or not isinstance(metadata.get("global"), dict):
        raise InputError(f"SigMF recording {where} is malformed: no \"global\" object")
    top = metadata["global"]
    captures = metadata.get("captures", [])
    annotations = metadata.get("annotations", [])
    for name, items in (("captures", captures), ("annotations", annotations)):
        if not isinstance(items, list) or not all(isinstance(item, dict) for item in items):
            raise InputError(f"SigMF recording {where}: \"{name}\" must be a list of objects")
    datatype = top.get("core:datatype")
    if datatype is None:
        raise InputError(f"SigMF recording {where}: global core:datatype is missing")
    if datatype not in _FORMATS:
        raise InputError(f"SigMF recording {where}: datatype {datatype!r} is not cf32_le or ci16_le")
    rate = top.get("core:sample_rate")
    if rate is None:
        raise InputError(f"SigMF recording {where}: global core:sample_rate is missing (a replay needs the rate)")
    if not _is_number(rate) or not math.isfinite(rate) or rate <= 0:
        raise InputError(f"SigMF recording {where}: global core:sample_rate {rate!r} must be a finite number > 0")
    channels = top.get("core:num_channels", 1)
    if not _is_int(channels) or channels != 1:
        raise InputError(f"SigMF recording {where}: global core:num_channels {channels!r} is not 1 (type=file "
                         "plays one channel)")
    digest = top.get("core:sha512")
    if digest is not None and not isinstance(digest, str):
        raise InputError(f"SigMF recording {where}: global core:sha512 {digest!r} is not a string")
    for what, items in (("capture", captures), ("annotation", annotations)):
        for number, item in enumerate(items):
            start = item.get("core:sample_start")
            if start is None:
                raise InputError(f"SigMF recording {where}: {what} {number} has no core:sample_start")
            if not _is_int(start) or start < 0:
                raise InputError(f"SigMF recording {where}: {what} {number} has core:sample_start {start!r}, "
                                 "expected an integer >= 0")
    seen: set[int] = set()
    for item in captures:
        start = item["core:sample_start"]
        if start in seen:
            raise InputError(f"SigMF recording {where}: two captures at core:sample_start {start}")
        seen.add(start)
        freq = item.get("core:frequency")
        if freq is not None and (not _is_number(freq) or not math.isfinite(freq)):
            raise InputError(f"SigMF recording {where}: capture at sample {start} has core:frequency {freq!r}, "
                             "expected a finite number of Hz")
        header = item.get("core:header_bytes", 0)
        if header != 0:
            raise InputError(f"SigMF recording {where}: capture at sample {start} has core:header_bytes "
                             f"{header!r}; type=file reads data without headers")
        index = item.get("core:global_index")
        if index is not None and (not _is_int(index) or not 0 <= index <= _MAX_GLOBAL_INDEX):
            raise InputError(f"SigMF recording {where}: capture at sample {start} has core:global_index "
                             f"{index!r}, expected an integer in 0..2**63-1")
    for item in annotations:
        comment = item.get("core:comment", "")
        if not isinstance(comment, str):
            raise InputError(f"SigMF recording {where}: annotation at sample {item['core:sample_start']} has "
                             f"core:comment {comment!r}, expected a string")
    return top, captures, annotations


def probe(path: str | Path) -> RecordingInfo:
    """Open a recording's metadata, check it, and find its data (not read, nor hashed).

    Parameters
    ----------
    path : str or Path
        ``NAME``, ``NAME.sigmf-meta``, ``NAME.sigmf-data`` or an archive ``NAME.sigmf``.

    Raises
    ------
    InputError
        Naming the metadata file and the field: missing files, bad JSON, an unsupported
        datatype, a ``core:sample_rate`` missing, not a number, 0 or not finite, a
        ``core:frequency`` not a number, a capture or annotation without an integer
        ``core:sample_start`` >= 0 (or past the end of the data), ``core:num_channels`` not 1,
        a bad ``core:global_index``, data that are not whole samples.
    """
    where, data, body, offset, nbytes, _ = _locate(path)
    try:
        metadata = json.loads(body)
    except ValueError as exc:
        raise InputError(f"SigMF recording {where} is malformed: {exc}") from exc
    top, _, _ = _check_metadata(metadata, where)
    try:
        # the sigmf package's view (it sorts the segments); no data file: checked and mapped here
        handle = SigMFFile(metadata=metadata)
    except Exception as exc:  # the sigmf package raises several kinds for a broken file
        raise InputError(f"SigMF recording {where} is malformed: {exc}") from exc
    fmt = _FORMATS[top["core:datatype"]]
    if nbytes is None:
        try:
            info = os.stat(data)
        except OSError as exc:
            raise InputError(f"SigMF data {data} of {where} cannot be opened: {exc}") from exc
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"SigMF data {data} of {where} is not a regular file")
        nbytes = info.st_size
    per = _ITEM_BYTES[fmt]
    if nbytes % per:
        raise InputError(f"SigMF data {data} is {nbytes} bytes, not whole {top['core:datatype']} samples")
    total = nbytes // per
    def order(item: dict) -> int:
        return item["core:sample_start"]

    captures, annotations = sorted(handle.get_captures(), key=order), sorted(handle.get_annotations(), key=order)
    for what, items in (("capture", captures), ("annotation", annotations)):
        for item in items:
            if item["core:sample_start"] > total:
                raise InputError(f"SigMF recording {where}: {what} sample_start {item['core:sample_start']} is past "
                                 f"the end of {data} ({total} samples)")
    freq = captures[0].get("core:frequency") if captures else None
    return RecordingInfo(where, Path(data), offset, nbytes, fmt, float(top["core:sample_rate"]),
                         None if freq is None else float(freq), total, captures, annotations, top.get("core:sha512"))


class SigMFSource:
    """Replay a SigMF recording as a frame source (paced by the wall clock in realtime).

    Parameters
    ----------
    path : str or Path
        ``NAME``, ``NAME.sigmf-meta``, ``NAME.sigmf-data`` or an archive ``NAME.sigmf``.
    realtime : bool
        Pace the frames by their time stamps.
    spp : int
        Samples per frame.

    Attributes
    ----------
    resumable : bool
        True without pacing: a stream stopped and started again continues with the samples
        not yet delivered (a file has no backlog to drop).

    Raises
    ------
    InputError
        A broken recording (see :func:`probe`), or data that do not match ``core:sha512``.
    ConfigError
        The recording is being written in this process.
    """

    def __init__(self, path: str | Path, realtime: bool = False, spp: int = _REPLAY_SPP) -> None:
        info = probe(path)
        self.info = info
        key = _file_key(info.data)
        if key is not None and key in _RECORDING:
            raise ConfigError(f"SigMF recording {info.where}: {info.data} is being recorded in this process "
                              "(a type=file TX stream or a recorder); close it before replaying it")
        self.fmt = info.fmt
        self.rate_hz = info.rate_hz
        self._captures = [(c["core:sample_start"], float(c.get("core:frequency", 0.0))) for c in info.captures]
        # the stream tick of a capture's first sample, where the recording says (core:global_index)
        self._capture_ticks: dict[int, int] = {c["core:sample_start"]: c["core:global_index"] for c in info.captures
                                               if "core:global_index" in c}
        self._gaps: dict[int, int] = {}
        for note in info.annotations:
            match = _LOST.search(note.get("core:comment", ""))
            if note.get("core:label") == "overflow" and match:
                start = note["core:sample_start"]
                self._gaps[start] = self._gaps.get(start, 0) + int(match.group(1))  # two at one place add up
            elif note.get("core:label") == _INCOMPLETE:
                log.warning("SigMF recording %s is incomplete (%s): it ends at sample %d", info.where,
                            note.get("core:comment", "the recorder failed"), note["core:sample_start"])
        try:
            holder = open(info.data, "rb")  # noqa: SIM115 - held (so its inode stays this file's) until close
        except OSError as exc:
            raise InputError(f"SigMF data {info.data} of {info.where} cannot be opened: {exc}") from exc
        try:
            if info.sha512 and _sha512(info.data, info.offset, info.nbytes) != info.sha512:
                raise InputError(f"SigMF data {info.data} does not match the core:sha512 of {info.where} "
                                 "(truncated or corrupt)")
            dtype = np.dtype("<c8") if self.fmt == Format.FC32 else np.dtype("<i2")
            if info.nbytes:
                data = np.memmap(info.data, dtype=dtype, mode="r", offset=info.offset,
                                 shape=(info.nbytes // dtype.itemsize,))
            else:
                data = np.zeros(0, dtype)
        except OSError as exc:
            holder.close()
            raise InputError(f"SigMF data {info.data} of {info.where} cannot be read: {exc}") from exc
        except BaseException:
            holder.close()
            raise
        key = os.fstat(holder.fileno())
        self._key = (key.st_dev, key.st_ino)
        _hold(_REPLAYING, self._key)
        self._holder = holder
        self._release = weakref.finalize(self, _close_holder, holder, self._key)
        self._data = data.reshape(-1, 2) if self.fmt == Format.SC16 else data
        self.total = self._data.shape[0]
        self._end_gap_sent = False
        self.realtime = realtime
        self.resumable = not realtime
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

    def _loss_at(self, index: int) -> int:
        """The samples lost just before sample *index*; moves the running tick to that sample's.

        A capture with ``core:global_index`` sets the tick: after sample 0 a jump ahead of the
        samples before it is the loss (an ``overflow`` annotation there says the same, and
        is not counted again). Elsewhere the annotations say it.
        """
        noted = self._gaps.get(index, 0)
        if index not in self._capture_ticks:
            self._ticks += noted
            return noted
        tick = self._capture_ticks[index]
        jump = tick - self._ticks
        self._ticks = tick
        if index == 0 and self._seq == 0:
            return noted  # a loss before sample 0: the first sample's tick holds it already
        if jump < 0:
            return noted  # the recording's clock went back: a new timeline, not a loss
        if noted and noted != jump:
            log.warning("SigMF recording %s: at sample %d the overflow annotation says %d lost but "
                        "core:global_index jumps %d; the index is taken", self.info.where, index, noted, jump)
        return jump

    def recv_frame(self, timeout_s: float | None = None) -> tuple[FrameHeader, np.ndarray] | None:
        """The next chunk of the recording, or None at its end (after waiting *timeout_s*, as UHD's recv)."""
        if self._index >= self.total:
            if not self._end_gap_sent:
                self._end_gap_sent = True
                lost = self._loss_at(self.total)
                if lost:
                    # an overflow annotated at the very end: report it as a zero-sample GAP|EOB frame
                    flags = Flag.GAP | Flag.EOB | (Flag.SOB if self.total == 0 else Flag(0))
                    header = FrameHeader(Kind.DATA, self.fmt, flags, 0, 0, self._seq, self._ticks, lost,
                                         self.rate_hz, self._freq_at(self.total))
                    self._seq += 1
                    self.stats.frames += 1
                    return header, np.asarray(self._data[self.total:self.total])
            if timeout_s:
                time.sleep(timeout_s)  # nothing will come: UHD's recv waits its whole timeout
            return None
        stop = min(self.total, self._index + self.spp)
        for gap_at in self._gaps:
            if self._index < gap_at < stop:
                stop = gap_at
        for start, _ in self._captures:
            if self._index < start < stop:
                stop = start
        lost = self._loss_at(self._index)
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
        """Unmap the data; the recording may be written again."""
        self._data = np.zeros(0, np.complex64)
        self._release()


def _close_holder(holder, key: tuple[int, int]) -> None:
    _release(_REPLAYING, key)
    holder.close()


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
           progress=None, time_is_unix: bool = False) -> dict:
    """Record *num_samps* from *device*'s RX into a SigMF recording; return a summary.

    Overflows become ``overflow`` annotations and new capture segments (see
    :meth:`SigMFRecorder.annotate_overflow`); the recording stops early after a timeout.
    The first sample's time (``RXMetadata.time_spec``) is written as ``core:global_index``;
    ``core:datetime`` is the wall clock when the first sample is written, or, with
    *time_is_unix* (the radio's clock was set to UNIX time), that ``time_spec``.

    Raises
    ------
    ConfigError
        *path* is the recording *device* replays (``type=file`` with the same path).
    SigMFWriteError
        Writing failed (disk full...); the metadata written then says the recording is
        incomplete (see :class:`SigMFRecorder`).
    """
    from .types import RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode

    streamer = device.get_rx_stream(StreamArgs(cpu_format, "sc16"))
    rec = SigMFRecorder(path, cpu_format, device.get_rx_rate(), device.get_rx_freq())
    shape = (16384,) if cpu_format == "fc32" else (16384, 2)
    buffer = np.zeros(shape, np.complex64 if cpu_format == "fc32" else np.int16)
    md = RXMetadata()
    got = overflows = lost = 0
    try:
        streamer.issue_stream_cmd(StreamCMD(StreamMode.start_cont))  # inside: a failure closes the recorder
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
                if time_is_unix:
                    rec.set_start_time(md.time_spec.get_real_secs())
            rec.set_frequency(device.get_rx_freq())
            rec.write(buffer[:n])
            got += n
            if progress is not None:
                progress(n)
    except BaseException:
        streamer.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
        try:
            rec.close()  # the metadata of what was written (marked incomplete after a failed write)
        except VusrpError as exc:  # the first error is the one to report
            log.warning("record: %s", exc)
        raise
    streamer.issue_stream_cmd(StreamCMD(StreamMode.stop_cont))
    meta = rec.close()
    return {"path": str(meta), "samples": got, "overflows": overflows, "lost_samples": lost}
