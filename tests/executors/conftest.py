from __future__ import annotations

import pytest


@pytest.fixture(scope="package")
def ray_cluster():
    """One local 2-CPU Ray cluster for the package's tests (starting one costs ~10 s)."""
    import ray  # a dev dependency (pyproject: the ray extra)

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    yield ray
    ray.shutdown()
