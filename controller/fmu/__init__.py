"""The controller FMUs: their PythonFMU slaves, their variable tables, the configuration of an
FMU from its parameter values, and the sample grid they step on.

Public face:

- :mod:`controller.fmu.tendon_force_nmpc`: the slave of ``TendonForceNmpc`` (the NMPC);
  :mod:`controller.fmu.parameters`: its table (``CONTROLLER``);
  :mod:`controller.fmu.configuration`: its parameter values -> the library objects it runs
  (:func:`~controller.fmu.configuration.configure`,
  :func:`~controller.fmu.configuration.make_controller`).
- :mod:`controller.fmu.tendon_force_pd`: the slave of ``TendonForcePd`` (the predictive PD);
  :mod:`controller.fmu.pd_parameters`: its table (``PD``).
- :mod:`controller.fmu.sample_grid`: a host's rounded communication grid
  (:class:`~controller.fmu.sample_grid.SampleGrid`).

Nothing in the library imports this package. The modules are imported by name, not
re-exported here: each FMU bundles only what its slave imports.
"""
