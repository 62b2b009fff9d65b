"""Shared test configuration."""

from hypothesis import settings

# Property tests build formulas and arrays: no per-example deadline on a loaded 2-core machine.
settings.register_profile("default", max_examples=150, deadline=None)
settings.load_profile("default")
