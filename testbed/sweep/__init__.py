"""Parameter sweeps and Monte Carlo studies of the closed loop: ``testbed sweep``.

A study is a base scenario, some axes over its entries (``--set`` keys), a number of seeds, and
a vision mode. Every point of the study is one independent emulation
(:func:`testbed.loop.session.emulate`), run as a task on a Dask cluster (a local one of worker
processes by default). Results go, one row per point, into a Parquet table (and a CSV copy) in
the sweep folder, written as points finish, so an interrupted sweep keeps what finished and a
rerun skips it. A summary (``report.md`` and figures) is drawn from the table.

Modules, by concern:

- :mod:`~testbed.sweep.axes`: axes (grid lists and ranges, random ranges), sampling (random or
  Latin hypercube), and the points of a study;
- :mod:`~testbed.sweep.study`: a study from the command line or a sweep file (TOML);
- :mod:`~testbed.sweep.execute`: the task run on a worker and the client loop on Dask;
- :mod:`~testbed.sweep.table`: the results table (Parquet parts, consolidated Parquet + CSV),
  and which points are done (resume);
- :mod:`~testbed.sweep.summary`: ``report.md`` and the figures;
- :mod:`~testbed.sweep.progress`: the sweep's progress bar;
- :mod:`~testbed.sweep.commands`: the ``testbed sweep`` command.

Only :mod:`~testbed.sweep.execute` and :mod:`~testbed.sweep.table` need the ``sweep`` extra
(``dask[distributed]``, ``pyarrow``); they import it where it is used.
"""
