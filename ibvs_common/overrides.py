"""``KEY=VALUE`` settings over a parsed TOML file: ``ibvs-sitl run --set`` and a study's grids.

A key is ``section.name`` (``controller.k_spring``, ``wind.mean_m_s``); a value is written as in
TOML (``5``, ``[2.0, 0.0, 0.0]``, ``"jpeg"``; a bare word is taken as a string). A number given
for a value that is a list sets every element (``controller.k_spring=5`` is ``[5, 5, 5]``); give
the list for anything else. A grid's values are separated by commas outside brackets
(``5,10,20`` or ``[0,0,0],[2,0,0]``). :func:`format_setting` writes a setting back so that
:func:`parse_setting` reads the same value (floats keep every digit).

Example::

    >>> parse_setting("controller.k_spring=5")
    ('controller.k_spring', 5)
    >>> apply_settings({"controller": {"k_spring": [100.0, 100.0, 100.0]}}, [("controller.k_spring", 5)])
    {'controller': {'k_spring': [5, 5, 5]}}
"""

from __future__ import annotations

import tomllib
from typing import Any, Iterable

import tomli_w

from ibvs_common.tomlconfig import ConfigError

__all__ = ["parse_setting", "parse_values", "apply_settings", "format_setting"]


def _value(text: str, where: str) -> Any:
    text = text.strip()
    if not text:
        raise ConfigError(f"{where}: no value")
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if any(c in text for c in "[]{}\"'=,"):
            raise ConfigError(f"{where}: {text!r} is not a TOML value") from None
        return text  # a bare word: a string


def _key(text: str, where: str) -> str:
    key = text.strip()
    parts = key.split(".")
    if len(parts) != 2 or not all(p.strip() for p in parts):
        raise ConfigError(f"{where}: the key must be section.name (e.g. controller.k_spring), got {key!r}")
    return key


def parse_setting(text: str) -> tuple[str, Any]:
    """``"section.name=value"`` -> (key, value); raises :class:`ConfigError` naming the problem."""
    key, sep, value = text.partition("=")
    if not sep:
        raise ConfigError(f"{text!r}: expected section.name=value")
    return _key(key, text), _value(value, text)


def _split_top_level(text: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for i, c in enumerate(text):
        depth += c in "[{"
        depth -= c in "]}"
        if c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def parse_values(text: str) -> tuple[str, tuple[Any, ...]]:
    """``"section.name=v1,v2,..."`` -> (key, values): a grid axis."""
    key, sep, values = text.partition("=")
    if not sep:
        raise ConfigError(f"{text!r}: expected section.name=v1,v2,...")
    return _key(key, text), tuple(_value(v, text) for v in _split_top_level(values))


def apply_settings(data: dict[str, Any], settings: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """A copy of ``data`` (parsed TOML) with each (key, value) set, in order."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for key, value in settings:
        section, name = key.split(".")
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{key}: {section} is not a table")
        current = table.get(name)
        if isinstance(current, list) and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * len(current)
        table[name] = value
    return out


def _format(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format(v) for v in value) + "]"
    return tomli_w.dumps({"v": value}).strip()[4:]


def format_setting(key: str, value: Any) -> str:
    """``key=value`` on one line, as :func:`parse_setting` reads it back exactly."""
    return f"{key}={_format(value)}"
