"""Build small pythonfmu FMUs inside tests (a user's own controller or plant, to test swapping).

Each script gets a unique module name: pythonfmu FMUs share one interpreter per process, and
two FMUs whose scripts share a name collide in ``sys.modules``.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

PROPORTIONAL_CONTROLLER = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


class {class_name}(Fmi2Slave):
    """A user's proportional controller: F_ac = clip(gain (F_T - setpoint), 0, limit)."""

    author = "tests"
    description = "proportional tendon-force controller for the swap test"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tendon_force = 0.0
        self.actuator_force = 0.0
        self.gain = {gain!r}
        self.setpoint = {setpoint!r}
        self.limit = {limit!r}
        self.saturated_steps = 0
        self.saturated = False
        self.register_variable(Real("tendon_force", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_force", causality=Fmi2Causality.output))
        # non-Real outputs, as a user's FMU may have: the master records them too
        self.register_variable(Integer("saturated_steps", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("saturated", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete))
        for name in ("gain", "setpoint", "limit"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        command = self.gain * (self.tendon_force - self.setpoint)
        self.actuator_force = min(max(command, 0.0), self.limit)
        self.saturated = command >= self.limit
        self.saturated_steps += int(self.saturated)
        return True
'''

FIRST_ORDER_PLANT = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status


class {class_name}(Fmi2Slave):
    """A user's toy plant: dF/dt = (target - actuator_force - F) / tau (explicit Euler)."""

    author = "tests"
    description = "first-order toy plant for master tests"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.actuator_force = 0.0
        self.tendon_force = 0.0
        self.target = 1000.0
        self.tau = 0.05
        self.register_variable(Real("actuator_force", causality=Fmi2Causality.input))
        self.register_variable(Real("tendon_force", causality=Fmi2Causality.output))
        self.register_variable(Real("target", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("tau", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        if self.tau <= 0:
            self.log(f"tau = {{self.tau}} s must be > 0 (100 % of steps refused)", Fmi2Status.error)
            return False
        rate = (self.target - self.actuator_force - self.tendon_force) / self.tau
        self.tendon_force += step_size * rate
        return True
'''

RAISING_CONTROLLER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {class_name}(Fmi2Slave):
    """A user's plain pythonfmu controller whose do_step raises once t > {fail_time} s
    (PythonFMU reports that as fmi2Fatal, after releasing its references to the instance)."""

    author = "tests"
    description = "controller that raises in do_step"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tendon_force = 0.0
        self.actuator_force = 0.0
        self.register_variable(Real("tendon_force", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_force", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time > {fail_time!r}:
            raise RuntimeError("the user controller fails on purpose")
        self.actuator_force = 0.0
        return True
'''


def build_fmu(template: str, class_name: str, dest: Path, **values) -> Path:
    """Write the slave script (module name = class name, lower case) and build it into ``dest``."""
    from pythonfmu.builder import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    script = dest / f"{class_name.lower()}_slave.py"
    script.write_text(textwrap.dedent(template.format(class_name=class_name, **values)))
    return Path(FmuBuilder.build_FMU(script, dest=dest))


STATUS_CONTROLLER_SOURCE = Path(__file__).with_name("status_controller_fmu.c")

STATUS_CONTROLLER_XML = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{guid}"
    description="a user's native controller whose fmi2DoStep returns status {status} after {fail_time} s"
    generationTool="tests/fmu_factory.py" variableNamingConvention="structured">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true"/>
  <ModelVariables>
    <ScalarVariable name="tendon_force" valueReference="0" causality="input" variability="continuous">
      <Real start="0"/>
    </ScalarVariable>
    <ScalarVariable name="actuator_force" valueReference="1" causality="output" variability="continuous"
        initial="exact">
      <Real start="0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="2" dependencies=""/></Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def build_status_controller_fmu(dest: Path, status: int, name: str, fail_time: float = 0.5) -> Path:
    """``dest/NAME.fmu``: the native controller of ``status_controller_fmu.c`` whose doStep
    returns ``status`` (3 fmi2Error, 4 fmi2Fatal) after ``fail_time`` [s] (gcc needed)."""
    import shutil
    import subprocess
    import uuid
    import zipfile

    import fmpy

    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        import pytest

        pytest.skip("no C compiler for the native test controller")
    dest.mkdir(parents=True, exist_ok=True)
    library = dest / f"{name}.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    done = subprocess.run([compiler, "-O1", "-Wall", "-Werror", "-std=c11", "-shared", "-fPIC",
                           f"-I{headers}", f"-DFAIL_STATUS={int(status)}",
                           f"-DFAIL_TIME={float(fail_time)!r}", "-o", str(library),
                           str(STATUS_CONTROLLER_SOURCE)], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"compiling {STATUS_CONTROLLER_SOURCE.name} failed: {done.stderr}")
    fmu = dest / f"{name}.fmu"
    xml = STATUS_CONTROLLER_XML.format(name=name, guid=f"{{{uuid.uuid4()}}}", status=int(status),
                                       fail_time=fail_time)
    with zipfile.ZipFile(fmu, "w") as archive:
        archive.writestr("modelDescription.xml", xml)
        archive.write(library, f"binaries/linux64/{name}.so")
    library.unlink()
    return fmu
