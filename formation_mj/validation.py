"""Small helpers that check one value (a number, a choice, a table's keys, an array of numbers
or of tables) and raise `ConfigError` naming the field."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from formation_mj.errors import ConfigError


def check_number(field: str, value: Any, low: float | None = None, high: float | None = None,
                 low_inclusive: bool = True, high_inclusive: bool = True) -> float:
    """Return ``value`` as a float if it is a finite number inside the given bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(field, f"expected a number, got {value!r}")
    value = float(value)
    lo = "[" if low_inclusive else "("
    hi = "]" if high_inclusive else ")"
    low_text = "-inf" if low is None else f"{low:g}"
    high_text = "inf" if high is None else f"{high:g}"
    allowed = f"{lo}{low_text}, {high_text}{hi}"
    if not math.isfinite(value):
        raise ConfigError(field, f"{value!r} is not finite; allowed {allowed}")
    too_low = low is not None and (value < low if low_inclusive else value <= low)
    too_high = high is not None and (value > high if high_inclusive else value >= high)
    if too_low or too_high:
        raise ConfigError(field, f"{value:g} is outside the allowed range {allowed}")
    return value


def check_choice(field: str, value: Any, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        raise ConfigError(field, f"unknown value {value!r}; allowed: {', '.join(map(str, choices))}")
    return value


def check_keys(field: str, table: dict, allowed: Iterable[str]) -> None:
    """Raise if ``table`` has a key outside ``allowed`` (a typo must fail loudly)."""
    allowed = set(allowed)
    for key in table:
        if key not in allowed:
            name = f"{field}.{key}" if field else key
            raise ConfigError(name, f"unknown key; allowed keys: {', '.join(sorted(allowed))}")


def read_toml_file(path, field: str, what: str, max_bytes: int = 1 << 20) -> dict:
    """The TOML table in ``path``, a small file of settings (a policy, grid or parameter
    file): a regular file (not a pipe or device, which could block), at most ``max_bytes``,
    UTF-8 (a byte-order mark is accepted); `ConfigError` naming ``field`` and the file
    otherwise."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    where = f"{field} {path}" if field else str(path)
    try:
        if not path.exists():
            raise ConfigError(where, "no such file")
        if not path.is_file():
            raise ConfigError(where, f"not a regular file (a folder, pipe or device); expected a {what}")
        size = path.stat().st_size
        if size > max_bytes:
            raise ConfigError(where, f"{size:,} bytes is larger than a {what} may be ({max_bytes:,} bytes)")
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as err:
        raise ConfigError(where, f"cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(where,
                          f"not UTF-8 text ({err.reason} at byte {err.start}); expected a {what}") from None
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ConfigError(where, "nested too deeply to parse") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(where, f"not TOML ({err})") from None


def check_table(field: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(field, f"expected a table, got {type_name(value)}")
    return value


def type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def check_vector(field: str, value: Any, length: int, low: float = -math.inf,
            high: float = math.inf, low_inclusive: bool = True) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ConfigError(field, f"expected an array of {length} numbers, got "
                                 f"{type_name(value)} {value!r}")
    if len(value) != length:
        raise ConfigError(field, f"expected {length} numbers, got {len(value)}")
    return tuple(check_number(f"{field}[{i}]", v, low, high, low_inclusive)
                 for i, v in enumerate(value))


def check_array_of_tables(field: str, value: Any) -> list[dict]:
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(field, f"expected an array of tables ([[{field}]]), got "
                                 f"{type_name(value)}")
    return value
