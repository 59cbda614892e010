"""``python -m cosim mismatch``: the controllers on plants that are not their inner model
(issue 17), through the FMUs (:mod:`cosim.studies.mismatch.command`)."""
