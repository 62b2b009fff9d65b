"""Ray job entry points, each ``python -m jobs.NAME`` (``stl_demo`` now; ``train``, ``evaluate``,
``sweep``, ``report`` and ``reproduce`` with their issues)."""
