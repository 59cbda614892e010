"""The tendon-force NMPC, in layers (docs/architecture.md; import-linter checks them):

- :mod:`controller.fmu`: the controller FMUs' slaves, tables and configuration from parameters;
- :mod:`controller.configurations`: the named configurations' factory and the robust
  composition;
- :mod:`controller.estimation` and :mod:`controller.baselines` (independent): the estimators;
  the predictive PD and the oracle;
- the core, directly here: :mod:`controller.nmpc` (the controller object), below it
  :mod:`controller.named_configurations` (the configurations' names, structures and run-time
  values) and :mod:`controller.excitation` (the periodic excitation forecast);
- :mod:`controller.nlp`: the NLP formulation and its solvers.
"""

__version__ = "0.1.0"
