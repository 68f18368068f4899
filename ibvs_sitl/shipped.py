"""The configuration files shipped inside the package: cases by name, the SITL pair, ``init``.

In a source tree they are the repository's ``configs/``; installed, the same
files are ``ibvs_sitl/configs`` in site-packages. Both are read through
:mod:`importlib.resources`, so no command depends on the working directory.
"""

from __future__ import annotations

import importlib.resources
import shutil
from pathlib import Path

from ibvs_common.tomlconfig import ConfigError

__all__ = ["configs_dir", "case_names", "resolve_case", "copy_configs", "SITL_PLANT", "SITL_COMPANION"]


def configs_dir() -> Path:
    """The folder of shipped configs (a real directory: the package is never zipped)."""
    return Path(str(importlib.resources.files("ibvs_sitl.configs")))


SITL_PLANT = configs_dir() / "sitl" / "plant.toml"
SITL_COMPANION = configs_dir() / "sitl" / "companion.toml"


def case_names() -> list[str]:
    """Names of the shipped cases (``case1`` ... ``case7``, ``case1-level``, ...), sorted."""
    return sorted(p.stem for p in (configs_dir() / "cases").glob("*.toml"))


def resolve_case(name_or_path: str | Path) -> Path:
    """A shipped case by name (``case6``) or a case file by path; :class:`ConfigError` if neither."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"config file not found: {path}")
        return path
    shipped = configs_dir() / "cases" / f"{name_or_path}.toml"
    if shipped.is_file():
        return shipped
    raise ConfigError(f"no case {str(name_or_path)!r}: give a case file or one of {', '.join(case_names())}")


def copy_configs(dest: Path) -> list[Path]:
    """Copy every shipped config into ``dest`` (created; existing files are not overwritten)."""
    src = configs_dir()
    written = []
    for path in sorted(src.rglob("*")):
        if path.is_dir() or path.suffix == ".py" or "__pycache__" in path.parts:
            continue
        target = Path(dest) / path.relative_to(src)
        if target.exists():
            raise ConfigError(f"{target} exists: not overwritten (choose an empty folder)")
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
        written.append(target)
    return written
