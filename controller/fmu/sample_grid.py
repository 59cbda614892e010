"""Where a host's communication steps fall on a sampled controller's grid.

A sampled controller with sample time T takes its samples at t_k = t_0 + k T (t_0: its first
communication point) and holds each command over one sample interval. A co-simulation host's
communication points are only a rounding of that grid:

- a host that accumulates ``t += h`` (OMSimulator, fmpy.ssp) drifts from k h by about
  k * eps * t / 10: 3.3e-13 s after 4000 steps of 1 ms, 7.3e-9 s after 6e5, 2.7e-7 s after 3.6e6
  (its sum is also what it passes on: step sizes ``fl(t + h) - t`` differ from h by an ulp of t);
- a host that ends the run at its stop time exactly shortens the last step to ``stop - t``.
  With the drifted sum just short of the stop time, that last step is the drift itself:
  OMSimulator's last step at ``--stopTime=4`` and a 1 ms step is 3.3e-13 s long.

:meth:`SampleGrid.classify` tells, for each ``fmi2DoStep(t, h)``, what the step is by where it
ends (t + h), against the controller's own grid:

- **a sample** if it ends within rounding of the next grid point t_(k+1): the inputs at t give
  the command held until t + h, as for a step of exactly T;
- **a rounding remainder** if it ends within rounding of t_k, the grid point the last sample
  already reaches (the step is then itself no longer than the rounding): no new sample is taken.
  The remainder lies inside the interval [t_(k-1), t_k] of the last sample, whose command it
  keeps: the outputs are held, the controller's state is unchanged, the next step of T from there
  is the next sample. A 3e-13 s step is thus not a sample: sampling there would plan a new
  command over 15 ms of horizon and apply it for 3e-13 s;
- **a mismatch** anywhere else (a step of 2 T, T / 2, 1.001 T, a gap in t): refused
  (:class:`GridMismatch`), as a controller that plans on T cannot serve another step.

"Within rounding" is ``STEP_TOLERANCE * T + k * eps * max(|t + h|, T)`` after k samples: a
relative 1e-6 of T (1 ns at 1 ms), plus a bound of the rounding a host accumulates over k
additions (each rounds by at most half an ulp of the sum; about ten times the drift seen),
capped at ``GRID_TOLERANCE_CAP * T`` so that a sample and a remainder are never confused and no
real mismatch passes. The cap, 1 % of T, is what the bound reaches after about 2 h at 1 kHz; the
drift of an accumulating host stays below it for about 10 h (0.6 % of T).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum

#: Relative tolerance of a communication step against the sample time (the rounding of a host
#: that computes each communication point afresh).
STEP_TOLERANCE = 1e-6
#: Largest rounding allowance, relative to the sample time.
GRID_TOLERANCE_CAP = 0.01
EPS = sys.float_info.epsilon


class StepKind(IntEnum):
    """What a communication step is for the sampled controller."""

    SAMPLE = 0      #: one sample: a new command, held until the end of the step
    REMAINDER = 1   #: a rounding remainder of the host's grid: no sample, the outputs are held


class GridMismatch(ValueError):
    """A communication step that does not fit the sample grid (the message says how)."""


@dataclass
class SampleGrid:
    """The grid t_0 + k T of a controller with sample time ``sample_time`` [s] and how far it
    has got (``samples`` taken since ``origin``, the first communication point)."""

    sample_time: float
    origin: float | None = None
    samples: int = 0
    #: the step kinds accepted by rounding that :meth:`step` has logged (once each)
    logged: set[StepKind] = field(default_factory=set)

    def tolerance(self, end: float) -> float:
        """How far [s] a step's end may lie from a grid point, after :attr:`samples` samples."""
        period = self.sample_time
        accumulated = self.samples * EPS * max(abs(end), period)
        return min(STEP_TOLERANCE * period + accumulated, GRID_TOLERANCE_CAP * period)

    def point(self, k: int) -> float:
        """Grid point t_k [s] (the origin once the first step has set it)."""
        return (self.origin or 0.0) + k * self.sample_time

    def classify(self, current_time: float, step_size: float) -> StepKind:
        """The step ``fmi2DoStep(current_time, step_size)``: a sample (counted) or a rounding
        remainder; :class:`GridMismatch` if it is neither (the grid is then unchanged)."""
        period = self.sample_time
        if not (math.isfinite(step_size) and step_size > 0.0):
            raise GridMismatch(f"communication step {step_size!r} s (allowed: > 0 s, equal to "
                               f"sample_time = {period!r} s)")
        if not math.isfinite(current_time):
            raise GridMismatch(f"communication point {current_time!r} s (allowed: finite)")
        if self.origin is None:
            self.origin = float(current_time)
        end = current_time + step_size
        tolerance = self.tolerance(end)
        if abs(end - self.point(self.samples + 1)) <= tolerance:
            self.samples += 1
            return StepKind.SAMPLE
        if abs(end - self.point(self.samples)) <= tolerance:
            return StepKind.REMAINDER
        raise GridMismatch(
            f"communication step {step_size!r} s from t = {current_time!r} s ends at {end!r} s, "
            f"off the sample grid (next sample point {self.point(self.samples + 1)!r} s, "
            f"tolerance {tolerance:.3g} s): the NMPC runs on its sample grid; set the master's "
            f"step to sample_time = {period!r} s")

    def step(self, current_time: float, step_size: float, log: Callable[[str], None]) -> StepKind:
        """:meth:`classify`, and the first step of each kind that only rounding makes fit (a
        sample whose step is not exactly the sample time, a remainder) logged with ``log`` (e.g.
        the slave's ``log_warning``): what a sampled controller FMU does at each
        ``fmi2DoStep``. :class:`GridMismatch` as :meth:`classify`."""
        kind = self.classify(current_time, step_size)
        rounded = kind == StepKind.REMAINDER or step_size != self.sample_time
        if rounded and kind not in self.logged:
            self.logged.add(kind)
            log(self.describe_remainder(current_time, step_size) if kind == StepKind.REMAINDER
                else self.describe_rounded_sample(current_time, step_size))
        return kind

    def describe_rounded_sample(self, current_time: float, step_size: float) -> str:
        """The log line for a sample whose step is not exactly the sample time (call it after
        :meth:`classify` has counted the sample)."""
        end = current_time + step_size
        return (f"communication step {step_size!r} s from t = {current_time!r} s differs from "
                f"sample_time = {self.sample_time!r} s by {step_size - self.sample_time:.3g} s "
                f"and ends {end - self.point(self.samples):.3g} s from the sample grid point "
                f"{self.point(self.samples)!r} s: the rounding of the host's communication "
                "time. Each step that ends within rounding of the next grid point t_0 + k * "
                "sample_time is one sample, as this one (logged once)")

    def describe_remainder(self, current_time: float, step_size: float) -> str:
        """The log line for a rounding remainder (after :meth:`classify`)."""
        return (f"communication step {step_size!r} s from t = {current_time!r} s ends within "
                f"rounding ({self.tolerance(current_time + step_size):.3g} s) of the sample grid "
                f"point {self.point(self.samples)!r} s that the last sample already reaches: a "
                "remainder of the host's rounded communication time, not a new sample. The "
                "command of the last sample stays applied and every output is held (logged "
                "once)")


__all__ = ["EPS", "GRID_TOLERANCE_CAP", "STEP_TOLERANCE", "GridMismatch", "SampleGrid", "StepKind"]
