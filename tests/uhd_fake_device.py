"""The bridge's test device: a MultiUSRP-shaped fake built on the real ``uhd`` types.

This file is loaded *by the bridge process* (Debian's ``/usr/bin/python3``, NumPy 1.x, the
real uhd) through the documented test hook ``device_module=`` / ``$FOXHUNT_UHD_BRIDGE_DEVICE``;
foxhunt's interpreter never imports it (its name keeps pytest from collecting it, and ``uhd`` is
imported lazily).

It streams a known sequence, sample k = k - 1j*k (fc32) or (k, -k) mod 2**15 (sc16), at the
time ``TimeSpec.from_ticks(k, rate)``, with real ``uhd.types.RXMetadata`` objects (a subclass
whose fields a Python streamer can set: the bindings' fields are read-only from Python).
Its device args (UHD's ``DeviceAddr`` syntax, passed by the bridge as UHD would get them):

``fake_codes=late:broken_chain``  error codes returned (0 samples each) before streaming
``fake_overflow_at=N``            after sample N, an overflow that loses ``fake_lost=L`` samples
``fake_tx_dump=PATH``             TX samples appended to PATH, their metadata to PATH.json
Every method checks that the bridge handed it real uhd types (TypeError otherwise).

Its streamers treat a numpy buffer as UHD 4.3's bindings do (``stream_python.hpp``,
``wrap_recv``/``wrap_send``): a C-contiguous copy is made of any other buffer (what ``recv``
writes there is lost), a 2-D array is (channels, samples) so it holds ``shape[1]`` samples,
a 1-D array ``size`` samples, and the samples are raw bytes (8 per fc32 sample, 4 per sc16)
from the array's start, whatever its dtype. Like UHD, ``recv`` before a stream command
waits out its timeout.
"""

from __future__ import annotations

import json
import time

__all__ = ["MultiUSRP", "RXMetadata", "TXAsyncMetadata"]  # noqa: F822 - the last two are built on first use

_RX_FIELDS = ("has_time_spec", "time_spec", "more_fragments", "start_of_burst", "end_of_burst", "out_of_sequence",
              "error_code")
_ASYNC_FIELDS = ("channel", "has_time_spec", "time_spec", "event_code")


def _uhd():
    import uhd

    return uhd


def _settable(base, fields, defaults):
    """A subclass of the real uhd struct *base* whose *fields* a Python streamer can set."""

    def __init__(self):
        base.__init__(self)
        self._values = defaults()

    namespace = {"__init__": __init__, "__doc__": f"The real {base.__name__} with settable fields."}
    for name in fields:
        namespace[name] = property(lambda self, name=name: self._values[name])
    return type(base.__name__, (base,), namespace)


def _rx_defaults():
    t = _uhd().types
    return {"has_time_spec": False, "time_spec": t.TimeSpec(0.0), "more_fragments": False, "start_of_burst": False,
            "end_of_burst": False, "out_of_sequence": False, "error_code": t.RXMetadataErrorCode.none}


def _async_defaults():
    t = _uhd().types
    return {"channel": 0, "has_time_spec": False, "time_spec": t.TimeSpec(0.0),
            "event_code": t.TXMetadataEventCode.burst_ack}


def __getattr__(name):  # the metadata classes are built on first use, when uhd is importable
    if name == "RXMetadata":
        cls = _settable(_uhd().types.RXMetadata, _RX_FIELDS, _rx_defaults)
    elif name == "TXAsyncMetadata":
        cls = _settable(_uhd().types.TXAsyncMetadata, _ASYNC_FIELDS, _async_defaults)
    else:
        raise AttributeError(name)
    globals()[name] = cls
    return cls


_SAMPLE_BYTES = {"fc32": 8, "sc16": 4}


def _uhd_view(buffer):
    """(the array UHD's bindings work on, how many samples it holds) for a numpy *buffer*."""
    import numpy as np

    _check(buffer, np.ndarray, "the buffer")
    array = np.require(buffer, requirements=["C", "A"])  # PyArray_FROM_OF(.., NPY_ARRAY_CARRAY)
    return array, int(array.shape[1]) if array.ndim > 1 else int(array.size)


def _check(value, cls, what):
    if not isinstance(value, cls):
        raise TypeError(f"fake MultiUSRP: {what} must be a real {cls.__name__}, got {type(value).__name__}")


class _RxStreamer:
    def __init__(self, device, cpu_format):
        self.device, self.cpu_format = device, cpu_format
        self.streaming = False
        self.next_k = 0
        self.overflowed = False
        self.codes = [getattr(_uhd().types.RXMetadataErrorCode, c) for c in device.opts.get("fake_codes", "").split(":")
                      if c]

    def get_max_num_samps(self):
        return 2040

    def get_num_channels(self):
        return 1

    def issue_stream_cmd(self, cmd):
        _check(cmd, _uhd().types.StreamCMD, "the stream command")
        self.streaming = True  # the bindings do not expose stream_mode for reading

    def recv(self, buffer, md, timeout=0.1):
        import numpy as np

        t = _uhd().types
        _check(md, t.RXMetadata, "the metadata")
        buffer, nsamps = _uhd_view(buffer)
        values = md._values
        if not self.streaming:
            time.sleep(float(timeout))  # UHD waits out the timeout for samples that never come
            values["error_code"] = t.RXMetadataErrorCode.timeout
            return 0
        if self.codes:
            values["error_code"] = self.codes.pop(0)
            return 0
        overflow_at = int(self.device.opts.get("fake_overflow_at", -1))
        if not self.overflowed and 0 <= overflow_at <= self.next_k:
            self.overflowed = True
            self.next_k += int(self.device.opts.get("fake_lost", 0))
            values["error_code"] = t.RXMetadataErrorCode.overflow
            return 0
        n = nsamps
        if not self.overflowed and overflow_at >= 0:
            n = min(n, overflow_at - self.next_k)
        k = np.arange(self.next_k, self.next_k + n)
        if self.cpu_format == "fc32":
            samples = (k - 1j * k).astype(np.complex64)
        else:
            samples = np.stack([k % 32768, -(k % 32768)], axis=1).astype(np.int16)
        raw = samples.view(np.uint8).reshape(-1)
        if raw.size > buffer.nbytes:  # UHD would write past the array's end
            raise RuntimeError(f"fake MultiUSRP: {n} {self.cpu_format} samples overrun a {buffer.dtype} "
                               f"{buffer.shape} buffer")
        buffer.reshape(-1).view(np.uint8)[:raw.size] = raw
        values["has_time_spec"] = True
        values["time_spec"] = t.TimeSpec.from_ticks(self.next_k, self.device.rx_rate)
        values["start_of_burst"] = self.next_k == 0
        self.next_k += n
        return n


class _TxStreamer:
    def __init__(self, device, cpu_format):
        self.device, self.cpu_format = device, cpu_format
        self.events = []

    def get_max_num_samps(self):
        return 2040

    def get_num_channels(self):
        return 1

    def send(self, buffer, md, timeout=0.1):
        t = _uhd().types
        _check(md, t.TXMetadata, "the TX metadata")
        buffer, n = _uhd_view(buffer)
        size = n * _SAMPLE_BYTES[self.cpu_format]
        if size > buffer.nbytes:  # UHD would read past the array's end
            raise RuntimeError(f"fake MultiUSRP: {n} {self.cpu_format} samples overrun a {buffer.dtype} "
                               f"{buffer.shape} buffer")
        path = self.device.opts.get("fake_tx_dump")
        if path:
            with open(path, "ab") as handle:
                handle.write(buffer.tobytes()[:size])
            with open(path + ".json", "a") as handle:
                handle.write(json.dumps({"n": n, "sob": md.start_of_burst, "eob": md.end_of_burst,
                                         "has_time_spec": md.has_time_spec,
                                         "time": md.time_spec.get_real_secs()}) + "\n")
        if md.end_of_burst:
            self.events.append(md.time_spec)
        return n

    def recv_async_msg(self, async_md, timeout=0.1):
        t = _uhd().types
        _check(async_md, t.TXAsyncMetadata, "the async metadata")
        if not self.events:
            return False
        async_md._values.update(has_time_spec=True, time_spec=self.events.pop(0),
                                event_code=t.TXMetadataEventCode.burst_ack)
        return True


class MultiUSRP:
    """A radio with UHD's MultiUSRP methods that the bridge tests use."""

    def __init__(self, args=""):
        t = _uhd().types
        self.opts = t.DeviceAddr(args).to_dict()
        self.rx_rate = self.tx_rate = 1e6
        self.rx_freq = self.tx_freq = 0.0
        self.rx_gain = self.tx_gain = 0.0
        self.rx_antenna, self.tx_antenna = "RX2", "TX/RX"
        self.time = t.TimeSpec(0.0)

    def get_pp_string(self):
        return "fake B205mini for the uhd bridge tests"

    def get_mboard_name(self, mboard=0):
        return "B205mini (fake)"

    def set_rx_rate(self, rate, chan=0):
        self.rx_rate = float(rate)

    def get_rx_rate(self, chan=0):
        return self.rx_rate

    def set_tx_rate(self, rate, chan=0):
        self.tx_rate = float(rate)

    def get_tx_rate(self, chan=0):
        return self.tx_rate

    def _tune(self, request):
        t = _uhd().types
        _check(request, t.TuneRequest, "the tune request")
        result = t.TuneResult()
        target = request.rf_freq if request.rf_freq_policy == t.TuneRequestPolicy.manual else request.target_freq
        result.target_rf_freq = target
        result.clipped_rf_freq = result.actual_rf_freq = min(max(target, 70e6), 6e9)
        result.target_dsp_freq = result.actual_dsp_freq = result.actual_rf_freq - request.target_freq
        return result

    def set_rx_freq(self, request, chan=0):
        result = self._tune(request)
        self.rx_freq = request.target_freq
        return result

    def set_tx_freq(self, request, chan=0):
        result = self._tune(request)
        self.tx_freq = request.target_freq
        return result

    def get_rx_freq(self, chan=0):
        return self.rx_freq

    def get_tx_freq(self, chan=0):
        return self.tx_freq

    def set_rx_gain(self, gain, chan=0):
        self.rx_gain = float(gain)

    def get_rx_gain(self, chan=0):
        return self.rx_gain

    def set_tx_gain(self, gain, chan=0):
        self.tx_gain = float(gain)

    def get_tx_gain(self, chan=0):
        return self.tx_gain

    def get_rx_gain_range(self, chan=0):
        return _uhd().types.MetaRange(0.0, 76.0, 1.0)

    def set_rx_antenna(self, antenna, chan=0):
        if antenna not in self.get_rx_antennas(chan):
            raise RuntimeError(f"fake MultiUSRP: no RX antenna {antenna!r}")
        self.rx_antenna = antenna

    def get_rx_antenna(self, chan=0):
        return self.rx_antenna

    def get_rx_antennas(self, chan=0):
        return ["TX/RX", "RX2"]

    def get_mboard_sensor(self, name, mboard=0):
        return _uhd().types.SensorValue("Ref", True, "locked", "unlocked")

    def set_time_now(self, time_spec, mboard=0):
        _check(time_spec, _uhd().types.TimeSpec, "the time")
        self.time = time_spec

    def get_time_now(self, mboard=0):
        return self.time

    def issue_stream_cmd(self, cmd, chan=0):
        _check(cmd, _uhd().types.StreamCMD, "the stream command")

    def get_rx_stream(self, stream_args):
        _check(stream_args, _uhd().usrp.StreamArgs, "the stream args")
        return _RxStreamer(self, stream_args.cpu_format)

    def get_tx_stream(self, stream_args):
        _check(stream_args, _uhd().usrp.StreamArgs, "the stream args")
        return _TxStreamer(self, stream_args.cpu_format)

    def set_user_register(self, seconds, value=0, mboard=0):
        """Stands for a call that never returns (the bridge-timeout and kill tests)."""
        time.sleep(float(seconds))
