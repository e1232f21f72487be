"""foxhunt's PN channel sounder: the AERPAW-exact transmitter and two correlating receivers.

Public names (see ``docs/architecture.md``) are imported lazily, so ``import sounder`` stays
cheap and a module that needs only :class:`SounderConfig` does not pull in numba kernels.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "AerpawReceiver",
    "ConfigError",
    "FastReceiver",
    "InputError",
    "Measurement",
    "Receiver",
    "SounderConfig",
    "SounderError",
    "Transmitter",
    "gold",
    "mseq",
    "rrc_taps",
    "warm_up",
]

_WHERE: dict[str, str] = {
    "AerpawReceiver": "sounder.rx_aerpaw",
    "ConfigError": "sounder.errors",
    "FastReceiver": "sounder.rx_fast",
    "InputError": "sounder.errors",
    "Measurement": "sounder.measurement",
    "Receiver": "sounder.rx",
    "SounderConfig": "sounder.config",
    "SounderError": "sounder.errors",
    "Transmitter": "sounder.tx",
    "gold": "sounder.pn",
    "mseq": "sounder.pn",
    "rrc_taps": "sounder.rrc",
    "warm_up": "sounder.rx",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from .config import SounderConfig
    from .errors import ConfigError, InputError, SounderError
    from .measurement import Measurement
    from .pn import gold, mseq
    from .rrc import rrc_taps
    from .rx import Receiver, warm_up
    from .rx_aerpaw import AerpawReceiver
    from .rx_fast import FastReceiver
    from .tx import Transmitter


def __getattr__(name: str) -> Any:
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'sounder' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
