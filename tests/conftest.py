"""Shared fixtures: paths and the paper's Case 1."""

from pathlib import Path

import pytest

from ibvs_sitl.case import load_case
from tests.leftover_children import (  # noqa: F401 (hooks)
    pytest_keyboard_interrupt, pytest_runtest_call, pytest_runtest_setup, pytest_runtest_teardown)

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "configs" / "cases"


@pytest.fixture(scope="session")
def case1():
    return load_case(CASES / "case1.toml")


@pytest.fixture(autouse=True, scope="session")
def _state_home(tmp_path_factory):
    """Signing state (and anything else kept under ``$XDG_STATE_HOME``) goes to a temporary
    folder, for this process and every child, never to the user's home."""
    import os

    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state"))
