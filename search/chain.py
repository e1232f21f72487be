"""The signal chain behind a mission: from the vehicle's poses to sounder measurements, per period.

Two fidelities, one interface: :meth:`process` takes consecutive sounder periods, each as
``(period, pose_start, pose_end)`` (the vehicle at the period's start and end), and returns the
measurements completed in them, each tagged with its period:

* :class:`MeasurementChain` (``--fidelity measurement``): the channel's measurement-level model,
  ``channel.Link.measure_many`` over the batch (one measurement per period, at ``pose_end``;
  batching is what makes a 10-minute mission take about a second);
* :class:`IqChain` (``--fidelity iq``): the real chain on every sample: ``sounder.Transmitter``
  on the rover's radio (vusrp's ``TxFrontEnd``) -> ``channel.Link.apply_iq``
  -> the UAV radio's front end (vusrp's in-process ``RxFrontEnd``: clipping and the 12-bit ADC)
  -> ``sounder.Receiver`` -> measurements. ``front_end="adc"`` (default) is that chain,
  ``"float"`` keeps both radios but skips the sample quantisation, ``"none"`` bypasses vusrp. Time is split by stage
  in :attr:`IqChain.timing_s`.

Both are deterministic given the link's generator.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from channel.geometry import Pose
from sounder import SounderConfig

from .errors import ConfigError

__all__ = ["ChainMeasurement", "MeasurementChain", "IqChain", "make_chain", "FIDELITIES", "FRONT_ENDS"]

FIDELITIES = ("iq", "measurement")
_POSE_FIELDS = ("t_s", "east_m", "north_m", "up_m", "roll_deg", "pitch_deg", "yaw_deg", "ve_mps", "vn_mps", "vu_mps")


@dataclass(frozen=True, slots=True)
class ChainMeasurement:
    """One measurement out of a chain: the sounder period it belongs to and its values."""

    period: int
    power_db: float
    quality_db: float
    snr_db: float
    locked: bool


class MeasurementChain:
    """``channel.Link.measure`` once per period at the pose at the period's end."""

    fidelity = "measurement"

    def __init__(self, link, sounder: SounderConfig = SounderConfig()) -> None:
        self.link = link
        self.sounder = sounder
        self.timing_s: dict[str, float] = {"channel": 0.0}

    def process(self, periods: list[tuple[int, Pose, Pose]]) -> list[ChainMeasurement]:
        if not periods:
            return []
        t0 = time.perf_counter()
        ends = [p[2] for p in periods]
        arrays = {name: np.fromiter((getattr(q, name) for q in ends), dtype=np.float64, count=len(ends))
                  for name in _POSE_FIELDS}
        m = self.link.measure_many(arrays)
        self.timing_s["channel"] += time.perf_counter() - t0
        snr = m.get("snr_db")
        return [ChainMeasurement(periods[i][0], float(m["power_db"][i]), float(m["quality_db"][i]),
                                 math.nan if snr is None else float(snr[i]), bool(m["locked"][i]))
                for i in range(len(periods))]


FRONT_ENDS = ("none", "float", "adc")


class _VusrpRx:
    """vusrp's in-process RX front end (``vusrp.frontend.RxFrontEnd``) at the reference gain.

    ``"float"``: tuning (the link already applies the carrier offset, so none here), unity gain
    and full-scale clipping at +-1; ``"adc"`` (the default) adds the 12-bit ADC (AD9364) and the
    sc16 -> fc32 host conversion, as a B205mini delivers samples. The channel's own receiver noise
    is the noise floor, so the front end adds none. This relies on the channel's IQ being in
    full-scale units at the reference gain (its noise well above one ADC step, its peaks below 1).
    """

    def __init__(self, sounder: SounderConfig, quantise: bool) -> None:
        from vusrp.frontend import RxFrontEnd, fc32_from_sc16

        self._fe = RxFrontEnd(np.random.default_rng(0), rate_hz=sounder.sample_rate_hz, noise_dbfs=None)
        self._to_fc32 = fc32_from_sc16
        self._quantise = quantise
        self._tick = 0

    def process(self, iq: np.ndarray) -> np.ndarray:
        tick = self._tick
        self._tick += iq.shape[0]
        if self._quantise:
            # at the reference gain, with no tuning offset and no added noise, process() is only
            # the full-scale clip, which the ADC conversion applies too: skip the extra pass
            return self._to_fc32(self._fe.to_cpu(iq, "sc16"))
        return self._fe.process(iq, tick, 0.0)


class _VusrpTx:
    """The rover radio's transmit side through vusrp's ``TxFrontEnd`` (unity gain, full-scale clip).

    The host's samples go as complex64 (a 16-bit sc16 round trip would add quantisation near
    -98 dBFS, far below the channel's noise, at 40x the cost).
    """

    def __init__(self, transmitter) -> None:
        from vusrp.frontend import TxFrontEnd

        self._tx = transmitter
        self._fe = TxFrontEnd()

    def generate(self, n: int) -> np.ndarray:
        return self._fe.process(self._tx.generate(n), "fc32")


class IqChain:
    """The sample-level chain: TX -> channel -> (front end) -> RX, one PN period per step.

    Parameters
    ----------
    link : channel.Link
        The rover-to-UAV link (its ``apply_iq``).
    sounder : SounderConfig
        Waveform parameters shared by the transmitter and the receiver.
    receiver_mode : {"fast", "aerpaw"}
        Which ``sounder.Receiver`` algorithm measures.
    gain_rx_db : float
        Receiver gain subtracted in the power scale (the profile's ``receiver.gain_rx_db``).
    front_end : {"none", "float", "adc"}
        The UAV radio's front end between the channel and the receiver (see :class:`_VusrpRx`).
    """

    fidelity = "iq"

    def __init__(self, link, sounder: SounderConfig = SounderConfig(), *, receiver_mode: str = "fast",
                 gain_rx_db: float = 30.0, front_end: str = "adc") -> None:
        from sounder import Receiver, Transmitter

        if receiver_mode not in ("fast", "aerpaw"):
            raise ConfigError(f"receiver_mode={receiver_mode!r}: choose 'fast' or 'aerpaw'")
        self.link = link
        self.sounder = sounder
        self.tx = Transmitter(sounder)
        try:
            self.rx = Receiver(sounder, mode=receiver_mode, gain_rx_db=gain_rx_db)
        except Exception as exc:  # e.g. a receiver algorithm not installed: say which
            raise ConfigError(f"IQ fidelity: cannot build sounder.Receiver(mode={receiver_mode!r}): "
                              f"{type(exc).__name__}: {exc}") from exc
        if front_end not in FRONT_ENDS:
            raise ConfigError(f"front_end={front_end!r}: choose one of {', '.join(FRONT_ENDS)}")
        self.front_end = None if front_end == "none" else _VusrpRx(sounder, quantise=front_end == "adc")
        self._source = self.tx if front_end == "none" else _VusrpTx(self.tx)
        self.timing_s: dict[str, float] = {"tx": 0.0, "channel": 0.0, "front_end": 0.0, "rx": 0.0}

    def process(self, periods: list[tuple[int, Pose, Pose]]) -> list[ChainMeasurement]:
        clock = time.perf_counter
        timing = self.timing_s
        results: list[ChainMeasurement] = []
        for _, pose_start, pose_end in periods:
            t0 = clock()
            tx_iq = self._source.generate(self.sounder.period_samples)
            t1 = clock()
            rx_iq = self.link.apply_iq(tx_iq, pose_start, pose_end)
            t2 = clock()
            if self.front_end is not None:
                rx_iq = self.front_end.process(rx_iq)
            t3 = clock()
            out = self.rx.process(np.asarray(rx_iq, dtype=np.complex64))
            t4 = clock()
            timing["tx"] += t1 - t0
            timing["channel"] += t2 - t1
            timing["front_end"] += t3 - t2
            timing["rx"] += t4 - t3
            results.extend(ChainMeasurement(int(m.period), float(m.power_db), float(m.quality_db), float(m.snr_db),
                                            bool(m.locked)) for m in out)
        return results


def make_chain(fidelity: str, link, sounder: SounderConfig = SounderConfig(), **kwargs):
    """The chain for a fidelity name (``"iq"`` or ``"measurement"``)."""
    if fidelity == "measurement":
        return MeasurementChain(link, sounder)
    if fidelity == "iq":
        return IqChain(link, sounder, **kwargs)
    raise ConfigError(f"fidelity={fidelity!r}: choose one of {', '.join(FIDELITIES)}")
