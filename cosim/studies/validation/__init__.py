"""The model validation study (paper Section III.A): closed-form contraction models against the
CEINMS-style and De Groote reference models on a dynamometer task and on real gait recordings.

Entry points: :func:`run_validation` and the CLI function :func:`main` (``python -m cosim validate``).
"""

from __future__ import annotations


def run_validation(*args, **kwargs):
    """See :func:`cosim.studies.validation.study.run_validation` (imported lazily: it pulls in CasADi)."""
    from cosim.studies.validation.study import run_validation as run

    return run(*args, **kwargs)


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim validate [--data DIR] [--out DIR] [--quick] ...``; returns the exit code."""
    from cosim.studies.validation.cli import main as cli_main

    return cli_main(argv)


__all__ = ["main", "run_validation"]
