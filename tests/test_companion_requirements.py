"""The slim companion image's environment (``docker/companion-requirements.txt``, installed with
``--no-deps``) holds everything the companion's side imports, at pyproject's versions.

Static checks, no Docker: every module of ``companion`` and ``ibvs_common`` is parsed, each
third-party import (top level or inside a function) mapped to its distribution, and that
distribution must be on the list; the list's entries must name pyproject's own specifiers.
"""

import ast
import importlib.metadata as md
import sys
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.conftest import ROOT

REQUIREMENTS = ROOT / "docker" / "companion-requirements.txt"


def _listed() -> dict[str, Requirement]:
    lines = [ln.strip() for ln in REQUIREMENTS.read_text().splitlines()]
    reqs = [Requirement(ln) for ln in lines if ln and not ln.startswith("#")]
    return {md_name(r.name): r for r in reqs}


def md_name(name: str) -> str:
    return canonicalize_name(name)


def _third_party_imports(package: str) -> dict[str, str]:
    """Top-level module name -> the first file that imports it, for every non-stdlib, non-project import."""
    found = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in {"companion", "ibvs_common"}:
                    found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def test_every_import_of_the_companion_side_is_in_the_slim_images_environment():
    modules = md.packages_distributions()
    listed = _listed()
    missing = {}
    for package in ("companion", "ibvs_common"):
        for module, where in _third_party_imports(package).items():
            dists = {md_name(d) for d in modules.get(module, [module])}
            if not dists & listed.keys():
                missing[module] = where
    assert missing == {}, f"imported by the companion's side but not in {REQUIREMENTS.name}: {missing}"


def test_the_list_holds_pyprojects_specifiers_and_every_dependency_of_what_it_lists():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    declared = {md_name(Requirement(r).name): Requirement(r) for r in project}
    listed = _listed()
    for name, req in listed.items():
        if name in declared:
            assert req.specifier == declared[name].specifier, (name, str(req), str(declared[name]))
    # left out on purpose (see the file's comment): the harness's and the bag storage's
    left_out = {"matplotlib", "tqdm", "apsw", "lz4", "zstandard", "backports-zstd", "ruamel-yaml", "lxml"}
    assert not left_out & listed.keys()
    for name in listed:  # --no-deps: what a listed distribution needs must be listed too (or left out on purpose)
        for dep in md.requires(name) or []:
            dep = Requirement(dep)
            if dep.marker is None or dep.marker.evaluate({"extra": ""}):
                assert md_name(dep.name) in listed.keys() | left_out, f"{name} needs {dep.name}"
