"""``tests/c_mutation.py``'s report and its refusals, without running a mutant: the report is
written whole (a stop mid-write keeps the previous one), and a report to resume from that is not
this run's (another seed or sample, unreadable, or given with --survivors-of) is refused by one
line and exit status 2 before any work starts (docs/testing.md, "C mechanisms")."""

from __future__ import annotations

import json

import pytest

from tests.c_mutation import main, write_report


def test_the_report_is_replaced_whole_and_leaves_no_partial_file(tmp_path):
    out = tmp_path / "report.json"
    write_report({"complete": False, "files": {}}, out)
    write_report({"complete": True, "files": {"a.c": {"killed": 1}}}, out)
    assert json.loads(out.read_text()) == {"complete": True, "files": {"a.c": {"killed": 1}}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


@pytest.mark.parametrize(("report", "arguments", "message"), [
    ({"sample": 25, "seed": 28, "files": {}}, ["--sample", "25", "--seed", "27"],
     "sample 25 seed 28 (allowed: this run's, --sample 25 --seed 27)"),
    ({"sample": None, "seed": 0, "files": {}}, ["--sample", "25"],
     "sample None seed 0 (allowed: this run's, --sample 25 --seed 0)"),
    ({"seed": 28, "files": {}}, [], "'sample' (allowed: a report written by --out)"),
])
def test_a_report_of_another_run_is_refused_for_resume(tmp_path, capsys, report, arguments,
                                                       message):
    stopped = tmp_path / "stopped.json"
    stopped.write_text(json.dumps(report))
    out = tmp_path / "out.json"
    assert main(["--resume", str(stopped), "--out", str(out), *arguments]) == 2
    assert capsys.readouterr().err == f"error: --resume {stopped}: {message}\n"
    assert not out.exists()


def test_resume_and_survivors_of_together_are_refused(tmp_path, capsys):
    report = tmp_path / "r.json"
    report.write_text("{}")
    assert main(["--resume", str(report), "--survivors-of", str(report)]) == 2
    assert capsys.readouterr().err == "error: --resume with --survivors-of (allowed: one of them)\n"


def test_an_unreadable_report_is_refused_for_resume(tmp_path, capsys):
    missing = tmp_path / "missing.json"
    assert main(["--resume", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --resume {missing}: ") and "No such file" in err
    assert err.endswith("(allowed: a report written by --out)\n") and err.count("\n") == 1
