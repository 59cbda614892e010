"""Online identification of the exoskeleton actuator's lag and transport delay from what the
controller measures, without a force sensor.

Why: an NMPC that believes its actuator ideal while the real one lags 20-30 ms saturates its
command, and the force it asked for arrives after the peak, while the MTU shortens: it pumps
energy into the bounce and raises the next peak above the unassisted one (docs/actuator.md).
An NMPC that knows the lag plans through it (the actuator-aware structure holds the threshold
with every lag it is told). So the robust NMPC finds out.

The measurement carries the applied force. The hopping leg's equation of motion (paper eq. 6,
:func:`fmu_src.leg.mtu_acceleration`) involves no muscle model:

    d2L_MT/dt2 = -(g / W) (F_T + F_ac - W),

so over a window of ``M`` samples of T_s the mean applied force is, from the measured tendon
force and MTU velocity alone (the trapezoidal rule on F_T),

    mean F_ac = W - mean F_T - (W / g) (V_k - V_k-M) / (M T_s).

That holds for every contraction model and every muscle parameter of the plant (the muscle only
decides F_T, which is measured); it needs the body weight, which the controller already has.
A window of several samples keeps a noisy velocity's derivative in check.

:class:`ActuatorIdentifier` runs a bank of candidate actuators, each a first-order lag tau
behind the commands that acted on the plant, delayed by d more samples (the grids
:attr:`IdentifierSettings.time_constants` x :attr:`IdentifierSettings.delays`), each predicting
that windowed mean with the lag's closed-form solution over every held sample
(:func:`fmu_src.actuator.lag_response`, its exact sample mean). The squared differences between
the reconstruction and each candidate's prediction are summed with exponential forgetting. A
candidate replaces the told actuator only on evidence: the told actuator's squared-error sum
above :attr:`IdentifierSettings.min_squared_error` (a push has to have been seen) and the
candidate's sum at most :attr:`IdentifierSettings.evidence_ratio` of the told one's (noise adds to
every candidate alike, so it cannot pass that test). While the
commands stay constant every candidate predicts the same and nothing is learnt, which is right.

With noisy measurements (:meth:`ActuatorIdentifier.set_measurement_noise`, the standing
calibration's noise of F_T and V_MT, sigma_F and sigma_V) the reconstruction's own noise is

    sigma_r^2(M) = sigma_F^2 (M - 1/2) / M^2 + 2 (W / g)^2 sigma_V^2 / (M T_s)^2

(the trapezoidal mean of F_T, the velocity difference over M samples): the window becomes the
shortest M from :attr:`IdentifierSettings.window` up to :attr:`IdentifierSettings.max_window`
with sigma_r <= :attr:`IdentifierSettings.reconstruction_noise`, and the decision sees each
squared-error sum less its expected noise part sigma_r^2 x the forgetting weight, and takes a
candidate only if the told actuator's sum exceeds its sum by at least
:attr:`IdentifierSettings.significance` x M sigma_r^2 (M overlapping windows share their noise).
Exact measurements: sigma_r = 0 and the tests above unchanged. Plain arithmetic on the
candidates' arrays.

:class:`ActuatorAdaptation` is what the robust NMPC does with it
(:class:`controller.configurations.robust.EstimatingNmpc`): it keeps the actuator-aware NMPC (lag state,
38 ms horizon, periodic excitation forecast) compiled beside the one it starts with, feeds its
forecast, and hands over to it, with the identified lag and delay as its inner model's actuator,
the commands in flight, the applied force the identified actuator has now and the estimates, as
soon as the identifier concludes. Later conclusions update that actuator while no command is
out (a new inner model is a cold start of the solver: not in the middle of a push).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from fmu_src.actuator import ActuatorParameters
from fmu_src.checks import require_in_range

if TYPE_CHECKING:   # the adaptation's collaborators (no import at run time: no cycle)
    from controller.estimation.offset import ForceRateOffsetEstimator
    from controller.nmpc import NmpcController
    from fmu_src.leg import HoppingParameters


@dataclass(frozen=True)
class IdentifierSettings:
    """Tuning of :class:`ActuatorIdentifier`.

    Attributes:
        time_constants: the candidate lags [s] (0 = ideal).
        delays: the candidate transport delays beyond the told one [samples].
        window: samples over which the applied force is reconstructed.
        memory: time constant of the forgetting of the squared errors [s].
        min_squared_error: the told actuator's squared-error sum [N^2] below which nothing is
            concluded (the default: 30 N of error over 50 samples).
        evidence_ratio: the largest ratio of a candidate's squared-error sum to the told
            actuator's for it to be taken.
        max_window: the longest window noisy measurements may need [samples].
        reconstruction_noise: the reconstruction's noise the window is lengthened to [N].
        significance: with noise, the told actuator's squared-error sum must exceed a
            candidate's by this many times M sigma_r^2 [1] (module docstring).
    """

    time_constants: tuple[float, ...] = (0.0, 0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.015, 0.0175,
                                         0.02, 0.0225, 0.025, 0.0275, 0.03, 0.035, 0.04, 0.05,
                                         0.06, 0.08, 0.1)
    delays: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    window: int = 5
    memory: float = 0.5
    min_squared_error: float = 4.5e4
    evidence_ratio: float = 0.25
    max_window: int = 50
    reconstruction_noise: float = 30.0
    significance: float = 5.0

    def __post_init__(self) -> None:
        if not self.time_constants or any(not (math.isfinite(t) and 0.0 <= t <= 1.0)
                                          for t in self.time_constants):
            raise ValueError(f"time_constants = {self.time_constants!r} (allowed: a non-empty "
                             "tuple of values in [0, 1] s)")
        if not self.delays or any(int(d) != d or not 0 <= d <= 100 for d in self.delays):
            raise ValueError(f"delays = {self.delays!r} (allowed: a non-empty tuple of whole "
                             "numbers of samples in [0, 100])")
        require_in_range("window", self.window, 1, 1000)
        require_in_range("memory", self.memory, 0.0, 100.0, low_inclusive=False)
        require_in_range("min_squared_error", self.min_squared_error, 0.0, 1e12)
        require_in_range("evidence_ratio", self.evidence_ratio, 0.0, 1.0, low_inclusive=False)
        require_in_range("max_window", self.max_window, self.window, 1000)
        require_in_range("reconstruction_noise", self.reconstruction_noise, 0.0, 1e6, "N")
        require_in_range("significance", self.significance, 0.0, 1e6, low_inclusive=True)


@dataclass(frozen=True)
class IdentifiedActuator:
    """An actuator of the bank: its lag [s] and its delay beyond the told one [samples]."""

    time_constant: float
    delay_steps: int


class ActuatorIdentifier:
    """The actuator's lag and delay, identified from the measured tendon force and MTU velocity
    (module docstring).

    Args:
        sample_time: T_s [s], the controller's sample time.
        body_weight: W [N] of the inner model.
        gravity: g [m/s^2] of the inner model.
        told_time_constant: the lag the controller is told [s] (the prior: kept until the
            evidence says otherwise; it joins the candidates if it is not one).
        settings: the tuning.

    Per sample, :meth:`update` with the new measurement, then :meth:`record` with the command
    that acts on the plant over the coming sample (after the controller's own known delays).
    """

    def __init__(self, sample_time: float, body_weight: float, gravity: float,
                 told_time_constant: float = 0.0,
                 settings: IdentifierSettings | None = None) -> None:
        self.settings = s = settings or IdentifierSettings()
        require_in_range("sample_time", sample_time, 0.0, 1.0, low_inclusive=False)
        require_in_range("body_weight", body_weight, 0.0, 1e5, low_inclusive=False)
        require_in_range("gravity", gravity, 0.0, 100.0, low_inclusive=False)
        self.sample_time = float(sample_time)
        self.body_weight = float(body_weight)
        self.gravity = float(gravity)
        taus = sorted(set(s.time_constants) | {float(told_time_constant)})
        grid = [(tau, int(d)) for d in sorted(set(s.delays)) for tau in taus]
        self.candidates = tuple(IdentifiedActuator(tau, d) for tau, d in grid)
        self._told = self.candidates.index(IdentifiedActuator(float(told_time_constant), 0))
        tau = np.array([c.time_constant for c in self.candidates])
        self._delay = np.array([c.delay_steps for c in self.candidates])
        h = self.sample_time
        with np.errstate(divide="ignore"):
            self._decay = np.where(tau > 0.0, np.exp(-h / np.maximum(tau, 1e-300)), 0.0)
        # the lag's mean over a held sample: c + (x - c) (tau / h) (1 - exp(-h / tau))
        self._mean_fraction = np.where(tau > 0.0, tau / h * (1.0 - self._decay), 0.0)
        self._forget = math.exp(-h / s.memory)
        self._commands_kept = k = max(s.delays) + 1
        self._delay_index = np.array([(head - self._delay) % k for head in range(k)])
        self._base_settings = s
        #: the reconstruction's noise variance sigma_r^2 [N^2] (0: exact measurements)
        self.noise_variance = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget everything: the told actuator again, exact measurements."""
        self.settings = self._base_settings
        self.noise_variance = 0.0
        self._restart_evidence()
        self._commands = np.zeros(self._commands_kept)
        self._command_head = 0
        self._state = np.zeros(len(self.candidates))   # each candidate's applied force now
        self._identified = self._told      # its index
        self.identified = self.candidates[self._told]

    def _restart_evidence(self) -> None:
        """An empty window of ``settings.window`` samples and no squared errors."""
        n, window = len(self.candidates), self.settings.window
        # each candidate's mean applied force over the last ``window`` samples, a ring
        self._means = np.zeros((window, n))
        self._mean_count = 0
        self._mean_head = 0
        self._samples: deque[tuple[float, float]] = deque(maxlen=window + 1)
        # (the acting commands: a ring; _delay_index[head]: each candidate's delayed entry)
        self._squared = np.zeros(n)
        self._weight = 0.0                  # the forgetting-weighted number of errors summed
        #: the reconstructed mean applied force of the last full window [N] (nan: none yet)
        self.reconstructed = math.nan

    def reconstruction_variance(self, window: int, force_sigma: float,
                                velocity_sigma: float) -> float:
        """sigma_r^2 [N^2] of the reconstruction over ``window`` samples with white noise of
        ``force_sigma`` [N] on F_T and ``velocity_sigma`` [m/s] on V_MT (module docstring)."""
        mass = self.body_weight / self.gravity
        return (force_sigma ** 2 * (window - 0.5) / window ** 2
                + 2.0 * (mass * velocity_sigma / (window * self.sample_time)) ** 2)

    def set_body_weight(self, body_weight: float) -> None:
        """The weight the MTU carries [N] (the standing calibration's, when it differs from the
        told one: a carried load): the reconstruction's W from now on."""
        self.body_weight = require_in_range("body_weight", body_weight, 0.0, 1e5, "N")

    def set_measurement_noise(self, force_sigma: float, velocity_sigma: float) -> None:
        """The measurement noise [N, m/s] (e.g. from the standing calibration): the window and
        the decision's noise allowance from it (module docstring); with a new window the
        evidence so far (noise with the former window) is dropped, the identified actuator and
        the candidates' states stay."""
        require_in_range("force_sigma", force_sigma, 0.0, 1e5, "N", low_inclusive=True)
        require_in_range("velocity_sigma", velocity_sigma, 0.0, 100.0, "m/s", low_inclusive=True)
        base = self._base_settings
        window = base.window
        while (window < base.max_window and self.reconstruction_variance(
                window, force_sigma, velocity_sigma) > base.reconstruction_noise ** 2):
            window += 1
        self.noise_variance = self.reconstruction_variance(window, force_sigma, velocity_sigma)
        if window != self.settings.window:   # (exact measurements: nothing changes)
            self.settings = replace(base, window=window)
            self._restart_evidence()

    @property
    def told(self) -> IdentifiedActuator:
        return self.candidates[self._told]

    def rms_errors(self) -> np.ndarray:
        """Each candidate's forgetting-weighted RMS error [N] (zeros before any window)."""
        return np.sqrt(self._squared / self._weight) if self._weight > 0.0 else self._squared.copy()

    def applied_force(self, actuator: IdentifiedActuator | None = None) -> float:
        """A candidate's applied force at the coming sample's start [N] (default: the identified)."""
        index = self.candidates.index(actuator or self.identified)
        return float(self._state[index])

    def update(self, measurement: Sequence[float] | np.ndarray) -> IdentifiedActuator:
        """New sample [F_T N, L_MT m, V_MT m/s, ...]: compare the reconstruction of the last
        window with every candidate and return the identified actuator. A non-finite or held
        (unchanged) measurement breaks the window (no reconstruction across it)."""
        force, velocity = float(measurement[0]), float(measurement[2])
        sample = (force, velocity)
        if not (math.isfinite(force) and math.isfinite(velocity)) or (
                self._samples and self._samples[-1] == sample):
            self._break_window()
            return self.identified
        self._samples.append(sample)
        s = self.settings
        if len(self._samples) == s.window + 1 and self._mean_count == s.window:
            forces = [f for f, _ in self._samples]
            mean_tendon = (sum(forces) - 0.5 * (forces[0] + forces[-1])) / s.window
            rate = (self._samples[-1][1] - self._samples[0][1]) / (s.window * self.sample_time)
            w = self.body_weight
            self.reconstructed = w - mean_tendon - (w / self.gravity) * rate
            error = self.reconstructed - self._means.sum(axis=0) / s.window
            self._squared *= self._forget
            self._squared += error * error
            self._weight = self._forget * self._weight + 1.0
            self._decide()
        return self.identified

    def _break_window(self) -> None:
        self._samples.clear()
        self._means[:] = 0.0
        self._mean_count = self._mean_head = 0

    def record(self, acting_force: float) -> None:
        """The command [N] that acts on the plant over the coming sample (as far as the
        controller knows: after its input and told transport delays): advance every candidate
        over that sample."""
        command = float(acting_force) if math.isfinite(acting_force) else 0.0
        head = (self._command_head + 1) % self._commands_kept
        self._commands[head] = command
        self._command_head = head
        commands = self._commands.take(self._delay_index[head])   # each candidate's delayed one
        difference = self._state - commands
        mean = difference * self._mean_fraction
        mean += commands
        self._means[self._mean_head] = mean
        self._mean_head = (self._mean_head + 1) % self.settings.window
        self._mean_count = min(self._mean_count + 1, self.settings.window)
        difference *= self._decay
        difference += commands
        self._state = difference

    def _decide(self) -> None:
        s = self.settings
        # the sums less their expected noise part (0 with exact measurements)
        floor = self.noise_variance * self._weight
        told = self._squared[self._told] - floor
        if told < s.min_squared_error:
            return
        best = int(np.argmin(self._squared))
        current = self._identified
        if best == current:
            return
        signal = max(self._squared[best] - floor, 0.0)
        if (self._squared[self._told] - self._squared[best]
                < s.significance * s.window * self.noise_variance):
            return   # within what the noise makes of the difference
        # a new candidate needs the evidence against the told actuator and against the current one
        if signal <= s.evidence_ratio * told and signal <= (
                1.0 - 0.25 * (1.0 - s.evidence_ratio)) * (self._squared[current] - floor):
            self._identified = best
            self.identified = self.candidates[best]

    def snapshot(self) -> dict:
        return {"state": self._state.copy(), "means": self._means.copy(),
                "mean_count": self._mean_count,
                "mean_head": self._mean_head, "samples": list(self._samples),
                "commands": self._commands.copy(), "command_head": self._command_head,
                "squared": self._squared.copy(), "weight": self._weight,
                "identified": self.identified, "reconstructed": self.reconstructed,
                "window": self.settings.window, "noise_variance": self.noise_variance}

    def restore(self, state: dict) -> None:
        self.settings = replace(self._base_settings, window=int(state["window"]))
        self.noise_variance = float(state["noise_variance"])
        self._state = np.array(state["state"], dtype=float)
        self._means = np.array(state["means"], dtype=float)
        self._mean_count, self._mean_head = int(state["mean_count"]), int(state["mean_head"])
        self._samples = deque(state["samples"], maxlen=self.settings.window + 1)
        self._commands = np.array(state["commands"], dtype=float)
        self._command_head = int(state["command_head"])
        self._squared = np.array(state["squared"], dtype=float)
        self._weight = float(state["weight"])
        self.identified = state["identified"]
        self._identified = self.candidates.index(self.identified)
        self.reconstructed = float(state["reconstructed"])


#: Relative change of the identified lag below which the adaptation keeps the inner model's.
RELATIVE_LAG_CHANGE = 0.2


@dataclass(frozen=True)
class ProbeSettings:
    """The actuator probe: one short push while the person stands, right after the standing
    calibration, so that the actuator is identified before the first hop needs it (else the
    first push the NMPC makes is the first evidence, and that hop is planned with the told
    actuator). 150 N for 20 ms: a fifth of the standing tendon force of the default leg, long
    enough for lags up to about 30 ms to show (the squared-error sum of the ideal model is
    about 2e5 N^2 for a 20 ms lag, 4 x :attr:`IdentifierSettings.min_squared_error`), and the
    decay after it shows the rest.

    With noisy measurements the push must stand out of the reconstruction's noise sigma_r
    (:meth:`ActuatorIdentifier.set_measurement_noise`): it is at least ``noise_ratio`` x sigma_r,
    at most ``max_force`` (tuned on the field study's TUNE seeds, docs/field-conditions.md: with 1 %
    sensor noise, sigma_r about 29 N, a 150 N or 250 N probe left a 20 ms lag unidentified
    until the first hop's push in some draws (that hop 1664-1722 N), 350 N identified it in
    every one).

    Attributes:
        force: the probe's command [N] (0: no probe), at most the actuator limit.
        samples: its length [samples].
        noise_ratio: the probe is at least this x sigma_r [1].
        max_force: ... and at most this [N] (half the default leg's standing tendon force).
    """

    force: float = 150.0
    samples: int = 20
    noise_ratio: float = 12.0
    max_force: float = 400.0

    def __post_init__(self) -> None:
        require_in_range("force", self.force, 0.0, 1e5, "N", low_inclusive=True)
        require_in_range("noise_ratio", self.noise_ratio, 0.0, 1e3, low_inclusive=True)
        require_in_range("max_force", self.max_force, 0.0, 1e5, "N", low_inclusive=True)
        if isinstance(self.samples, bool) or int(self.samples) != self.samples or self.samples < 0:
            raise ValueError(f"samples = {self.samples!r} (allowed: integer >= 0)")


class ActuatorProbe:
    """The push while standing (:class:`ProbeSettings`): it starts on the first sample on which
    the standing calibration has succeeded (never without one: standing is what makes a push
    harmless and its response clear) and runs once, until :meth:`reset`."""

    def __init__(self, settings: ProbeSettings | None = None) -> None:
        self.settings = settings or ProbeSettings()
        self.reset()

    def reset(self) -> None:
        """Not sent yet."""
        self._left: int | None = None    # samples still to send (None: not started)

    def command(self, calibrated: bool, actuator_force_max: float,
                noise: float = 0.0) -> float | None:
        """The probe's command for this sample [N] (None: no probe now). ``calibrated``: the
        standing calibration has succeeded; ``actuator_force_max``: the actuator limit [N];
        ``noise``: the identifier's reconstruction noise sigma_r [N] (0: exact)."""
        if self._left is None:
            s = self.settings
            if not calibrated or s.force <= 0.0 or s.samples == 0:
                return None
            self._left = s.samples
        if self._left <= 0:
            return None
        self._left -= 1
        s = self.settings
        force = s.force
        if noise > 0.0 and force > 0.0:
            force = max(force, min(s.noise_ratio * noise, s.max_force))
        return min(force, actuator_force_max)

    def snapshot(self) -> dict:
        return {"left": self._left}

    def restore(self, state: dict) -> None:
        self._left = None if state["left"] is None else int(state["left"])


class ActuatorAdaptation:
    """The hand-over from the NMPC a robust controller starts with to the actuator-aware NMPC
    once the actuator is identified (module docstring), and the updates of that NMPC's
    actuator afterwards. It decides and prepares; :class:`controller.configurations.robust.EstimatingNmpc`
    runs :attr:`running` (and its offset estimator, :meth:`offset_estimator`).

    Args:
        identifier: the bank (its told lag is the inner model's).
        controller: the NMPC the robust controller starts with.
        lag_controller: the NMPC with the "lag" actuator model that takes over (it may be
            ``controller`` itself: then only the updates happen).
        lag_offset: the offset estimator of ``lag_controller`` (None: no offset-free MPC).
        told_delay_steps: the samples between a command sent and its action that the
            controller knows of (its input delay plus the told transport delay).
        probe: the push while standing (:class:`ActuatorProbe`; it needs a standing
            calibration, and happens once it has succeeded).
    """

    def __init__(self, identifier: ActuatorIdentifier, controller: NmpcController,
                 lag_controller: NmpcController, lag_offset: ForceRateOffsetEstimator | None,
                 told_delay_steps: int, probe: ActuatorProbe | None = None) -> None:
        if lag_controller.settings.actuator_model != "lag":
            raise ValueError("lag_controller: actuator_model = "
                             f"{lag_controller.settings.actuator_model!r} (allowed: 'lag')")
        self.identifier = identifier
        self.probe = probe or ActuatorProbe()
        self.controller = controller
        self.lag_controller = lag_controller
        self.lag_offset = lag_offset
        self.told_delay_steps = int(told_delay_steps)
        self._told_delay = lag_controller.model.actuator.delay
        self._lag_runtime = lag_controller.runtime
        self._sent: deque[float] = deque(maxlen=self.told_delay_steps + max(
            identifier.settings.delays) + 1)
        self._sent.extend([0.0] * self._sent.maxlen)
        #: the sample count at which the lag controller took over (None: it has not; 0: it
        #: ran from the start)
        self.switched_at: int | None = 0 if controller is lag_controller else None
        self._samples = 0

    @property
    def switched(self) -> bool:
        return self.switched_at is not None

    @property
    def running(self) -> NmpcController:
        """The NMPC that runs now: ``lag_controller`` once it has taken over, else
        ``controller``."""
        return self.lag_controller if self.switched else self.controller

    def offset_estimator(self, start: ForceRateOffsetEstimator | None
                         ) -> ForceRateOffsetEstimator | None:
        """The offset estimator of :attr:`running`: ``start`` (the one of ``controller``) or,
        once switched, :attr:`lag_offset`."""
        return self.lag_offset if self.switched else start

    def update(self, measurement: Sequence[float] | np.ndarray) -> None:
        """The new measurement: identify, and hand over or update the actuator if it says so."""
        self._samples += 1
        identified = self.identifier.update(measurement)
        if not self.switched:
            e = float(measurement[4]) if len(measurement) > 4 else math.nan
            self.lag_controller.observe_excitation(e)
            if identified != self.identifier.told and self._representable(identified):
                self._hand_over(identified)
            return
        running = self.lag_controller
        actuator = running.model.actuator
        delay = round((actuator.delay - self._told_delay) / running.settings.sample_time)
        lag = actuator.time_constant
        changed = identified.delay_steps != delay or abs(identified.time_constant - lag) > (
            RELATIVE_LAG_CHANGE * max(lag, identified.time_constant))
        if (changed and identified != self.identifier.told and self._representable(identified)
                and running.previous_force == 0.0):
            self._set_actuator(running, identified)

    def _representable(self, actuator: IdentifiedActuator) -> bool:
        """Whether the lag NMPC's inner model can take ``actuator`` (a told delay near the
        longest one plus an identified one may exceed it: then the told actuator stays)."""
        try:
            ActuatorParameters(actuator.time_constant, self._told_delay + actuator.delay_steps
                               * self.lag_controller.settings.sample_time)
        except ValueError:
            return False
        return True

    def probe_command(self, calibrated: bool) -> float | None:
        """The probe's command for this sample [N] (None: no probe now), within the running
        NMPC's actuator limit (:class:`ActuatorProbe`)."""
        return self.probe.command(calibrated, self.running.runtime.actuator_force_max,
                                  math.sqrt(self.identifier.noise_variance))

    def record(self, sent_force: float) -> None:
        """The command sent this sample [N]: the identifier gets the one that acts on the plant
        over the coming sample as far as the controller knows (after its told delays)."""
        self._sent.append(float(sent_force))
        self.identifier.record(self._sent[-1 - self.told_delay_steps])

    def _set_actuator(self, lag: NmpcController, actuator: IdentifiedActuator,
                      base: HoppingParameters | None = None) -> None:
        """Give ``lag`` the identified actuator (in ``base``, default its own inner model), the
        commands in flight and the applied force the identified actuator has now."""
        model = replace(base or lag.model, actuator=ActuatorParameters(
            actuator.time_constant,
            self._told_delay + actuator.delay_steps * lag.settings.sample_time))
        lag.set_runtime(replace(lag.runtime, model=model))
        lag.continue_from(self._sent, self.identifier.applied_force(actuator))

    def _hand_over(self, actuator: IdentifiedActuator) -> None:
        """``lag_controller`` takes over from ``controller``: the calibrated muscle, the
        identified actuator, the commands in flight, the estimated slope and a fresh offset."""
        old, lag = self.controller, self.lag_controller
        self._set_actuator(lag, actuator, old.model)   # the calibrated muscle
        if lag.settings.force_velocity_slope_parameter:
            lag.force_velocity_slope = old.estimated_force_velocity_slope
        if self.lag_offset is not None:
            self.lag_offset.reset()
        self.switched_at = self._samples

    def reset(self) -> None:
        """Back to ``controller``, the told actuator, nothing identified, no probe sent."""
        self.identifier.reset()
        self.probe.reset()
        self._sent.extend([0.0] * self._sent.maxlen)
        self._samples = 0
        self.lag_controller.set_runtime(self._lag_runtime)
        if self.controller is not self.lag_controller:
            self.lag_controller.reset(keep_warm_start=True)
            self.switched_at = None

    def snapshot(self) -> dict:
        return {"identifier": self.identifier.snapshot(), "sent": list(self._sent),
                "switched_at": self.switched_at, "samples": self._samples,
                "probe": self.probe.snapshot()}

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` (before the running NMPC restores its own state)."""
        self.reset()
        self.identifier.restore(state["identifier"])
        self._sent.extend(state["sent"])
        self._samples = int(state["samples"])
        self.probe.restore(state["probe"])
        self.switched_at = state["switched_at"]


__all__ = ["ActuatorAdaptation", "ActuatorIdentifier", "ActuatorProbe", "IdentifiedActuator",
           "IdentifierSettings", "ProbeSettings", "RELATIVE_LAG_CHANGE"]
