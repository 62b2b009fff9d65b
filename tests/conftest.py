"""Shared test configuration."""

import pytest
from hypothesis import settings

# Property tests build formulas and arrays: no per-example deadline on a loaded 2-core machine.
settings.register_profile("default", max_examples=150, deadline=None)
settings.load_profile("default")


@pytest.fixture(scope="session")
def ray_session():
    """One local Ray for the whole session: 2 CPUs, no dashboard, on 127.0.0.1 only (never ``ray
    stop``); always a new local instance (``address="local"``), never a head another test or user
    started."""
    import ray

    from stlmarl.local_ray import start_local_ray

    started = not ray.is_initialized()
    if started:
        start_local_ray(log_to_driver=False)
    yield
    if started:
        ray.shutdown()
