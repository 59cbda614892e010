"""The case runner shared by ``python -m cosim compare`` and ``python -m cosim mismatch``.

- :mod:`cosim.studies.cases.runner`: a scenario (plant FMU parameters + task) and a controller
  (an FMU + its parameters, or the library-level oracle) -> one closed loop through the master
  and its figures;
- :mod:`cosim.studies.cases.parallel`: every scenario of a grid, in this process or on Dask;
- :mod:`cosim.studies.cases.report`: tables, heatmaps, the JSON and report.md;
- :mod:`cosim.studies.cases.command`: the options and the flow both commands share.
"""
