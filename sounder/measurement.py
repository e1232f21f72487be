"""One sounder measurement: what the receiver reports per PN period."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["Measurement"]


@dataclass
class Measurement:
    """The receiver's report for one PN period.

    Attributes
    ----------
    period : int
        Index of the period since the receiver started (0, 1, ...).
    sample_index : int
        Index, in the input stream, of the first sample of this period.
    t_s : float
        ``sample_index / sample_rate_hz``: the period's start in stream time.
    power_db : float
        ``20*log10|c[1]+c[2]+c[3]| - gain_rx_db`` (AERPAW's definition and scale).
    quality_db : float
        ``20*log10|c[1]+c[2]+c[3]| - 20*log10|mean(c[2000:3000])|``.
    snr_db : float
        Estimated SNR (signal over noise power in the signal bandwidth), ``nan`` if unknown.
    cfo_hz : float
        Estimated carrier frequency offset.
    delay_chips : float
        Fractional code phase of the correlation peak, in chips.
    locked : bool
        Whether the receiver considers itself locked on the sequence in this period.
    cir : numpy.ndarray or None
        Correlation profile (complex64, one value per chip), when requested.
    """

    period: int
    sample_index: int
    t_s: float
    power_db: float
    quality_db: float
    snr_db: float = float("nan")
    cfo_hz: float = float("nan")
    delay_chips: float = float("nan")
    locked: bool = False
    cir: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self, *, include_cir: bool = False) -> dict:
        """A JSON-ready dict (plain Python floats/ints/bools)."""
        out = asdict(self)
        cir = out.pop("cir")
        for key, value in out.items():
            if isinstance(value, (np.floating, np.integer, np.bool_)):
                out[key] = value.item()
        if include_cir and cir is not None:
            out["cir_re"] = np.real(cir).astype(float).tolist()
            out["cir_im"] = np.imag(cir).astype(float).tolist()
        return out
