"""Settings for the whole test session.

Under pytest-xdist (the fast set: ``python -m pytest -m "not slow" -n auto``) every worker process runs torch
at one thread: the workers already keep every core busy, and two workers' thread teams contending for the same
cores cost more than they gain (fast set on 2 cores: 55-63 s at one thread a worker, 65-73 s at two).
"""

from __future__ import annotations

import os

if "PYTEST_XDIST_WORKER" in os.environ:  # set before any test module imports torch
    os.environ.setdefault("OMP_NUM_THREADS", "1")
