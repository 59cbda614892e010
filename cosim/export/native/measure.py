"""Timing of the native FMUs: ``python -m cosim.export.native.measure [--duration S] [--out FILE]``.

1. The all-native closed loop (MtuLegPlantNative + TendonForceNmpcNative) through
   :class:`cosim.master.CoSimulation` (the fmpy master): wall time per 1 ms step, real-time factor,
   and the NMPC's own solve time (its ``solve_time`` output, measured in C around parameter
   packing, warm start and solve).
2. The same loop in a C host (``c/c_host_loop.c``, dlopen, no Python): time per loop step and per
   controller ``fmi2DoStep``.
3. The native plant alone through the fmpy master.

Not a benchmark suite (that is ``benchmarks/``): one run, printed and optionally written as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from fmpy import extract, read_model_description

from cosim.export.native import build_native_fmus
from cosim.export.native.build import (
    C_DIR,
    CC,
    CONTROLLER_ID,
    DEFAULT_DEST,
    PLANT_ID,
    fmi_headers_dir,
)
from fmu_src.statistics import median_p99_max

_SIGNALS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")


def master_loop(plant: Path, controller: Path, duration: float) -> dict:
    """The all-native loop through the fmpy master."""
    from cosim.master import CoSimulation

    with CoSimulation.from_fmus(plant, controller) as sim:
        result = sim.run(duration)
    c = result.columns
    steps = len(c["time"]) - 1
    return {"steps": steps, "wall_time_s": result.wall_time,
            "real_time_factor": result.real_time_factor,
            "loop_step_us_mean": result.wall_time / steps * 1e6,
            "solve_time_us": median_p99_max(c["solve_time"][:-1], 1e6),
            "deadline_misses": int(c["deadline_misses"][-1]),
            "peak_tendon_force_N": float(c["tendon_force"].max())}


def plant_alone(plant: Path, duration: float) -> dict:
    """The native plant alone through the fmpy master (excitation pulse train, no actuator)."""
    from cosim.master import CoSimulation

    with CoSimulation.from_fmus(plant, None) as sim:
        result = sim.run(duration)
    steps = len(result.columns["time"]) - 1
    return {"steps": steps, "wall_time_s": result.wall_time,
            "real_time_factor": result.real_time_factor,
            "loop_step_us_mean": result.wall_time / steps * 1e6}


def c_host_loop(plant: Path, controller: Path, duration: float, step: float = 1e-3) -> dict:
    """The all-native loop in the C host."""
    work = Path(tempfile.mkdtemp(prefix="c_host_"))
    exe = work / "c_host_loop"
    subprocess.run([CC, "-O2", "-std=c99", f"-I{fmi_headers_dir()}", str(C_DIR / "c_host_loop.c"),
                    "-o", str(exe), "-ldl"], check=True, capture_output=True, text=True)
    args = [str(exe)]
    vrs = {}
    for fmu in (plant, controller):
        md = read_model_description(str(fmu))
        library = (Path(extract(str(fmu), unzipdir=str(work / fmu.stem))) / "binaries" / "linux64"
                   / f"{md.coSimulation.modelIdentifier}.so")
        args += [str(library), md.guid]
        vrs[fmu.stem] = {v.name: v.valueReference for v in md.modelVariables}
    p, c = vrs[plant.stem], vrs[controller.stem]
    args += [str(int(round(duration / step))), repr(step)]
    args += [str(p[n]) for n in _SIGNALS] + [str(c[n]) for n in _SIGNALS]
    args += [str(p["actuator_force"]), str(c["actuator_force"]), str(c["solve_time"])]
    out = subprocess.run(args, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.export.native.measure",
                                     description="Time the native FMUs (master loop and C host).")
    parser.add_argument("--duration", type=float, default=4.0, help="simulated time [s]")
    parser.add_argument("--fmu-dir", type=Path, default=DEFAULT_DEST, help="native FMU folder")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--compare", action="store_true",
                        help="also time the pythonfmu pair (MtuLegPlant + TendonForceNmpc)")
    args = parser.parse_args(argv)
    paths = {p.stem: p for p in build_native_fmus(args.fmu_dir)}
    if CONTROLLER_ID not in paths:
        print("error: the native NMPC is not available", file=sys.stderr)
        return 1
    plant, controller = paths[PLANT_ID], paths[CONTROLLER_ID]
    results = {"master": master_loop(plant, controller, args.duration),
               "c_host": c_host_loop(plant, controller, args.duration),
               "plant_alone_master": plant_alone(plant, args.duration)}
    m, h, a = results["master"], results["c_host"], results["plant_alone_master"]
    print(f"fmpy master : {m['loop_step_us_mean']:8.1f} us per 1 ms step (RTF "
          f"{m['real_time_factor']:.1f}); NMPC solve median {m['solve_time_us']['median']:.1f} "
          f"p99 {m['solve_time_us']['p99']:.1f} max {m['solve_time_us']['max']:.1f} us; "
          f"deadline misses {m['deadline_misses']}; peak F_T {m['peak_tendon_force_N']:.2f} N")
    print(f"C host      : {h['loop_step_us']['median']:8.1f} us per step median (p99 "
          f"{h['loop_step_us']['p99']:.1f}, RTF {h['real_time_factor']:.1f}); controller doStep "
          f"median {h['controller_step_us']['median']:.1f} p99 {h['controller_step_us']['p99']:.1f} "
          f"us; peak F_T {h['peak_tendon_force_N']:.2f} N")
    print(f"plant alone : {a['loop_step_us_mean']:8.1f} us per 1 ms step through the fmpy master "
          f"(RTF {a['real_time_factor']:.1f})")
    if args.compare:
        from cosim.export.pythonfmu import build_controller_fmu, build_plant_fmu

        twin = master_loop(build_plant_fmu(args.fmu_dir), build_controller_fmu(args.fmu_dir),
                           args.duration)
        results["pythonfmu_master"] = twin
        print(f"pythonfmu   : {twin['loop_step_us_mean']:8.1f} us per 1 ms step (RTF "
              f"{twin['real_time_factor']:.1f}); NMPC solve median "
              f"{twin['solve_time_us']['median']:.1f} p99 {twin['solve_time_us']['p99']:.1f} us; "
              f"deadline misses {twin['deadline_misses']}; peak F_T "
              f"{twin['peak_tendon_force_N']:.2f} N")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
