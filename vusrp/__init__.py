"""vusrp: virtual USRPs over ZeroMQ with UHD's Python API, a real-UHD adapter and SigMF.

``vusrp.open("type=zmq,addr=tcp://127.0.0.1:5555")`` returns a device with the methods of
``uhd.usrp.MultiUSRP`` (rates, tuning, gains, time, ``get_rx_stream``/``get_tx_stream``);
its streamers have UHD's ``recv``/``send``/``issue_stream_cmd``/``recv_async_msg``.
Device types: ``zmq`` (native wire format, see ``docs/wire.md``), ``gr`` (GNU Radio's
gr-zeromq raw fc32), ``file`` (SigMF), ``b200`` (the real UHD library).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .args import DeviceArgs, parse_args
from .device import VirtualUSRP
from .endpoint import EndpointOptions, StreamReceiver, StreamSender
from .errors import (ConfigError, DeviceNotFound, FrameError, InputError, SecurityError, StreamTimeout,
                     UHDCompatError, VusrpError)
from .types import (RXMetadata, RXMetadataErrorCode, StreamArgs, StreamCMD, StreamMode, TimeSpec, TuneRequest,
                    TuneRequestPolicy, TuneResult, TXAsyncMetadata, TXMetadata, TXMetadataEventCode)
from .wire import FrameHeader, decode_frame, encode_frame

__all__ = [
    "open",
    "parse_args",
    "DeviceArgs",
    "VirtualUSRP",
    "StreamSender",
    "StreamReceiver",
    "EndpointOptions",
    "FrameHeader",
    "encode_frame",
    "decode_frame",
    "TimeSpec",
    "TuneRequest",
    "TuneRequestPolicy",
    "TuneResult",
    "StreamArgs",
    "StreamCMD",
    "StreamMode",
    "RXMetadata",
    "RXMetadataErrorCode",
    "TXMetadata",
    "TXAsyncMetadata",
    "TXMetadataEventCode",
    "VusrpError",
    "ConfigError",
    "InputError",
    "FrameError",
    "DeviceNotFound",
    "SecurityError",
    "StreamTimeout",
    "UHDCompatError",
]


def open(args: str | Mapping[str, str], rng: np.random.Generator | None = None):  # noqa: A001 - UHD-style name
    """Open a device from UHD-style device args (``"type=zmq,addr=tcp://127.0.0.1:5555"``).

    Parameters
    ----------
    args : str or mapping
        Device arguments; see ``vusrp.device`` for the keys.
    rng : numpy.random.Generator, optional
        Drives the virtual RX noise (default: seeded from ``seed=``, 0).

    Raises
    ------
    ConfigError
        Malformed or out-of-range arguments.
    DeviceNotFound
        ``type=b200`` without a matching USRP (or without the uhd module).
    """
    parsed = parse_args(args)
    kind = parsed.str("type", "zmq", ("zmq", "gr", "file", "b200"))
    if kind == "b200":
        from .b200 import B200USRP

        return B200USRP(parsed)
    return VirtualUSRP(parsed, rng=rng)
