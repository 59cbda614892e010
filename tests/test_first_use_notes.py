"""A first use that compiles says so (issue 15, item 15): the real-time solver's first compile
takes about 10-20 s, and a terminal that stays blank that long looks hung."""

from __future__ import annotations

from controller.nlp.formulation import Formulation, FormulationSettings
from controller.nlp.solvers import build_compiled_solver


def test_compiling_the_solver_prints_one_line_first_and_a_cached_one_nothing(tmp_path, monkeypatch,
                                                                             capfd):
    monkeypatch.setenv("TENDON_FORCE_NMPC_CACHE", str(tmp_path))
    formulation = Formulation(FormulationSettings(horizon_steps=2))   # small: a fast compile
    path = build_compiled_solver(formulation)
    err = capfd.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("note: compiling the NMPC's real-time solver") and str(tmp_path) in err[0]
    assert path.parent == tmp_path and path.is_file()
    assert build_compiled_solver(formulation) == path
    assert capfd.readouterr().err == ""
