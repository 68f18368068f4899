"""Shared fixtures: paths and the paper's Case 1."""

from pathlib import Path

import pytest

from ibvs_sitl.case import load_case

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "configs" / "cases"


@pytest.fixture(scope="session")
def case1():
    return load_case(CASES / "case1.toml")
