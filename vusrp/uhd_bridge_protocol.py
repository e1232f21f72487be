"""The message format between vusrp and its UHD bridge process (stdlib only: JSON and raw samples).

The bridge (``uhd_bridge_server.py``) runs under another interpreter (Debian's
``/usr/bin/python3``), which loads this file by path, so it imports nothing but the
standard library and has no relative imports.

Every message is a ZeroMQ multipart message: part 0 is a UTF-8 JSON object (at most
``MAX_CONTROL_BYTES``), an optional part 1 holds raw samples (at most ``MAX_PAYLOAD_BYTES``):
``cf32_le`` for ``fc32`` streamers, ``ci16_le`` pairs for ``sc16``. Requests carry
``{"id": n, "op": name, ...}``; replies ``{"id": n, "ok": true, "result": ...}`` or
``{"id": n, "ok": false, "error": exception class name, "message": text}``.

UHD values inside JSON are tagged objects ``{"$": type name, ...}`` (see ``TAG``):
``TimeSpec`` ``{"$", "full", "frac"}``; ``TuneRequest`` ``{"$", "target_freq", "rf_freq",
"dsp_freq", "rf_freq_policy", "dsp_freq_policy", "args"}`` (policies by name);
``TuneResult`` with UHD's five frequencies; ``StreamCMD`` ``{"$", "stream_mode" (name),
"num_samps", "stream_now", "time_spec"}``; ``MetaRange`` ``{"$", "ranges": [[start, stop,
step], ...]}``; ``SensorValue`` ``{"$", "name", "value", "unit", "type"}``; ``DeviceAddr``
``{"$", "items": {...}}``. Metadata (``rx_metadata``, ``tx_metadata``, ``async_metadata``)
are plain objects with UHD's field names; error and event codes travel as integers.
"""

from __future__ import annotations

import json
from typing import Any

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_CONTROL_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MAX_SAMPLES_PER_CALL",
    "SAMPLE_BYTES",
    "TAG",
    "EXIT_MISSING_MODULE",
    "encode_message",
    "decode_message",
]

PROTOCOL_VERSION = 1
MAX_CONTROL_BYTES = 1 << 16
MAX_PAYLOAD_BYTES = 1 << 25
SAMPLE_BYTES = {"fc32": 8, "sc16": 4}
MAX_SAMPLES_PER_CALL = MAX_PAYLOAD_BYTES // max(SAMPLE_BYTES.values())
TAG = "$"
EXIT_MISSING_MODULE = 4  # the bridge's exit status when its interpreter cannot import uhd, numpy or zmq


def encode_message(message: dict[str, Any], payload: Any = None) -> list[Any]:
    """*message* as JSON, plus *payload* (bytes-like) as a second part if given.

    Raises
    ------
    ValueError
        If the JSON or the payload is over its limit, or the message is not JSON-able.
    """
    try:
        head = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"uhd bridge: message {message.get('op', message.get('id'))!r} is not JSON-able: {exc}") from exc
    if len(head) > MAX_CONTROL_BYTES:
        raise ValueError(f"uhd bridge: control message of {len(head)} bytes is over {MAX_CONTROL_BYTES}")
    if payload is None:
        return [head]
    size = memoryview(payload).nbytes
    if size > MAX_PAYLOAD_BYTES:
        raise ValueError(f"uhd bridge: sample payload of {size} bytes is over {MAX_PAYLOAD_BYTES}")
    return [head, payload]


def decode_message(parts: list[Any]) -> tuple[dict[str, Any], Any]:
    """(message, payload or None) from received parts, checking sizes and shape.

    Raises
    ------
    ValueError
        Naming what is wrong: the part count, a size over its limit, bad JSON (also JSON
        nested too deeply to parse), a non-object.
    """
    if not 1 <= len(parts) <= 2:
        raise ValueError(f"uhd bridge: a message has 1 or 2 parts, got {len(parts)}")
    head = bytes(parts[0])
    if len(head) > MAX_CONTROL_BYTES:
        raise ValueError(f"uhd bridge: control part of {len(head)} bytes is over {MAX_CONTROL_BYTES}")
    try:
        message = json.loads(head.decode())
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"uhd bridge: control part is not JSON: {exc}") from exc
    except RecursionError:  # nesting under the size limit can still exhaust the parser's stack
        raise ValueError("uhd bridge: control part is JSON nested too deeply to parse") from None
    if not isinstance(message, dict):
        raise ValueError(f"uhd bridge: control part must be a JSON object, got {type(message).__name__}")
    payload = parts[1] if len(parts) == 2 else None
    if payload is not None and memoryview(payload).nbytes > MAX_PAYLOAD_BYTES:
        raise ValueError(f"uhd bridge: sample part over {MAX_PAYLOAD_BYTES} bytes")
    return message, payload
