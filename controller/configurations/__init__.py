"""The named NMPC configurations and the robust composition.

Public face:

- :mod:`controller.configurations.variants`: the factory of every named configuration
  (:func:`~controller.configurations.variants.make_nmpc`; the names, structures and run-time
  values themselves are :mod:`controller.named_configurations`, below the NMPC), and the robust
  configuration's set of mechanisms (:func:`~controller.configurations.variants.with_estimation`).
- :mod:`controller.configurations.robust`: the composition that runs those mechanisms around the
  NMPC in the order a sample runs them
  (:class:`~controller.configurations.robust.EstimatingNmpc`).

The modules are imported by name, not re-exported here.
"""
