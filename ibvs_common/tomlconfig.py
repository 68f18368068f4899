"""Strict TOML -> frozen dataclass loading, shared by every config in the project.

Unknown keys and wrongly typed values are errors (:class:`ConfigError`, a
ValueError) that name the section and the key; missing keys take the
dataclass default. Lists become tuples; integers are accepted for floats.
:func:`to_toml` writes a config of such tables back (with ``tomli_w``), so a
program can hand another one complete config file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

import tomli_w

__all__ = ["ConfigError", "load_toml", "load_toml_with_base", "build", "to_toml"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names where."""


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file is a :class:`ConfigError`."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file not found: {path}") from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"config path is a directory, not a file: {path}") from exc
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


def _merge(base: dict, override: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for section, table in override.items():
        if isinstance(table, dict) and isinstance(out.get(section), dict):
            out[section].update(table)
        else:
            out[section] = table
    return out


def load_toml_with_base(path: str | Path, section: str, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Parse a TOML file that may start from another: ``[section] base = "other.toml"`` (relative to
    the file) is loaded first and overridden key by key; bases may chain, a cycle is an error."""
    path = Path(path).resolve()
    if path in _seen:
        raise ConfigError(f"{path}: base files form a cycle")
    data = load_toml(path)
    base = data.get(section, {}).get("base", "") if isinstance(data.get(section), dict) else ""
    if not base:
        return data
    merged = _merge(load_toml_with_base(path.parent / base, section, _seen + (path,)), data)
    merged[section].pop("base", None)
    return merged


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if math.isnan(float(value)):
            raise ConfigError(f"{where}: NaN is not allowed")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool or hint is str:
        if not isinstance(value, hint):
            raise ConfigError(f"{where}: expected {hint.__name__}, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _coerce(value, args[0], where)
    if typing.get_origin(hint) is typing.Literal:
        if value not in typing.get_args(hint):
            raise ConfigError(f"{where}: expected one of {typing.get_args(hint)}, got {value!r}")
        return value
    return value


def build(cls: type[T], table: dict[str, Any] | None, section: str) -> T:
    """Instantiate the dataclass ``cls`` from a TOML table, strictly."""
    table = table or {}
    if not isinstance(table, dict):
        raise ConfigError(f"[{section}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"[{section}] unknown key(s) {unknown}; allowed: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(v, hints[k], f"[{section}] {k}") for k, v in table.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"[{section}] {exc}") from exc


def to_toml(config: Any, header: str = "") -> str:
    """A config dataclass whose fields are table dataclasses, as TOML text (None tables left out)."""
    tables = {f.name: dataclasses.asdict(getattr(config, f.name)) for f in dataclasses.fields(config)
              if dataclasses.is_dataclass(getattr(config, f.name))}
    comment = "".join(f"# {line}\n" for line in header.splitlines())
    return comment + tomli_w.dumps(tables)
