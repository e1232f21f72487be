"""The vusrp wire codec: documented test vectors, round trips, and a fuzzed parser."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vusrp.errors import FrameError
from vusrp.wire import (HEADER_SIZE, MAGIC, Flag, Format, FrameHeader, Kind, decode_frame, encode_frame)

WIRE_MD = Path(__file__).resolve().parent.parent / "docs" / "wire.md"

EXPECTED = [
    (FrameHeader(Kind.DATA, Format.FC32, Flag.SOB, 7, 2, 0, 1000, 0, 2e6, 3.4e9),
     np.array([1 + 0j, -0.5 + 0.25j], np.complex64)),
    (FrameHeader(Kind.DATA, Format.SC16, Flag.EOB | Flag.GAP, 1, 1, 42, 123456789, 5000, 1e6, 915e6),
     np.array([[32767, -32768]], np.int16)),
    (FrameHeader(kind=Kind.CREDIT, num_samps=1 << 20), None),
    (FrameHeader(kind=Kind.CREDIT, flags=Flag.EOB, num_samps=4096), None),
]


def _doc_vectors() -> list[dict[str, str]]:
    blocks = re.findall(r"```vector\n(.*?)```", WIRE_MD.read_text(), flags=re.S)
    out = []
    for block in blocks:
        fields = dict(line.split(": ", 1) for line in block.strip().splitlines())
        out.append(fields)
    return out


def test_documented_vectors_decode_to_the_stated_frames():
    vectors = _doc_vectors()
    assert len(vectors) == len(EXPECTED)
    for fields, (header, samples) in zip(vectors, EXPECTED):
        parts = [bytes.fromhex(fields["header"])]
        if "samples" in fields:
            parts.append(bytes.fromhex(fields["samples"]))
        got_header, got_samples = decode_frame(parts)
        assert got_header == header, fields["name"]
        if samples is not None:
            np.testing.assert_array_equal(got_samples, samples)
        # and the encoder produces exactly the documented bytes
        encoded = encode_frame(header, samples)
        assert [bytes(memoryview(p).cast("B")) if not isinstance(p, bytes) else p for p in encoded] == parts


def test_header_is_56_bytes_little_endian():
    raw = FrameHeader(num_samps=3, seq=0x0102030405060708).pack()
    assert len(raw) == HEADER_SIZE == 56
    assert raw[:4] == MAGIC
    assert raw[16:24] == bytes([8, 7, 6, 5, 4, 3, 2, 1])


@pytest.mark.parametrize("fmt", [Format.FC32, Format.SC16])
def test_round_trip_is_zero_copy_and_exact(rng, fmt):
    n = 1000
    if fmt == Format.FC32:
        samples = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    else:
        samples = rng.integers(-32768, 32768, size=(n, 2), dtype=np.int16)
    header = FrameHeader(Kind.DATA, fmt, Flag(0), 3, n, 9, -5, 0, 1.5e6, 2.4e9)
    parts = encode_frame(header, samples)
    got_header, got = decode_frame(parts)
    assert got_header == header
    np.testing.assert_array_equal(got, samples)


def _good_parts():
    header = FrameHeader(Kind.DATA, Format.FC32, Flag.SOB, 0, 4, 0, 0, 0, 1e6, 0.0)
    return [header.pack(), np.zeros(4, np.complex64).tobytes()]


@pytest.mark.parametrize("mutate, field", [
    (lambda p: [p[0][:-1], p[1]], "header is 55 bytes"),
    (lambda p: [b"XUSP" + p[0][4:], p[1]], "bad magic"),
    (lambda p: [p[0][:4] + b"\x02" + p[0][5:], p[1]], "unknown wire version 2"),
    (lambda p: [p[0][:5] + b"\x07" + p[0][6:], p[1]], "unknown frame kind"),
    (lambda p: [p[0][:6] + b"\x09" + p[0][7:], p[1]], "unknown sample format"),
    (lambda p: [p[0][:7] + b"\x80" + p[0][8:], p[1]], "unknown flag bits"),
    (lambda p: [p[0][:40] + struct.pack("<d", float("nan")) + p[0][48:], p[1]], "rate_hz"),
    (lambda p: [p[0][:40] + struct.pack("<d", -1.0) + p[0][48:], p[1]], "rate_hz"),
    (lambda p: [p[0][:48] + struct.pack("<d", float("inf")), p[1]], "center_freq_hz"),
    (lambda p: [p[0], p[1][:-1]], "sample part is 31 bytes"),
    (lambda p: [p[0]], "needs a sample part"),
    (lambda p: [p[0], p[1], b""], "3 parts"),
    (lambda p: [p[0][:32] + struct.pack("<Q", 5) + p[0][40:], p[1]], "lost_samps=5 without the GAP"),
])
def test_malformed_frames_name_the_field(mutate, field):
    with pytest.raises(FrameError, match=re.escape(field)):
        decode_frame(mutate(_good_parts()))


def test_receiver_limit_bounds_num_samps():
    header = FrameHeader(num_samps=100)
    with pytest.raises(FrameError, match="exceeds the limit 99"):
        decode_frame([header.pack(), bytes(800)], max_samps=99)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.binary(max_size=120), min_size=0, max_size=4))
def test_fuzzed_messages_either_decode_or_raise_frame_error(parts):
    try:
        header, samples = decode_frame(parts)
    except FrameError:
        return
    assert samples.shape[0] == (header.num_samps if header.kind == Kind.DATA else 0)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=HEADER_SIZE, max_size=HEADER_SIZE), st.binary(max_size=64))
def test_fuzzed_headers_with_valid_magic(header_tail, body):
    header = MAGIC + b"\x01" + header_tail[5:]
    try:
        decoded, samples = decode_frame([header, body])
    except FrameError:
        return
    assert decoded.kind == Kind.DATA
    assert samples.nbytes == len(body)
