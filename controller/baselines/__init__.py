"""The baselines the NMPC is compared with; no FMU of the NMPC carries them.

Public face:

- :mod:`controller.baselines.predictive_pd`: the predictive PD
  (:class:`~controller.baselines.predictive_pd.PredictivePdController`, issue 16's baseline; its
  FMU is ``TendonForcePd``).
- :mod:`controller.baselines.oracle`: the oracle, an NMPC that knows the plant
  (:class:`~controller.baselines.oracle.OracleController`; library studies only).
- :mod:`controller.baselines.bang_bang`: the bang-bang yardstick of issue 26
  (:class:`~controller.baselines.bang_bang.BangBangController`; library studies only).

The modules are imported by name, not re-exported here: the PD's FMU bundles the PD, not the
oracle.
"""
