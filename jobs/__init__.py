"""Ray job entry points, each ``python -m jobs.NAME``: ``train`` (one run; ``--resume``),
``evaluate``, ``reap`` (mark FAILED the runs whose driver is gone), ``experiment`` (check an
experiment file), ``sweep`` (an experiment file's trainings), ``report`` (the paper's table),
``reproduce`` (the paper's tables; ``--quick``), ``stock_spread`` (mpe2's stock task) and
``stl_demo`` (the STL engine on one scene). What one run is: :mod:`jobs.run_config`."""
