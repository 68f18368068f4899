"""The fuzz suite: hypothesis drives every input surface of both processes.

Each target runs ``FUZZ_EXAMPLES`` cases: 300 by default (the fast form, in ``.ci/run``), and
``FUZZ_EXAMPLES=10000 pytest tests/fuzz`` is the long form. No example may raise anything but the
surface's own error type, leave a non-finite state, or go uncounted.
"""

import os

from hypothesis import HealthCheck, settings

FUZZ_EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "300"))

fuzz = settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
