"""Shared test configuration."""

import pytest
from hypothesis import settings

# Property tests build formulas and arrays: no per-example deadline on a loaded 2-core machine.
settings.register_profile("default", max_examples=150, deadline=None)
settings.load_profile("default")


@pytest.fixture(scope="session")
def ray_session():
    """One local Ray for the whole session: 2 CPUs, no dashboard (never ``ray stop``); always a new
    local instance (``address="local"``), never a head another test or user started."""
    import ray

    started = not ray.is_initialized()
    if started:
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    if started:
        ray.shutdown()
