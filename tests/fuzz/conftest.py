"""The fuzz suite: hypothesis drives every input surface of both processes.

Each target runs ``FUZZ_EXAMPLES`` cases: 300 by default (the fast form, in ``.ci/run``), and
``FUZZ_EXAMPLES=10000 pytest tests/fuzz`` is the long form. No example may raise anything but the
surface's own error type, leave a non-finite state, or go uncounted.
"""

import os

import pytest
from hypothesis import HealthCheck, settings

from ibvs_sitl.soak import sample_process

FUZZ_EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "300"))

fuzz = settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])


@pytest.fixture(autouse=True, scope="module")
def bounded_memory():
    """Each fuzz module's resident memory may grow by at most 64 MB over all its cases (a leak of
    a few kB per case shows in the long form)."""
    before = sample_process(os.getpid()).rss_mb
    yield
    growth = sample_process(os.getpid()).rss_mb - before
    print(f"fuzz module memory growth: {growth:.1f} MB over {FUZZ_EXAMPLES} cases per target")
    assert growth < 64.0, f"resident memory grew {growth:.1f} MB over the module's cases"
