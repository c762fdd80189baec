"""Orchestration of many runs: grid files, a resumable sweep, local and Ray executors.

- ``grid``: a grid file (TOML) validated into a :class:`~iamx.runner.grid.Grid` and expanded to
  runs with stable ids ``{algo}__{map}__s{seed}`` and full training configs.
- ``manifest``: ``RESULTS/manifest.json``, every run's state, rewritten atomically.
- ``lock``: one sweep per results directory (``flock``, released by the kernel on any death).
- ``executors``: where a run's ``iamx train`` subprocess executes (a local pool or Ray tasks),
  behind one interface; children die with their parent.
- ``progress``: the bar and per-run lines a sweep shows.
- ``sweep``: ``iamx sweep`` itself: prepare the results directory, schedule, retry, resume.

A run never knows it is part of a grid: everything here drives ``iamx train`` from outside, so
the runner imports neither the trainer nor Ray (``pip install 'iamx[ray]'``) at import time.
"""
