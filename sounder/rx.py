"""The receiver facade: ``Receiver(config, mode="fast" | "aerpaw", ...)``.

``mode="aerpaw"`` is :class:`sounder.rx_aerpaw.AerpawReceiver`, the faithful replica of the
GNU Radio flowgraph; ``mode="fast"`` (the default) is :class:`sounder.rx_fast.FastReceiver`,
foxhunt's own acquisition-and-tracking design. Both report :class:`~sounder.Measurement` with
the same ``power_db``/``quality_db`` definitions and scale.
"""

from __future__ import annotations

import inspect
import time
from typing import Literal

import numpy as np

from .config import SounderConfig
from .errors import ConfigError
from .measurement import Measurement

__all__ = ["MODES", "MAX_GAIN_RX_DB", "Mode", "Receiver", "WARM_UP_PERIODS", "warm_up"]

Mode = Literal["fast", "aerpaw"]
MODES: tuple[str, ...] = ("fast", "aerpaw")
#: the largest receiver gain (dB, either sign) a :class:`Receiver` takes
MAX_GAIN_RX_DB = 200.0
#: periods of clean signal :func:`warm_up` feeds: both receivers lock within three, and by then
#: every kernel they run has run (tests/test_sounder_warm_up.py)
WARM_UP_PERIODS = 4


class Receiver:
    """Streaming sounder receiver (state kept across chunks).

    Parameters
    ----------
    config : SounderConfig
        Waveform parameters (defaults are AERPAW's).
    mode : {"fast", "aerpaw"}
        Which receiver design runs.
    gain_rx_db : float
        Subtracted from the correlation peak to give ``power_db``.
    return_cir : bool
        Attach each period's correlation profile to its measurement.
    **options
        Passed to the chosen implementation, so they depend on *mode*: e.g. ``pfa`` or
        ``lost_after`` for ``"fast"`` (:class:`~sounder.rx_fast.FastReceiver`),
        ``lock_threshold_db`` or ``costas_bw`` for ``"aerpaw"``
        (:class:`~sounder.rx_aerpaw.AerpawReceiver`).

    Raises
    ------
    ConfigError
        An unknown mode, an option the chosen mode does not take, or a bad option value.
    """

    def __init__(self, config: SounderConfig = SounderConfig(), mode: Mode = "fast", gain_rx_db: float = 30.0,
                 return_cir: bool = False, **options) -> None:
        if mode not in MODES:
            raise ConfigError(f"Receiver: mode={mode!r} must be one of {MODES}")
        # a gain beyond any front end's turned every power into -1e21 dB, silently
        try:
            gain_ok = abs(float(gain_rx_db)) <= MAX_GAIN_RX_DB
        except (TypeError, ValueError, OverflowError):
            gain_ok = False
        if not gain_ok:
            raise ConfigError(f"Receiver: gain_rx_db={gain_rx_db!r} must be a number within +-{MAX_GAIN_RX_DB:g} dB")
        self.config = config
        self.mode = mode
        if mode == "aerpaw":
            from .rx_aerpaw import AerpawReceiver as impl
        else:
            from .rx_fast import FastReceiver as impl  # written alongside; imported only when used
        # an option of the other mode is a ConfigError naming it, not a TypeError from the call
        known = set(inspect.signature(impl).parameters) - {"config", "gain_rx_db", "return_cir"}
        unknown = sorted(set(options) - known)
        if unknown:
            raise ConfigError(f"Receiver: mode={mode!r} ({impl.__name__}) takes no option(s) {unknown}; "
                              f"its options are {sorted(known)}")
        self._impl = impl(config, gain_rx_db=gain_rx_db, return_cir=return_cir, **options)

    @property
    def impl(self):
        """The receiver doing the work (``AerpawReceiver`` or ``FastReceiver``)."""
        return self._impl

    @property
    def gain_rx_db(self) -> float:
        return self._impl.gain_rx_db

    def process(self, iq: np.ndarray) -> list[Measurement]:
        """Feed the next chunk (any size, complex64); return the measurements it completed."""
        return self._impl.process(iq)


def warm_up(config: SounderConfig = SounderConfig(), mode: Mode = "fast", **options) -> float:
    """Compile, or load from numba's on-disk cache, every kernel a receiver of *mode* runs.

    A receiver's kernels compile at their first call, on the first periods it locks: with an
    empty cache that stalls it about 10 s (``"fast"``) or 4 s (``"aerpaw"``), and loading them
    from the cache still takes 0.07 s or 0.45 s. A program that starts a realtime stream would
    hear that stall as overflows; it calls this before it starts the stream. A throwaway
    receiver (the same *config*, *mode* and *options*) takes :data:`WARM_UP_PERIODS` periods of
    the transmitter's own signal; nothing of it is kept, so the receivers the program then
    builds measure exactly as they would have.

    Parameters
    ----------
    config : SounderConfig
        The waveform the real receivers will take.
    mode : {"fast", "aerpaw"}
    **options
        As for :class:`Receiver`.

    Returns
    -------
    float
        The seconds it took.

    Raises
    ------
    ConfigError
        As :class:`Receiver` does for the same arguments.
    """
    from .tx import Transmitter

    start = time.perf_counter()
    receiver = Receiver(config, mode=mode, **options)
    # at 0.1 of full scale: the level the sounder's tests and benchmarks lock on
    receiver.process(0.1 * Transmitter(config).generate(WARM_UP_PERIODS * config.period_samples))
    return time.perf_counter() - start
