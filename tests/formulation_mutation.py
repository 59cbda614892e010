"""Mutation testing of the NLP formulation (``controller/nlp/formulation.py``) with mutmut, on demand.

mutmut reads one ``[tool.mutmut]`` table, whose selection serves the plant modules
(docs/testing.md). The formulation needs another: most tests that build an NMPC compile its
real-time solver, and every mutant of the NLP changes its expression graph, so each would compile
its own (10-20 s). This driver runs mutmut in a scratch copy of the tracked files whose
``[tool.mutmut]`` mutates the formulation only, against the selection of the repository's
``[tool.mutmut]`` keys ``formulation_test_selection`` (tests that evaluate the NLP with CasADi's
virtual machine and IPOPT) minus ``formulation_deselect`` (the tests there that compile a
solver): nothing is compiled per mutant. Every line is mutated (``mutate_only_covered_lines = false``), so two
runs with different selections (``--drop``: the before figure) see the same mutants.

    .venv/bin/pip install -e ".[test,mutation]"
    nice -n 15 .venv/bin/python tests/formulation_mutation.py [--sample N] [--seed S] \\
        [--drop TESTFILE ...] [--max-children K] [--work DIR] [--out FILE]

``--sample N`` runs N mutants drawn with the seed from the sorted list of every mutant of the
file (the same seed gives the same names), default all. ``--work DIR`` keeps the scratch copy
(``cd DIR && mutmut show NAME`` prints a mutant's diff); default a temporary directory. The
report (``--out``, default ``results/formulation_mutation.json``) has the counts by status, the
score (killed + timeout) / (all run, "no tests" included: a mutant no selected test reaches is
not killed) and the survivors' names.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomllib

# the scratch copy of the tracked files: the C driver's (this script's folder is on sys.path)
from c_mutation import scratch_copy

ROOT = Path(__file__).resolve().parents[1]
TARGET = "controller/nlp/formulation.py"
MODULE = "controller.nlp.formulation"
#: The mutant of the first, generating run.
FIRST = f"{MODULE}.xǁFormulationǁcontrols__mutmut_1"


def toml_list(values: list[str]) -> str:
    return "[" + ", ".join(json.dumps(v) for v in values) + "]"


def formulation_table(config: dict, drop: list[str]) -> str:
    """The scratch copy's ``[tool.mutmut]``: the formulation only, every line, its selection."""
    deselect = [arg for test in config["formulation_deselect"] for arg in ("--deselect", test)]
    selection = [t for t in config["formulation_test_selection"] if t not in drop]
    return ("[tool.mutmut]\n"
            f"source_paths = {toml_list(config['source_paths'])}\n"
            f"only_mutate = {toml_list([TARGET])}\n"
            f"pytest_add_cli_args = {toml_list(config['pytest_add_cli_args'] + deselect)}\n"
            "mutate_only_covered_lines = false\n"
            f"pytest_add_cli_args_test_selection = {toml_list(selection)}\n")


def write_config(tree: Path, drop: list[str]) -> None:
    """Replace the copy's ``[tool.mutmut]`` table with :func:`formulation_table`."""
    path = tree / "pyproject.toml"
    text = path.read_text()
    config = tomllib.loads(text)["tool"]["mutmut"]
    unknown = [d for d in drop if d not in config["formulation_test_selection"]]
    if unknown:
        raise SystemExit(f"error: --drop {' '.join(unknown)} (allowed: files of "
                         f"formulation_test_selection: {' '.join(config['formulation_test_selection'])})")
    start = text.index("[tool.mutmut]\n")
    end = text.find("\n[", start + 1)
    end = len(text) if end < 0 else end + 1
    path.write_text(text[:start] + formulation_table(config, drop) + "\n" + text[end:])


def mutmut(tree: Path, args: list[str], environment: dict[str, str]) -> None:
    tool = shutil.which("mutmut", path=str(Path(sys.executable).parent)) or shutil.which("mutmut")
    if tool is None:
        raise SystemExit("error: mutmut is not installed (allowed: pip install -e "
                         "\".[test,mutation]\")")
    done = subprocess.run([tool, *args], cwd=tree, env=environment)
    if done.returncode != 0:
        raise SystemExit(f"error: mutmut {' '.join(args[:3])} ... exited with {done.returncode}")


def exit_codes(tree: Path) -> dict[str, int | None]:
    """mutmut's recorded exit code of every mutant of the formulation, by name."""
    meta = tree / "mutants" / (TARGET + ".meta")
    return json.loads(meta.read_text())["exit_code_by_key"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sample", type=int, default=None,
                        help="mutants drawn at random (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    parser.add_argument("--drop", nargs="*", default=[],
                        help="test files left out of the selection (the before figure)")
    parser.add_argument("--max-children", type=int, default=1, help="mutmut workers (default 1)")
    parser.add_argument("--work", type=Path, default=None,
                        help="scratch directory to keep (default: a temporary one)")
    parser.add_argument("--out", type=Path, default=Path("results/formulation_mutation.json"),
                        help="JSON report (default results/formulation_mutation.json)")
    args = parser.parse_args(argv)
    if args.sample is not None and args.sample < 1:
        print(f"error: --sample {args.sample} (allowed: >= 1)", file=sys.stderr)
        return 2
    if args.max_children < 1:
        print(f"error: --max-children {args.max_children} (allowed: >= 1)", file=sys.stderr)
        return 2
    if args.work is not None and args.work.exists() and any(args.work.iterdir()):
        print(f"error: --work {args.work} is not empty (allowed: a new or empty directory)",
              file=sys.stderr)
        return 2
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="formulation-mutation-") as tmp:
        work = args.work.resolve() if args.work is not None else Path(tmp)
        tree = work / "tree"
        scratch_copy(tree)
        write_config(tree, args.drop)
        environment = dict(os.environ, TENDON_FORCE_NMPC_CACHE=str(work / "cache"),
                           XDG_CACHE_HOME=str(work / "xdg"))
        # generate every mutant and record which test calls which function (mutmut refuses a
        # name that matches nothing: one cheap mutant, run again below if drawn)
        mutmut(tree, ["run", "--max-children", "1", FIRST], environment)
        names = sorted(exit_codes(tree))
        chosen = names if args.sample is None or args.sample >= len(names) else sorted(
            random.Random(args.seed).sample(names, args.sample))
        mutmut(tree, ["run", "--max-children", str(args.max_children), *chosen], environment)
        from mutmut.stats import status_by_exit_code

        codes = exit_codes(tree)
        status = {name: status_by_exit_code[codes[name]] for name in chosen}
        counts: dict[str, int] = {}
        for value in status.values():
            counts[value] = counts.get(value, 0) + 1
        killed = counts.get("killed", 0) + counts.get("timeout", 0)
        report = {"tool": "mutmut", "file": TARGET, "generated": len(names),
                  "sample": args.sample, "seed": args.seed, "run": len(chosen),
                  "dropped": args.drop, "counts": counts,
                  "score": killed / len(chosen) if chosen else float("nan"),
                  "not_killed": sorted(n for n, s in status.items()
                                       if s not in ("killed", "timeout")),
                  "status": status, "wall_time_s": time.monotonic() - start}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{TARGET}: {len(names)} mutants, {len(chosen)} run, "
          + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
          + f", score {report['score']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
