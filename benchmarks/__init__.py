"""Performance benchmarks: ``python -m benchmarks`` (see :mod:`benchmarks.__main__`).

Modules: :mod:`benchmarks.timing` (statistics, real-time hygiene, machine description),
:mod:`benchmarks.model_eval`, :mod:`benchmarks.nmpc`, :mod:`benchmarks.cosim_loop`,
:mod:`benchmarks.scaling` (one per section) and :mod:`benchmarks.report` (the table).
"""
