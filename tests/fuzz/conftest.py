"""The fuzz suite: hypothesis drives every input surface of both processes.

Each target runs ``FUZZ_EXAMPLES`` cases: 300 by default (the fast form, in ``.ci/run``), and
``FUZZ_EXAMPLES=10000 pytest tests/fuzz`` is the long form. No example may raise anything but the
surface's own error type, leave a non-finite state, or go uncounted; over all of them the MAVLink
targets' memory stays flat (:func:`memory_growth_mb`).
"""

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from ibvs_sitl.soak import sample_process

FUZZ_EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "300"))

fuzz = settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])


def examples(strategy, count: int = FUZZ_EXAMPLES) -> list:
    """``count`` inputs drawn from ``strategy`` up front, so that a memory check sees the target's
    growth, not hypothesis's own."""
    drawn: list = []

    @settings(max_examples=count, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
    @given(strategy)
    def draw(value):
        drawn.append(value)

    draw()
    return drawn


def memory_growth_mb(run, inputs: list) -> float:
    """Resident memory growth (MB) of this process while ``run`` takes every input (after a warm-up
    of the first tenth)."""
    warm = max(1, len(inputs) // 10)
    for value in inputs[:warm]:
        run(value)
    before = sample_process(os.getpid()).rss_mb
    for value in inputs[warm:]:
        run(value)
    return sample_process(os.getpid()).rss_mb - before


_HERE = Path(__file__).parent


def pytest_collection_modifyitems(items):
    """Every test of the fuzz suite is a ``property`` test (out of the unit layer)."""
    for item in items:
        if _HERE in Path(item.fspath).parents:
            item.add_marker(pytest.mark.property)
