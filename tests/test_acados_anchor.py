"""The optional acados anchor of the benchmarks (benchmarks/acados_anchor.py): where its venv
cannot be made, it is skipped with a message instead of failing the benchmark run."""

from __future__ import annotations

import numpy as np

from benchmarks import acados_anchor


def test_anchor_is_skipped_with_a_message_where_it_cannot_be_installed(tmp_path, monkeypatch,
                                                                        capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("TENDON_FORCE_NMPC_ACADOS_VENV", str(blocker / "venv"))
    python, why = acados_anchor.ensure_venv()
    assert python is None
    assert why.startswith("acados anchor skipped:") and str(blocker / "venv") in why
    result = acados_anchor.run(np.zeros((2, 5)), np.zeros(2), np.zeros(2), 1000.0)
    assert result == {"skipped": why}
    assert "acados anchor skipped" in capsys.readouterr().err
