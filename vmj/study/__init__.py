"""Studies: a plan of experiments run as one grid (``vmj sweep``).

- ``plan.py`` — the plan file (TOML): sections named after the commands, keys their
  options, a list an axis; checked key by key against the commands' own options
  (:class:`Key`, given by the CLI) before any work; the grid cells.
- ``build.py`` — a section's values to the library calls the commands make
  (:class:`~vmj.sim.babble.CollectOptions`, ``corrupt_table``, ``EstimateOptions``,
  :class:`~vmj.servo.options.ServoOptions`), every value checked by the library's rules.
- ``work.py`` — the pure pieces a worker runs: collect, neighbour search, estimate, servo.
- ``shared.py`` — a cell's estimate from its (memory, queries) pair's shared neighbours
  and joint differences: the kernels ``vmj estimate`` calls, the same bytes.
- ``execute.py`` — the shared work once, then the cells (memories with the same numbers
  estimated once), writing each as it finishes.
- ``runners.py`` — where tasks run: this process, a local Dask cluster, a scheduler's.
- ``cells.py`` — the grid: every cell of a plan, checked, keyed and placed.
- ``sweep.py`` — ``vmj sweep`` as a library call: load, dry run, run, provenance.
- ``dataset.py`` — the output directory: hive partitions, the plan copy, provenance, resume.
"""
