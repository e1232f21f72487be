"""Review 10 (sounder SigMF reader): ``core:sha512`` is checked, and gaps (overflow annotations,
``core:global_index`` jumps) keep the sample indices after them and are reported."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sigmf import SigMFFile, sigmffile

from sounder import SounderConfig, Transmitter
from sounder.cli import rx_main
from sounder.errors import InputError
from sounder.fileio import open_iq
from vusrp.sigmf_io import SigMFRecorder

__all__: list[str] = []

P = SounderConfig().period_samples
RATE = SounderConfig().sample_rate_hz


def _vusrp_recording(base: Path, x: np.ndarray, gaps=(), start_ticks: int | None = 0) -> Path:
    """A vusrp recording of *x* with overflows ``(at_sample, lost)``: annotations and captures."""
    with SigMFRecorder(base, "fc32", RATE, 3.4e9) as rec:
        if start_ticks is not None:
            rec.set_start_ticks(start_ticks)
        position = 0
        for at, lost in gaps:
            rec.write(x[position:at])
            rec.annotate_overflow(lost)
            position = at
        rec.write(x[position:])
    return base.with_name(base.name + ".sigmf-meta")


def test_a_truncated_pair_fails_its_checksum(tmp_path):
    meta = _vusrp_recording(tmp_path / "cut", np.ones(1000, np.complex64))
    data = tmp_path / "cut.sigmf-data"
    data.write_bytes(data.read_bytes()[: 8 * 500])  # half, at a sample boundary
    with pytest.raises(InputError, match=r"cut\.sigmf-meta.*core:sha512"):
        open_iq(meta)
    assert rx_main(["--in", str(meta)]) == 2


def test_a_corrupt_archive_member_fails_its_checksum(tmp_path):
    x = (np.arange(1000) / 1000).astype(np.complex64)
    meta = _vusrp_recording(tmp_path / "pair", x)
    archive = Path(sigmffile.fromfile(str(meta)).archive(str(tmp_path / "a.sigmf")))
    assert np.array_equal(open_iq(archive).read(), x)  # intact: opens
    raw = bytearray(archive.read_bytes())
    raw[raw.index(x[700:702].tobytes())] ^= 0x01
    archive.write_bytes(bytes(raw))
    with pytest.raises(InputError, match="core:sha512"):
        open_iq(archive)


def test_an_overflow_is_a_gap_read_as_zeros_and_counted_once(tmp_path):
    x = (np.arange(3000) % 100 / 100 + 0.5).astype(np.complex64)
    iq = open_iq(_vusrp_recording(tmp_path / "g", x, gaps=[(1000, 250), (2000, 5)]))
    assert iq.gaps == [(1000, 250), (2000, 5)] and iq.lost_samples == 255
    y = np.concatenate(list(iq.timeline(700)))
    expected = np.concatenate([x[:1000], np.zeros(250, np.complex64), x[1000:2000], np.zeros(5, np.complex64),
                               x[2000:]])
    np.testing.assert_array_equal(y, expected)
    assert any("255 samples" in note for note in iq.notes)
    assert iq.lost_in(900, 200) == 100 and iq.lost_in(0, 900) == 0


def test_without_a_start_tick_the_annotations_alone_give_the_gaps_and_two_at_one_sample_add_up(tmp_path):
    with SigMFRecorder(tmp_path / "two", "fc32", RATE, 3.4e9) as rec:
        rec.write(np.ones(100, np.complex64))
        rec.annotate_overflow(30)
        rec.annotate_overflow(12)
        rec.write(np.ones(100, np.complex64))
    assert open_iq(tmp_path / "two.sigmf-meta").gaps == [(100, 42)]


def test_a_global_index_jump_without_annotation_is_a_gap(tmp_path):
    raw = tmp_path / "spec.sigmf-data"
    np.ones(1000, np.complex64).tofile(raw)
    handle = SigMFFile(data_file=str(raw), global_info={"core:datatype": "cf32_le", "core:sample_rate": RATE,
                                                       "core:version": "1.0.0"})
    handle.add_capture(0, metadata={"core:global_index": 10_000})
    handle.add_capture(500, metadata={"core:global_index": 10_900})
    handle.tofile(str(tmp_path / "spec.sigmf-meta"), overwrite=True)
    assert open_iq(tmp_path / "spec.sigmf-meta").gaps == [(500, 400)]


def test_rx_keeps_the_sample_indices_after_a_gap_and_reports_it(tmp_path, capsys):
    x = Transmitter(SounderConfig()).generate(6 * P)
    meta = _vusrp_recording(tmp_path / "pn", np.concatenate([x[: 2 * P + 100], x[3 * P + 100:]]),
                            gaps=[(2 * P + 100, P)])  # one period lost inside period 2
    assert rx_main(["--in", str(meta), "--mode", "aerpaw", "--json"]) == 0
    out = capsys.readouterr()
    records = [json.loads(line) for line in out.out.splitlines()]
    assert [r["period"] for r in records] == list(range(6))
    assert [r["sample_index"] for r in records] == [k * P for k in range(6)]
    assert [r["lost_samples"] for r in records] == [0, 0, P - 100, 100, 0, 0]
    assert records[5]["locked"] and f"{P} samples" in out.err and "lost" in out.err
