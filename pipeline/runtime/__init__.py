"""Run infrastructure: everything a stage runs inside, none of the science.

Read first: ``context.py`` (the ``RunContext`` a stage receives: run directory, seed, threads, world, processes).
Then ``registry.py`` (the stage list), ``rundir.py`` (atomic writes, a stage's ``DONE`` marker and
restart), ``rundata.py`` (the files a finished run holds for its readers), ``manifest.py`` (what each stage
was made from, and staleness), ``config_io.py`` (frozen dataclass configs from YAML, strict keys, ``--set``),
``threads.py`` (torch threads that fit the machine's load), ``parallel.py`` (independent runs side by side in
processes), ``executor.py`` (where a run's independent draws go: this process, or Ray tasks), ``lock.py`` (one
writer per run directory) and ``trackers.py`` (TensorBoard / JSONL metric streams).
"""
