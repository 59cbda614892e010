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


def build_fmu(template: str, class_name: str, dest: Path, **values) -> Path:
    """Write the slave script (module name = class name, lower case) and build it into ``dest``."""
    from pythonfmu.builder import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    script = dest / f"{class_name.lower()}_slave.py"
    script.write_text(textwrap.dedent(template.format(class_name=class_name, **values)))
    return Path(FmuBuilder.build_FMU(script, dest=dest))
