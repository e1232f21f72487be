"""UHD-style device arguments: ``"type=zmq,addr=tcp://127.0.0.1:5555,clock=lockstep"``.

A device-args string is a comma-separated list of ``key=value`` pairs, as UHD's
``device_addr_t``. ``DeviceArgs`` keeps them as strings and converts on request, naming
the key in every error.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping

from .errors import ConfigError

__all__ = ["DeviceArgs", "parse_args", "DEVICE_TYPES", "CLOCKS"]

DEVICE_TYPES = ("zmq", "gr", "file", "b200")
CLOCKS = ("lockstep", "realtime")
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


class DeviceArgs(Mapping[str, str]):
    """Parsed device arguments; a read-only mapping of str to str with typed getters."""

    def __init__(self, pairs: Mapping[str, str]) -> None:
        self._pairs = dict(pairs)

    def __getitem__(self, key: str) -> str:
        return self._pairs[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._pairs)

    def __len__(self) -> int:
        return len(self._pairs)

    def __repr__(self) -> str:
        return f"DeviceArgs({self.to_string()!r})"

    def to_string(self) -> str:
        """Back to ``key=value,...`` form."""
        return ",".join(f"{k}={v}" for k, v in self._pairs.items())

    def str(self, key: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        """The value of *key* (or *default*); raise ``ConfigError`` if missing or not in *choices*."""
        value = self._pairs.get(key, default)
        if value is None:
            raise ConfigError(f"device args: {key}= is required")
        if choices is not None and value not in choices:
            raise ConfigError(f"device args: {key}={value!r} must be one of {', '.join(choices)}")
        return value

    def float(self, key: str, default: float, *, minimum: float = -math.inf, maximum: float = math.inf) -> float:
        """*key* as a finite float within [minimum, maximum]."""
        raw = self._pairs.get(key)
        if raw is None:
            return default
        try:
            value = float(raw)
        except ValueError as exc:
            raise ConfigError(f"device args: {key}={raw!r} is not a number") from exc
        if not math.isfinite(value) or not minimum <= value <= maximum:
            raise ConfigError(f"device args: {key}={raw!r} must be within [{minimum}, {maximum}]")
        return value

    def int(self, key: str, default: int, *, minimum: int = 0, maximum: int = 2**63 - 1) -> int:
        """*key* as an integer within [minimum, maximum] (decimal, leading zeros allowed, or 0x/0o/0b)."""
        raw = self._pairs.get(key)
        if raw is None:
            return default
        try:
            value = int(raw, 0)  # 0x.., 0o.., 0b.. too
        except ValueError:
            try:
                value = int(raw, 10)  # decimal with leading zeros ("010"), which base 0 refuses
            except ValueError as exc:
                raise ConfigError(f"device args: {key}={raw!r} is not an integer") from exc
        if not minimum <= value <= maximum:
            raise ConfigError(f"device args: {key}={raw!r} must be within [{minimum}, {maximum}]")
        return value

    def bool(self, key: str, default: bool) -> bool:
        """*key* as a boolean (1/0, true/false, yes/no, on/off)."""
        raw = self._pairs.get(key)
        if raw is None:
            return default
        if raw.lower() in _TRUE:
            return True
        if raw.lower() in _FALSE:
            return False
        raise ConfigError(f"device args: {key}={raw!r} must be 0 or 1")

    def check_keys(self, known, what: str) -> None:
        """Raise ``ConfigError`` naming the first key not in *known* (a misspelt key is not ignored)."""
        for key in self._pairs:
            if key not in known:
                raise ConfigError(f"device args: {key}= is not a {what} argument; known: {', '.join(sorted(known))}")


def parse_args(args: str | Mapping[str, str]) -> DeviceArgs:
    """Parse ``"k=v,k=v"`` (or a mapping) into ``DeviceArgs``.

    Raises
    ------
    ConfigError
        On an item without ``=``, an empty key, an empty value or a repeated key, or *args*
        neither a string nor a mapping (``vusrp.open(None)``).
    """
    if isinstance(args, DeviceArgs):
        return args
    if not isinstance(args, (str, Mapping)):
        raise ConfigError(f"device args must be a string or a mapping, got {type(args).__name__}")
    if isinstance(args, Mapping):
        mapped: dict[str, str] = {}
        for raw_key, raw_value in args.items():
            key, value = str(raw_key).strip(), str(raw_value).strip()
            if not key:
                raise ConfigError("device args: an empty key")
            if key in mapped:  # " rate" and "rate": one key after stripping, as in the string form
                raise ConfigError(f"device args: {key}= given twice")
            if not value:
                raise ConfigError(f"device args: {key}= has an empty value")
            mapped[key] = value
        return DeviceArgs(mapped)
    pairs: dict[str, str] = {}
    for position, item in enumerate(args.split(",")):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"device args: item {position} {item!r} is not key=value")
        if key in pairs:
            raise ConfigError(f"device args: {key}= given twice")
        if not value.strip():
            raise ConfigError(f"device args: {key}= has an empty value")
        pairs[key] = value.strip()
    return DeviceArgs(pairs)
