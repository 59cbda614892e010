"""``python -m cosim population``: a virtual population of subjects (issue 26 item 5).

One job per module: :mod:`.subjects` (the distributions and the subjects drawn from them),
:mod:`.run` (one subject: the leg alone, its threshold, each controller's closed loop and
figures), :mod:`.summary` (``summary.json``), :mod:`.report` (``report.md``), :mod:`.figures`
(the PNGs), :mod:`.command` (the options, the table, Dask, resuming). The sources of every
distribution: ``docs/population.md``.
"""
