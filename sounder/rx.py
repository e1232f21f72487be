"""The receiver facade: ``Receiver(config, mode="fast" | "aerpaw", ...)``.

``mode="aerpaw"`` is :class:`sounder.rx_aerpaw.AerpawReceiver`, the faithful replica of the
GNU Radio flowgraph; ``mode="fast"`` (the default) is :class:`sounder.rx_fast.FastReceiver`,
foxhunt's own acquisition-and-tracking design. Both report :class:`~sounder.Measurement` with
the same ``power_db``/``quality_db`` definitions and scale.
"""

from __future__ import annotations

import inspect
from typing import Literal

import numpy as np

from .config import SounderConfig
from .errors import ConfigError
from .measurement import Measurement

__all__ = ["MODES", "MAX_GAIN_RX_DB", "Mode", "Receiver"]

Mode = Literal["fast", "aerpaw"]
MODES: tuple[str, ...] = ("fast", "aerpaw")
#: the largest receiver gain (dB, either sign) a :class:`Receiver` takes
MAX_GAIN_RX_DB = 200.0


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
