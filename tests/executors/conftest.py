from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="package")
def ray_cluster():
    """One local 2-CPU Ray cluster for the package's tests (starting one costs ~10 s)."""
    import ray  # a dev dependency (pyproject: the ray extra)

    from ghost_logs.executors import RAY_NICENESS_ENV

    os.environ.setdefault(RAY_NICENESS_ENV, "0")  # workers at this process's priority, as the executor starts them
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    yield ray
    ray.shutdown()
