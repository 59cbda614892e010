"""Long runs and memory: 60 s of hopping without drift or RSS growth, 200 instantiate/free
cycles of each FMU in one process, bit-identical repeated runs, and the co-simulation under
valgrind (no invalid read or write; the exit guard removes PythonFMU's exit use-after-free).

Every co-simulation runs in a subprocess: the figures (RSS, exit status, valgrind's report)
belong to a fresh process, and a crash is a signal exit code, not a dead pytest.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
THRESHOLD = 1500.0
#: Bound on the memory an instantiate/free cycle may keep (after 20 warm-up cycles) [kB].
#: PythonFMU 0.7.0 leaks per fmi2Instantiate (docs/background.md section 3): its
#: ``findClass`` executes the slave module again and the new class object (with its functions)
#: is never released: one class per instantiate stays alive, while the slave instances and the
#: NMPC objects are freed (counted with gc after 30 cycles: 0 instances, 0 NmpcController, 31
#: classes). Measured RSS growth on this machine: plant about 41 kB, controller 38..84 kB per
#: cycle (two runs); constructing and closing the NMPC 100 times in plain Python keeps < 1 kB per cycle, so
#: the growth is PythonFMU's, not the controller's. The bounds allow about 2x the measurement
#: (RSS is page-granular and allocator-dependent) and stay far below what leaking one instance
#: would cost (a live NMPC holds about 960 kB): a leaked instance per cycle fails the test.
#: Over 200 cycles that is 8 MB (plant) / 17 MB (controller): sweeps should reuse instances.
CYCLE_LEAK_BOUND_KB = {"MtuLegPlant": 96.0, "TendonForceNmpc": 192.0}


def rss_kb() -> int:
    """Resident set size of this process [kB]."""
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def python(code: str, *args: str, timeout: float = 900, env: dict | None = None,
           prefix: list[str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([*(prefix or []), sys.executable, "-c", code, *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def last_json(stdout: str) -> dict:
    return json.loads(next(line for line in reversed(stdout.splitlines())
                           if line.startswith("{")))


# ------------------------------------------------------------------------------------------------
# Long hopping run: drift and RSS
# ------------------------------------------------------------------------------------------------

LONG_RUN = """
import json, sys
from pathlib import Path
from cosim.master.cosimulation import CoSimulation
from tests.test_long_runs import rss_kb
folder, duration = Path(sys.argv[1]), float(sys.argv[2])
samples = []
def progress(k):
    if k % 5000 == 0:
        samples.append((k * 1e-3, rss_kb()))
with CoSimulation.from_fmus(folder / "MtuLegPlant.fmu", folder / "TendonForceNmpc.fmu",
                  {"solve_deadline": 0.0}) as loop:
    result = loop.run(duration, progress=progress)
cols = result.columns
print(json.dumps({"rss": samples, "time": cols["time"].tolist(),
                  "tendon_force": cols["tendon_force"].tolist(),
                  "excitation": cols["excitation"].tolist(),
                  "actuator_force": cols["actuator_force"][:-1].tolist(),
                  "status": cols["solver_status"][:-1].tolist(),
                  "rtf": result.real_time_factor}))
"""


def hop_peaks(force: np.ndarray, excitation: np.ndarray) -> np.ndarray:
    from fmu_src.hopping import hop_peaks as peaks

    return peaks(force, excitation)


def long_run(fmu_dir: Path, duration: float) -> dict:
    done = python(LONG_RUN, str(fmu_dir), str(duration))
    assert done.returncode == 0, done.stderr[-3000:]
    data = last_json(done.stdout)
    force = np.asarray(data["tendon_force"])
    actuator = np.asarray(data["actuator_force"])
    assert np.all(np.isfinite(force)) and np.all(np.isfinite(actuator))
    assert actuator.min() >= 0.0 and actuator.max() <= 1000.0
    assert max(data["status"]) == 0          # no fallback of any kind in a fault-free run
    data["peaks"] = hop_peaks(force, np.asarray(data["excitation"]))
    return data


def check_no_drift(peaks: np.ndarray) -> None:
    steady = peaks[1:]                         # the first hop starts from standing
    assert steady.max() <= 1.01 * THRESHOLD
    assert steady.max() - steady.min() < 2.0, steady
    # no trend: the last ten hops equal the first ten steady ones
    assert abs(steady[-10:].mean() - steady[:10].mean()) < 0.5


def test_hopping_for_10_s_is_periodic(fmu_dir):
    data = long_run(fmu_dir, 10.0)
    assert len(data["peaks"]) == 24
    check_no_drift(data["peaks"])


@pytest.mark.slow
def test_hopping_for_60_s_without_drift_or_memory_growth(fmu_dir):
    data = long_run(fmu_dir, 60.0)
    assert len(data["peaks"]) == 149
    check_no_drift(data["peaks"])
    rss = dict(data["rss"])
    # from 10 s on (solver, caches and the result arrays are allocated by then)
    growth_kb = rss[60.0] - rss[10.0]
    print(f"RSS at 10 s {rss[10.0]} kB, at 60 s {rss[60.0]} kB, growth {growth_kb} kB; "
          f"steady peaks {data['peaks'][1:].min():.3f}..{data['peaks'][1:].max():.3f} N; "
          f"RTF {data['rtf']:.2f}")
    assert growth_kb < 2048


# ------------------------------------------------------------------------------------------------
# 200 instantiate / free cycles per FMU
# ------------------------------------------------------------------------------------------------

def cycle_child(fmu_path: str, cycles: int) -> None:
    """Entry point of the subprocess: ``cycles`` x (instantiate, initialise, 10 steps,
    terminate, free) in one process; prints the RSS after 1, 20 and every cycle count."""
    from fmpy import extract

    from cosim.master import exit_guard
    from fmu_src import leg
    from fmu_src.leg import HoppingParameters
    from tests.fmu_stepping import SteppedFmu

    exit_guard.install()
    unzipdir = extract(fmu_path)
    params = HoppingParameters()
    standing = leg.fiber_state_to_force_state(leg.standing_state(params), params)
    rss = {}
    outputs = []
    for k in range(1, cycles + 1):
        fmu = SteppedFmu(fmu_path, f"i{k}", unzipdir=unzipdir, logging_on=False)
        plant = fmu.model_description.coSimulation.modelIdentifier == "MtuLegPlant"
        fmu.start(**({} if plant else {"solve_deadline": 0.0}))
        for step in range(10):
            if not plant:
                fmu.set(**dict(zip(("tendon_force", "mtu_length", "mtu_velocity", "activation",
                                    "excitation"), [*(float(v) for v in standing), 1.0],
                                   strict=True)))
            fmu.step(step * 1e-3, 1e-3)
        outputs.append(fmu.value("tendon_force" if plant else "actuator_force"))
        fmu.free()
        if k in (1, 20) or k % 20 == 0:
            rss[k] = rss_kb()
    print(json.dumps({"rss": rss, "distinct_outputs": len(set(outputs)),
                      "output": outputs[-1]}))


@pytest.mark.slow
@pytest.mark.parametrize("fmu_name", ["MtuLegPlant", "TendonForceNmpc"])
def test_instantiate_free_cycles(fmu_dir, fmu_name):
    cycles = 200
    done = python("import sys; from tests.test_long_runs import cycle_child; "
                  "cycle_child(sys.argv[1], int(sys.argv[2]))",
                  str(fmu_dir / f"{fmu_name}.fmu"), str(cycles))
    assert done.returncode == 0, done.stderr[-3000:]
    data = last_json(done.stdout)
    rss = {int(k): v for k, v in data["rss"].items()}
    assert data["distinct_outputs"] == 1         # every instance computes the same
    per_cycle = (rss[cycles] - rss[20]) / (cycles - 20)
    print(f"{fmu_name}: RSS after 1 cycle {rss[1]} kB, after 20 {rss[20]} kB, after {cycles} "
          f"{rss[cycles]} kB: {per_cycle:.1f} kB per instantiate/free cycle")
    assert per_cycle <= CYCLE_LEAK_BOUND_KB[fmu_name]


# ------------------------------------------------------------------------------------------------
# Determinism
# ------------------------------------------------------------------------------------------------

CSV_RUN = """
import sys
from pathlib import Path
from cosim.master.cosimulation import CoSimulation
folder = Path(sys.argv[1])
parameters = {"solve_deadline": 0.0}       # no deadline: results independent of machine load
with CoSimulation.from_fmus(folder / "MtuLegPlant.fmu", folder / "TendonForceNmpc.fmu", parameters) as loop:
    loop.run(float(sys.argv[3]), csv_path=Path(sys.argv[2]))
"""


def csv_without_wall_clock(path: Path) -> bytes:
    """The CSV's bytes with the solve_time column removed (a wall-clock measurement)."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    drop = header.index("solve_time")
    return "\n".join(",".join(v for i, v in enumerate(line.split(",")) if i != drop)
                     for line in lines).encode()


def test_repeated_runs_give_identical_csvs(fmu_dir, tmp_path):
    digests = set()
    for k in range(3):
        path = tmp_path / f"run{k}.csv"
        done = python(CSV_RUN, str(fmu_dir), str(path), "1.0")
        assert done.returncode == 0, done.stderr[-3000:]
        content = csv_without_wall_clock(path)
        assert content.count(b"\n") == 1001       # header + 1001 rows (t = 0 .. 1 s)
        digests.add(hashlib.sha256(content).hexdigest())
    assert len(digests) == 1


# ------------------------------------------------------------------------------------------------
# valgrind
# ------------------------------------------------------------------------------------------------

VALGRIND_RUN = """
import atexit, sys
from pathlib import Path
from cosim.master import exit_guard
from cosim.master.cosimulation import CoSimulation
if sys.argv[2] == "without-guard":
    atexit.unregister(exit_guard.reset_pythonfmu_states)
folder = Path(sys.argv[1])
with CoSimulation.from_fmus(folder / "MtuLegPlant.fmu", folder / "TendonForceNmpc.fmu",
                  {"solve_deadline": 0.0}) as loop:
    result = loop.run(0.02)
print("peak", max(result.columns["tendon_force"]))
"""

INVALID = re.compile(r"Invalid (read|write|free)|use of uninitialised|Mismatched free")


def valgrind(fmu_dir: Path, log: Path, mode: str) -> tuple[int, str]:
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    done = python(VALGRIND_RUN, str(fmu_dir), mode, timeout=1800,
                  env={"PYTHONMALLOC": "malloc"},
                  prefix=["valgrind", "--error-exitcode=99", f"--log-file={log}",
                          "--suppressions=" + str(ROOT / "tests" / "valgrind-python.supp")])
    return done.returncode, log.read_text()


@pytest.mark.slow
def test_cosimulation_under_valgrind_has_no_invalid_access(fmu_dir, tmp_path):
    rc, report = valgrind(fmu_dir, tmp_path / "guarded.log", "with-guard")
    errors = [line for line in report.splitlines() if INVALID.search(line)]
    assert not errors, "\n".join(errors[:20])
    summary = re.search(r"ERROR SUMMARY: (\d+) errors", report)
    assert summary and int(summary.group(1)) == 0, report[-3000:]
    assert rc == 0


@pytest.mark.slow
def test_without_the_exit_guard_valgrind_sees_the_use_after_free(fmu_dir, tmp_path):
    """The negative control: the check above can fail."""
    rc, report = valgrind(fmu_dir, tmp_path / "unguarded.log", "without-guard")
    assert "finalizePythonInterpreter" in report and INVALID.search(report), report[-3000:]
    assert rc == 99
