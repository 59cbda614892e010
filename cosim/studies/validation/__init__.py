"""The model validation study (paper Section III.A): closed-form contraction models against the
CEINMS-style and De Groote reference models on a dynamometer task and on real gait recordings.

Entry points: :func:`cosim.studies.validation.study.run_validation` and the command
``python -m cosim validate`` (:mod:`cosim.studies.validation.command`).
"""
