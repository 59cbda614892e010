"""The co-simulation engine: the system description, FMU components and the stepping loop.

- :mod:`cosim.master.system`: :func:`describe_system`, the one description of FMUs, connections
  and start values that our master, the SSP export and the other masters' runners consume;
- :mod:`cosim.master.fmu`: one FMU instance (typed access by name, log routing, FMI state machine);
- :mod:`cosim.master.cosimulation`: :class:`CoSimulation`, the loop and its hooks;
- :mod:`cosim.master.noise`: ``MeasurementNoise``, sensor noise as a ``to_controller`` hook of
  either closed loop (imported from there: it needs the controller's measurement names, which
  the engine itself does not);
- :mod:`cosim.master.interrupts`: Ctrl-C outside FMU code; :mod:`cosim.master.exit_guard`:
  PythonFMU's exit crash in Python hosts.
"""

from cosim.master.cosimulation import ORDERS, CoSimulation, RunResult
from cosim.master.errors import Interrupted, MasterError
from cosim.master.fmu import FmuComponent, LogRecord
from cosim.master.system import CONTROLLER, PLANT, System, describe_system, typed_value

__all__ = ["CONTROLLER", "ORDERS", "PLANT", "CoSimulation", "FmuComponent", "Interrupted",
           "LogRecord", "MasterError", "RunResult", "System", "describe_system", "typed_value"]
