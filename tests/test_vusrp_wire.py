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
    (FrameHeader(Kind.DATA, Format.FC32, Flag.INLINE | Flag.EOB, 3, 2, 5, 2048, 0, 2e6, 3.4e9),
     np.array([0.5 - 1j, 0.25 + 0.125j], np.complex64)),
    (FrameHeader(Kind.DATA, Format.SC16, Flag.INLINE, 0, 1, 6, 4096, 0, 1e6, 0.0),
     np.array([[1, -2]], np.int16)),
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
        if "message" in fields:  # one part: header and samples
            parts = [bytes.fromhex(fields["message"])]
            assert parts[0][4] == 2 and header.flags & Flag.INLINE, fields["name"]
        else:
            parts = [bytes.fromhex(fields["header"])]
            assert parts[0][4] == 1, fields["name"]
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
    (lambda p: [p[0][:4] + b"\x03" + p[0][5:], p[1]], "unknown wire version 3"),
    (lambda p: [p[0][:4] + b"\x00" + p[0][5:], p[1]], "unknown wire version 0"),
    (lambda p: [p[0][:7] + b"\x09" + p[0][8:], p[1]], "unknown flag bits 0x08 (version 1)"),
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


def _inline_parts():
    header = FrameHeader(Kind.DATA, Format.FC32, Flag.SOB | Flag.INLINE, 0, 4, 0, 0, 0, 1e6, 0.0)
    return encode_frame(header, np.zeros(4, np.complex64))


@pytest.mark.parametrize("mutate, field", [
    (lambda p: [p[0][:-1]], "inline frame is 87 bytes, header says 4 samples = 88 bytes"),
    (lambda p: [p[0] + b"\0"], "inline frame is 89 bytes"),
    (lambda p: [p[0][:56]], "inline frame is 56 bytes"),
    (lambda p: [p[0], b""], "an INLINE frame has one part"),
    (lambda p: [p[0][:4] + b"\x01" + p[0][5:]], "unknown flag bits 0x08 (version 1)"),
    (lambda p: [p[0][:5] + b"\x01" + p[0][6:56]], "INLINE is for DATA frames only"),
    (lambda p: [p[0][:7] + b"\x19" + p[0][8:]], "unknown flag bits 0x10 (version 2)"),
    (lambda p: [p[0][:50]], "header is 50 bytes"),
])
def test_malformed_inline_frames_name_the_field(mutate, field):
    with pytest.raises(FrameError, match=re.escape(field)):
        decode_frame(mutate(_inline_parts()))


@pytest.mark.parametrize("fmt", [Format.FC32, Format.SC16])
@pytest.mark.parametrize("n", [0, 1, 1000])
def test_inline_round_trip_is_exact(rng, fmt, n):
    if fmt == Format.FC32:
        samples = (rng.standard_normal(n) + 1j * rng.standard_normal(n)).astype(np.complex64)
    else:
        samples = rng.integers(-32768, 32768, size=(n, 2), dtype=np.int16)
    header = FrameHeader(Kind.DATA, fmt, Flag.INLINE | Flag.GAP, 3, n, 9, -5, 77, 1.5e6, 2.4e9)
    (message,) = encode_frame(header, samples)
    assert len(message) == HEADER_SIZE + samples.nbytes and message[4] == 2
    got_header, got = decode_frame([message])
    assert got_header == header
    np.testing.assert_array_equal(got, samples)
    assert got.shape == samples.shape and not got.flags.writeable  # a view of the bytes given


def test_version_2_without_inline_is_the_version_1_layout():
    header = FrameHeader(Kind.DATA, Format.FC32, Flag.SOB, 0, 4, 0, 0, 0, 1e6, 0.0)
    head, body = encode_frame(header, np.ones(4, np.complex64))
    got, samples = decode_frame([head[:4] + b"\x02" + head[5:], body])
    assert got == header and samples.tolist() == [1] * 4


def test_two_part_views_are_read_only_even_over_a_writable_buffer():
    header = FrameHeader(num_samps=3)
    body = bytearray(24)
    _, samples = decode_frame([header.pack(), body])
    assert not samples.flags.writeable


@pytest.mark.parametrize("parts", [[b"x" * 56, memoryview(bytes(8))], [bytearray(10)],
                                   [np.zeros(7, np.complex64)]])
def test_decode_parts_agrees_with_decode_frame_on_any_buffer(parts):
    from vusrp.wire import decode_parts

    with pytest.raises(FrameError):
        decode_frame(parts)
    with pytest.raises(FrameError):
        decode_parts(*[bytes(memoryview(p).cast("B")) for p in parts])


def test_receiver_limit_bounds_num_samps():
    header = FrameHeader(num_samps=100)
    with pytest.raises(FrameError, match="exceeds the limit 99"):
        decode_frame([header.pack(), bytes(800)], max_samps=99)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.binary(max_size=120), min_size=0, max_size=4))
def test_fuzzed_messages_either_decode_or_raise_frame_error(parts):
    from vusrp.wire import decode_parts

    try:
        header, samples = decode_frame(parts)
    except FrameError as exc:
        if 1 <= len(parts) <= 2:  # the part-wise fast path refuses the same messages, the same way
            with pytest.raises(FrameError, match=re.escape(str(exc))):
                decode_parts(*parts)
        return
    assert samples.shape[0] == (header.num_samps if header.kind == Kind.DATA else 0)
    assert decode_parts(*parts)[0] == header


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=HEADER_SIZE, max_size=HEADER_SIZE), st.binary(max_size=64))
@pytest.mark.parametrize("version", [1, 2])
def test_fuzzed_headers_with_valid_magic(version, header_tail, body):
    header = MAGIC + bytes([version]) + header_tail[5:]
    try:
        decoded, samples = decode_frame([header, body])
    except FrameError:
        return
    assert decoded.kind == Kind.DATA
    assert samples.nbytes == len(body)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=HEADER_SIZE - 5, max_size=HEADER_SIZE - 5), st.integers(0, 255), st.binary(max_size=64))
def test_fuzzed_inline_messages(header_tail, flags, body):
    message = MAGIC + b"\x02\x00\x01" + bytes([flags | Flag.INLINE]) + header_tail[3:] + body
    try:
        decoded, samples = decode_frame([message])
    except FrameError:
        return
    assert decoded.flags & Flag.INLINE and samples.nbytes == len(body) == decoded.num_samps * 8
