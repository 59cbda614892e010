"""The NLP and its solvers: what the NMPC solves each sample, and how.

Public face:

- :mod:`controller.nlp.formulation`: the multiple-shooting NLP of paper eq. 8
  (:class:`~controller.nlp.formulation.Formulation`), its structural settings
  (:class:`~controller.nlp.formulation.FormulationSettings`) and run-time parameters
  (:class:`~controller.nlp.formulation.RuntimeParameters`), the measurement's names and ranges.
- :mod:`controller.nlp.solvers`: the solver back-ends (``rti``, ``ipopt``:
  :func:`~controller.nlp.solvers.make_backend`).
- :mod:`controller.nlp.condensing`: the condensed real-time iteration (its C driver in
  ``csrc/``); :mod:`controller.nlp.dense_qp`: the binding of the project's dense QP solver
  (``csrc/dense_qp.c``); :mod:`controller.nlp.nmpc_core`: the binding of the NMPC's
  per-sample logic (``csrc/nmpc_core.c``: the measurement check, the prediction over a delay,
  the contact gate, the parameter packing, warm and cold start, the solve through the nlpsol
  ABI, the plan, the fallback, rate limit, clipping, the commands in flight, the lag model's
  applied force, the counters), which the native controller FMU compiles too.

Nothing here knows the controller object, an estimator or an FMU. The modules are imported by
name, not re-exported here: an FMU bundles only the modules its slave imports.
"""
