"""Mutation testing of the robust NMPC's C mechanisms (``controller/clib/csrc``), on demand.

mutmut mutates Python only; the mechanisms' arithmetic is C. This driver mutates a C source with
universalmutator (``mutate FILE c``, from the package index: the ``mutation`` extra), and for each
mutant (all, or a seeded random sample) writes it into a scratch copy of the repository, compiles
it (a mutant that does not compile is "invalid", not counted) and runs the mechanism's fast tests
(:data:`TESTS`) there with ``-x``: a test failure or a timeout kills it, otherwise it survives.
The scratch copy has its own compiled-code cache, so the project's cache is not touched.

    .venv/bin/pip install -e ".[test,mutation]"
    nice -n 15 .venv/bin/python tests/c_mutation.py [--sample N] [--seed S] [--out FILE] [SOURCE ...]
    nice -n 15 .venv/bin/python tests/c_mutation.py --survivors-of FILE --out AFTER [SOURCE ...]

SOURCE: file names in ``controller/clib/csrc`` (default: every one in :data:`TESTS`). The report
(``--out``, default ``results/c_mutation.json``) lists every survivor with its line, the original
and the mutated text; docs/testing.md lists and explains them. ``--survivors-of`` runs the
survivors of such a report again (after new tests), each checked to be the same mutation.

The report is rewritten (whole, atomically) after every mutant, with ``"complete": false`` until
the run ends, so a run stopped at a deadline (Ctrl-C, SIGTERM) keeps what it judged, and
``--resume`` goes on from such a report: the same sources, sample and seed, skipping every mutant
it has a verdict for.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CSRC = Path("controller/clib/csrc")
#: The fast tests of each mechanism's C source (its port's tests and its binding's).
TESTS = {
    "force_rate_offset.c": ["tests/test_force_rate_offset_c.py", "tests/test_estimation.py"],
    "force_velocity_slope.c": ["tests/test_force_velocity_slope_c.py",
                               "tests/test_slope_estimation.py"],
    "standing_calibration.c": ["tests/test_standing_calibration_c.py", "tests/test_estimation.py",
                               "tests/test_standing.py"],
    "measurement_noise.c": ["tests/test_standing_calibration_c.py", "tests/test_noise_sigma.py",
                            "tests/test_estimation.py"],
    "actuator_identification.c": ["tests/test_actuator_identification_c.py",
                                  "tests/test_actuator_identification.py"],
    "actuator_probe.c": ["tests/test_actuator_identification_c.py",
                         "tests/test_actuator_identification.py"],
    "excitation_forecast.c": ["tests/test_excitation_forecast_c.py", "tests/test_nmpc_actuator.py"],
    "hop_peak_feedback.c": ["tests/test_peak_feedback.py"],
}
#: A mutant's tests taking longer than this [s] (an endless loop) count as killed (--timeout).
TIMEOUT = 600.0


def tracked_files() -> list[str]:
    done = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    return done.stdout.splitlines()


def scratch_copy(target: Path) -> None:
    """The tracked files of the working tree (as they are now) into ``target``."""
    for name in tracked_files():
        source = ROOT / name
        if source.is_file():
            destination = target / name
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, destination)


def generate_mutants(source: Path, directory: Path) -> list[Path]:
    """universalmutator's mutants of ``source`` (C rules, no compile check: done per mutant)."""
    tool = shutil.which("mutate", path=str(Path(sys.executable).parent)) or shutil.which("mutate")
    if tool is None:
        raise SystemExit("error: universalmutator's `mutate` is not installed (allowed: "
                         "pip install -e \".[test,mutation]\")")
    directory.mkdir(parents=True, exist_ok=True)
    subprocess.run([tool, str(source), "c", "--noCheck", "--mutantDir", str(directory)],
                   cwd=directory, capture_output=True, text=True, check=True)
    return sorted(directory.glob(f"{source.stem}.mutant.*{source.suffix}"),
                  key=lambda p: int(p.name.split(".mutant.")[1].split(".")[0]))


def changed_line(original: list[str], mutant: list[str]) -> tuple[int, str, str]:
    """(line number, original text, mutated text) of the first line that differs."""
    for number, (before, after) in enumerate(zip(original, mutant, strict=False), start=1):
        if before != after:
            return number, before.strip(), after.strip()
    return len(original), "", ""


def compiles(tree: Path, name: str) -> bool:
    done = subprocess.run(["gcc", "-std=c99", "-fsyntax-only", f"-I{tree / CSRC}",
                           str(tree / CSRC / name)], capture_output=True, text=True)
    return done.returncode == 0


def run_tests(tree: Path, tests: list[str], environment: dict[str, str],
              timeout: float = TIMEOUT) -> str:
    """``killed`` or ``survived`` (a timeout [s] kills)."""
    try:
        done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-n", "0",
                               "-p", "no:cacheprovider", "-m", "not slow", *tests],
                              cwd=tree, env=environment, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return "killed"
    return "survived" if done.returncode == 0 else "killed"


def write_report(report: dict, path: Path) -> None:
    """``report`` into ``path`` whole or not at all (a stop mid-write keeps the previous one)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(report, indent=2) + "\n")
    os.replace(partial, path)


def read_report(option: str, path: Path, keys: tuple[str, ...]) -> dict:
    """The report written by --out at ``path``, with ``keys``; ValueError with the one line that
    names ``option``, the file and what is wrong."""
    try:
        report = json.loads(path.read_text())
        for key in keys:
            report[key]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{option} {path}: {error} (allowed: a report written by --out)") from None
    return report


def mutate_source(name: str, tree: Path, work: Path, sample: int | None, seed: int,
                  environment: dict[str, str], rerun: list[dict] | None = None,
                  timeout: float = TIMEOUT, judged: dict | None = None,
                  saved: Callable[[dict], None] = lambda result: None) -> dict:
    """Run the mutants of ``name`` (all, a seeded sample, or only ``rerun``: the survivors of an
    earlier report, each checked to be the same mutation of the same source). ``judged``: this
    file's entry of a stopped report (``--resume``), whose verdicts are kept and not run again;
    ``saved`` gets the result so far after every mutant."""
    source = tree / CSRC / name
    original_text = source.read_text()
    original = original_text.splitlines()
    digest = hashlib.sha256(original_text.encode()).hexdigest()
    if judged is not None and judged.get("source_sha256") != digest:
        raise SystemExit(f"error: --resume: the report's {name} is another source (allowed: a "
                         "report of the same source)")
    mutants = generate_mutants(source, work / "mutants" / name)
    chosen = mutants if sample is None or sample >= len(mutants) else sorted(
        random.Random(seed).sample(mutants, sample), key=mutants.index)
    if rerun is not None:
        by_name = {m.name: m for m in mutants}
        chosen = []
        for old in rerun:
            mutant = by_name.get(old["mutant"])
            if mutant is None or changed_line(original, mutant.read_text().splitlines()) != (
                    old["line"], old["original"], old["mutated"]):
                raise SystemExit(f"error: {name} {old['mutant']} is not the mutant of the "
                                 "report (allowed: a report of the same source)")
            chosen.append(mutant)
    verdicts: dict[str, str] = dict((judged or {}).get("verdicts", {}))
    survivors = list((judged or {}).get("survivors", []))
    started = time.monotonic()
    # the unmutated run also fills the scratch's cold solver cache: it may take longer than a
    # mutant's run, so it has at least the default allowance
    baseline_timeout = max(timeout, TIMEOUT)
    if any(m.name not in verdicts for m in chosen) and run_tests(
            tree, TESTS[name], environment, baseline_timeout) != "survived":
        if time.monotonic() - started >= baseline_timeout:   # a loaded machine
            raise SystemExit(f"error: the tests of {name} on the unmutated sources took longer "
                             f"than {baseline_timeout:g} s (allowed: a machine they finish on)")
        raise SystemExit(f"error: the tests of {name} fail on the unmutated sources in the "
                         "scratch copy (allowed: a tree whose tests pass)")

    def result() -> dict:
        counts = {"generated": len(mutants), "chosen": len(chosen),
                  **{v: sum(1 for x in verdicts.values() if x == v)
                     for v in ("invalid", "killed", "survived")}}
        checked = counts["killed"] + counts["survived"]
        return {"source_sha256": digest, **counts, "run": checked,
                "score": counts["killed"] / checked if checked else None,
                "verdicts": verdicts, "survivors": survivors}

    try:
        for mutant in chosen:
            if mutant.name in verdicts:
                continue
            text = mutant.read_text()
            source.write_text(text)
            if not compiles(tree, name):
                verdicts[mutant.name] = "invalid"
            else:
                verdicts[mutant.name] = run_tests(tree, TESTS[name], environment, timeout)
                if verdicts[mutant.name] == "survived":
                    line, before, after = changed_line(original, text.splitlines())
                    survivors.append({"mutant": mutant.name, "line": line, "original": before,
                                      "mutated": after})
                print(f"{name} {mutant.name}: {verdicts[mutant.name]}", flush=True)
            saved(result())
    finally:
        source.write_text(original_text)
    return result()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sources", nargs="*", default=sorted(TESTS),
                        help="C files of controller/clib/csrc (default: all with tests)")
    parser.add_argument("--sample", type=int, default=None,
                        help="mutants per file, drawn at random (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    parser.add_argument("--out", type=Path, default=Path("results/c_mutation.json"),
                        help="JSON report (default results/c_mutation.json)")
    parser.add_argument("--timeout", type=float, default=TIMEOUT,
                        help=f"seconds after which a mutant's tests count as an endless loop, "
                             f"killed (default {TIMEOUT:g})")
    parser.add_argument("--survivors-of", type=Path, default=None, metavar="REPORT",
                        help="run only the survivors of an earlier report (--out) again")
    parser.add_argument("--resume", type=Path, default=None, metavar="REPORT",
                        help="go on from a stopped run's report (the same sources, sample, seed)")
    args = parser.parse_args(argv)
    rerun: dict[str, list[dict]] | None = None
    if args.resume is not None and args.survivors_of is not None:
        print("error: --resume with --survivors-of (allowed: one of them)", file=sys.stderr)
        return 2
    resumed: dict = {}
    try:
        if args.resume is not None:
            stopped = read_report("--resume", args.resume, ("files", "sample", "seed"))
            if (stopped["sample"], stopped["seed"]) != (args.sample, args.seed):
                raise ValueError(f"--resume {args.resume}: sample {stopped['sample']} seed "
                                 f"{stopped['seed']} (allowed: this run's, --sample "
                                 f"{args.sample} --seed {args.seed})")
            resumed = stopped["files"]
        if args.survivors_of is not None:
            earlier = read_report("--survivors-of", args.survivors_of, ("files",))["files"]
            rerun = {name: earlier[name]["survivors"] for name in args.sources if name in earlier}
    except ValueError as refused:
        print(f"error: {refused}", file=sys.stderr)
        return 2
    unknown = [s for s in args.sources if s not in TESTS]
    if unknown:
        print(f"error: sources {unknown} (allowed: {', '.join(sorted(TESTS))})", file=sys.stderr)
        return 2
    if not args.timeout > 0.0:
        print(f"error: --timeout {args.timeout} s (allowed: > 0)", file=sys.stderr)
        return 2
    if args.sample is not None and args.sample < 1:
        print(f"error: --sample {args.sample} (allowed: >= 1)", file=sys.stderr)
        return 2
    report: dict = {"tool": "universalmutator (mutate FILE c)", "sample": args.sample,
                    "seed": args.seed, "timeout_s": args.timeout, "survivors_of": None if rerun is None
                    else str(args.survivors_of), "complete": False, "files": {}}
    start = time.monotonic()

    def saved(name: str, result: dict) -> None:
        report["files"][name] = result
        report["wall_time_s"] = time.monotonic() - start
        write_report(report, args.out)

    # SIGTERM unwinds like Ctrl-C: the scratch source is restored, the scratch folder removed,
    # and the report keeps every verdict so far
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    with tempfile.TemporaryDirectory(prefix="c-mutation-") as tmp:
        work = Path(tmp)
        tree = work / "tree"
        scratch_copy(tree)
        environment = dict(os.environ, TENDON_FORCE_NMPC_CACHE=str(work / "cache"),
                           PYTHONPATH=str(tree))
        for name in args.sources:
            if rerun is not None and name not in rerun:
                continue
            saved(name, mutate_source(name, tree, work, args.sample, args.seed, environment,
                                      None if rerun is None else rerun[name], args.timeout,
                                      resumed.get(name), functools.partial(saved, name)))
    report["complete"] = True
    report["wall_time_s"] = time.monotonic() - start   # this run's (not a resumed one's before)
    write_report(report, args.out)
    for name, r in report["files"].items():
        score = "-" if r["score"] is None else f"{r['score']:.3f}"
        print(f"{name}: {r['generated']} generated, {r['chosen']} chosen, {r['invalid']} invalid, "
              f"{r['killed']} killed, {r['survived']} survived, score {score}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
