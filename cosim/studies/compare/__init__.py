"""``python -m cosim compare``: the NMPC configurations and the predictive PD over excitation x actuator
(issue 16), through the FMUs (:mod:`cosim.studies.compare.command`)."""
