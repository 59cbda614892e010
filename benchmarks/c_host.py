"""The all-native closed loop in a plain C host (``benchmarks/c/c_host_loop.c``: dlopen, no
Python): time per loop step and per controller ``fmi2DoStep``, and the NMPC's ``solve_time``."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

from fmpy import extract, read_model_description

from cosim.export.native.build import CC, fmi_headers_dir

SOURCE = Path(__file__).resolve().parent / "c" / "c_host_loop.c"
_SIGNALS = ("tendon_force", "mtu_length", "mtu_velocity", "activation", "excitation")


def c_host_loop(plant: Path, controller: Path, duration: float, step: float = 1e-3) -> dict:
    """Run ``plant`` and ``controller`` (native FMUs) for ``duration`` [s] at ``step`` [s] in the
    C host; its JSON figures (``loop_step_us``, ``controller_step_us``, ``real_time_factor``,
    ``peak_tendon_force_N``, ...)."""
    with tempfile.TemporaryDirectory(prefix="c_host_") as folder:
        work = Path(folder)
        exe = work / "c_host_loop"
        subprocess.run([CC, "-O2", "-std=c99", f"-I{fmi_headers_dir()}", str(SOURCE), "-o",
                        str(exe), "-ldl"], check=True, capture_output=True, text=True)
        args = [str(exe)]
        vrs = {}
        for fmu in (plant, controller):
            md = read_model_description(str(fmu))
            library = (Path(extract(str(fmu), unzipdir=str(work / fmu.stem))) / "binaries"
                       / "linux64" / f"{md.coSimulation.modelIdentifier}.so")
            args += [str(library), md.guid]
            vrs[fmu.stem] = {v.name: v.valueReference for v in md.modelVariables}
        p, c = vrs[plant.stem], vrs[controller.stem]
        args += [str(int(round(duration / step))), repr(step)]
        args += [str(p[n]) for n in _SIGNALS] + [str(c[n]) for n in _SIGNALS]
        args += [str(p["actuator_force"]), str(c["actuator_force"]), str(c["solve_time"])]
        out = subprocess.run(args, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)
