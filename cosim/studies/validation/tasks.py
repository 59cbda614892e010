"""The validation tasks: MTU length and activation per muscle over time.

- ``dynamometer``: ankle plantar/dorsiflexion, 0.15 rad amplitude at 0.6 Hz, knee fixed, as in the
  paper's dynamometer data [22]. Those recordings are not public, so the activations are synthetic:
  bursts phase-locked to the motion, one stretch of near-zero activation (0.007..0.013, mean 0.010,
  as in the paper's Fig. 3) and one stretch of exactly zero activation.
- ``walk36``, ``walk45``, ``run81``: the CEINMS-RT recordings (walking 3.6 and 4.5 km/h, running
  8.1 km/h): joint angles from ``ik.sto`` through the gait2392 geometry give the MTU lengths; the
  normalised EMG envelopes of ``emgFilt.sto`` drive the activation dynamics of
  :mod:`fmu_src.activation`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from cosim.studies.validation import mtu_geometry
from cosim.studies.validation.errors import ValidationInputError
from cosim.studies.validation.storage import read_storage
from fmu_src.activation import ActivationParameters, activation_derivative
from fmu_src.integration import rk4_step
from fmu_src.muscles import OPENSIM_NAMES

#: Muscles of the study (the paper shows SOL, TA, MG, LG).
STUDY_MUSCLES = ("SOL", "TA", "MG", "LG")
#: Gait recordings: task name -> (sub-folder, speed [km/h], kind).
GAIT_TRIALS = {"walk36": ("walk36", 3.6, "walking"), "walk45": ("walk45", 4.5, "walking"),
               "run81": ("run81", 8.1, "running")}
TASK_NAMES = ("dynamometer", *GAIT_TRIALS)
MODEL_FILE = "gait2392.osim"
DATA_ENV = "TFNMPC_DATA"

#: Output sample interval of every task [s] (the recordings' 100 Hz).
SAMPLE_INTERVAL = 0.01


@dataclass(frozen=True)
class MuscleInput:
    """What drives one muscle in one task (equal-length arrays).

    Attributes:
        mtu_length: L_MT [m].
        activation: a [1].
        excitation: e [1] (the EMG envelope for gait; equals the activation for the dynamometer,
            whose activations are prescribed directly).
    """

    mtu_length: np.ndarray
    activation: np.ndarray
    excitation: np.ndarray


@dataclass(frozen=True)
class Task:
    """One validation task.

    Attributes:
        name: task name (``dynamometer``, ``walk36`` ...).
        kind: ``dynamometer``, ``walking`` or ``running``.
        reference: the paper's reference model for it (``ceinms`` or ``degroote``).
        time: sample times [s], from 0.
        muscles: per short muscle name, its :class:`MuscleInput`.
        description: one line for reports.
        speed: treadmill speed [km/h] (``None`` for the dynamometer).
        stretches: named time intervals [s] worth marking (near-zero and zero activation).
    """

    name: str
    kind: str
    reference: str
    time: np.ndarray
    muscles: dict[str, MuscleInput]
    description: str
    speed: float | None = None
    stretches: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Task length [s]."""
        return float(self.time[-1] - self.time[0])


# --------------------------------------------------------------------------------------------
# Data location
# --------------------------------------------------------------------------------------------

#: The CEINMS-RT recordings shipped as package data (``data/ceinms-rt-lowerlimb/README.md``:
#: provenance, licence, what each file is for); found through this package, so editable and
#: non-editable installs alike.
PACKAGED_DATA_DIR = Path(__file__).resolve().parent / "data" / "ceinms-rt-lowerlimb"


def default_data_dir() -> Path:
    """``$TFNMPC_DATA`` if set, else the data set shipped with this package
    (:data:`PACKAGED_DATA_DIR`)."""
    if os.environ.get(DATA_ENV):
        return Path(os.environ[DATA_ENV])
    return PACKAGED_DATA_DIR


def check_data_dir(data_dir: str | Path, tasks: Sequence[str] = TASK_NAMES) -> Path:
    """The data directory if it holds the model and the trials the tasks need, else one clear
    :class:`ValidationInputError`."""
    path = Path(data_dir)
    if not path.is_dir():
        raise ValidationInputError(f"data directory not found: {path} (give --data DIR or set "
                                   f"{DATA_ENV})")
    if not (path / MODEL_FILE).is_file():
        raise ValidationInputError(f"{path} has no {MODEL_FILE} (expected the CEINMS-RT "
                                   "LowerLimbModel data set)")
    for task in tasks:
        if task in GAIT_TRIALS:
            for name in ("ik.sto", "emgFilt.sto"):
                if not (path / GAIT_TRIALS[task][0] / name).is_file():
                    raise ValidationInputError(f"{path} has no {GAIT_TRIALS[task][0]}/{name} "
                                               f"(needed by task {task})")
    return path


# --------------------------------------------------------------------------------------------
# Activation dynamics over sampled excitation
# --------------------------------------------------------------------------------------------

def integrate_activation(time: np.ndarray, excitation: np.ndarray,
                         params: ActivationParameters = ActivationParameters(),
                         step: float = 1e-3, initial: float | None = None) -> np.ndarray:
    """Activation [1] at ``time`` [s] from an excitation sampled there (linear in between),
    by RK4 of :func:`fmu_src.activation.activation_derivative` with ``step`` [s].

    ``initial`` defaults to the first excitation sample (the recording starts mid-gait).
    """
    time = np.asarray(time, dtype=float)
    excitation = np.clip(np.asarray(excitation, dtype=float), 0.0, 1.0)
    per_interval = max(1, int(math.ceil((time[1] - time[0]) / step - 1e-9)))
    fine = np.linspace(time[0], time[-1], (time.size - 1) * per_interval + 1)
    h = float(fine[1] - fine[0])
    a, e0, e1 = ca.SX.sym("a"), ca.SX.sym("e0"), ca.SX.sym("e1")
    em = 0.5 * (e0 + e1)
    stages = (e0, em, e1)    # the excitation at the step's start, middle and end
    step = rk4_step(lambda state, where: activation_derivative(stages[where], state, params), a, h)
    rk4 = ca.Function("rk4", [a, ca.vertcat(e0, e1)], [step])
    e_fine = np.interp(fine, time, excitation)
    pairs = np.vstack([e_fine[:-1], e_fine[1:]])
    start = float(excitation[0] if initial is None else initial)
    march = rk4.mapaccum("march", pairs.shape[1])
    values = np.concatenate([[start], np.asarray(march(start, pairs)).ravel()])
    return values[::per_interval]


# --------------------------------------------------------------------------------------------
# Dynamometer task
# --------------------------------------------------------------------------------------------

DYNAMOMETER_AMPLITUDE = 0.15     # ankle rotation amplitude [rad]
DYNAMOMETER_FREQUENCY = 0.6      # [Hz]
DYNAMOMETER_KNEE_ANGLE = 0.0     # knee extended [rad], the usual ankle-dynamometer posture
DYNAMOMETER_DURATION = 10.0      # six cycles [s]
#: Peak burst activation and burst phase (rad of the 0.6 Hz cycle at which it peaks). The ankle
#: angle is 0.15 sin(2 pi f t), positive = dorsiflexion: plantarflexors push during plantarflexion
#: (peak at phase pi, fastest plantarflexion), the tibialis anterior during dorsiflexion (phase 0).
DYNAMOMETER_BURSTS = {"SOL": (0.45, math.pi), "MG": (0.40, math.pi), "LG": (0.35, math.pi),
                      "TA": (0.40, 0.0), "PB": (0.25, math.pi), "PL": (0.25, math.pi),
                      "PT": (0.25, 0.0)}
DYNAMOMETER_BASELINE = 0.02      # background activation outside the stretches [1]
NEAR_ZERO_STRETCH = (1.9, 2.7)   # [s]: activation 0.010 +- 0.003 (paper Fig. 3: mean 0.01, min 0.007)
ZERO_STRETCH = (3.6, 4.2)        # [s]: activation exactly 0
STRETCH_RAMP = 0.15              # smooth transition into and out of the stretches [s]


def _window(time: np.ndarray, start: float, stop: float, ramp: float) -> np.ndarray:
    """1 inside [start, stop], 0 outside [start - ramp, stop + ramp], C1 smoothstep between."""
    rise = np.clip((time - (start - ramp)) / ramp, 0.0, 1.0)
    fall = np.clip(((stop + ramp) - time) / ramp, 0.0, 1.0)
    x = np.minimum(rise, fall)
    return x * x * (3.0 - 2.0 * x)


def dynamometer_activation(time: np.ndarray, muscle: str) -> np.ndarray:
    """Synthetic activation [1] of ``muscle`` on the dynamometer.

    Phase-locked bursts (a squared raised cosine per cycle) over a background of 0.02; a near-zero
    stretch (0.010 + 0.003 sin(2 pi 2.5 t), i.e. 0.007..0.013) and an exactly-zero stretch, both
    entered and left smoothly. Exactly zero means the product with a window that is exactly 1.
    """
    peak, phase = DYNAMOMETER_BURSTS[muscle]
    cycle = 2.0 * math.pi * DYNAMOMETER_FREQUENCY * time
    burst = peak * (0.5 * (1.0 + np.cos(cycle - phase))) ** 2
    active = DYNAMOMETER_BASELINE + burst
    near_zero = 0.010 + 0.003 * np.sin(2.0 * math.pi * 2.5 * time)
    w_low = _window(time, *NEAR_ZERO_STRETCH, STRETCH_RAMP)
    w_zero = _window(time, *ZERO_STRETCH, STRETCH_RAMP)
    return (1.0 - w_zero) * ((1.0 - w_low) * active + w_low * near_zero)


def dynamometer_ankle_angle(time: np.ndarray) -> np.ndarray:
    """Ankle angle [rad], positive = dorsiflexion (gait2392 ``ankle_angle_r``)."""
    return DYNAMOMETER_AMPLITUDE * np.sin(2.0 * math.pi * DYNAMOMETER_FREQUENCY * time)


def dynamometer_task(data_dir: str | Path, muscles: Sequence[str] = STUDY_MUSCLES,
                     duration: float = DYNAMOMETER_DURATION) -> Task:
    """The dynamometer task; the geometry comes from ``data_dir``/gait2392.osim."""
    time = np.round(np.arange(0.0, duration + 0.5 * SAMPLE_INTERVAL, SAMPLE_INTERVAL), 10)
    coordinates = {"ankle_angle_r": dynamometer_ankle_angle(time),
                   "knee_angle_r": np.full(time.size, DYNAMOMETER_KNEE_ANGLE)}
    lengths = mtu_geometry.mtu_lengths(Path(data_dir) / MODEL_FILE, coordinates, muscles)
    inputs = {}
    for m in muscles:
        a = dynamometer_activation(time, m)
        inputs[m] = MuscleInput(lengths[m], a, a.copy())
    stretches = {n: s for n, s in (("near-zero activation", NEAR_ZERO_STRETCH),
                                   ("zero activation", ZERO_STRETCH)) if s[0] < duration}
    return Task("dynamometer", "dynamometer", "ceinms", time, inputs,
                f"ankle dynamometer, {DYNAMOMETER_AMPLITUDE} rad at {DYNAMOMETER_FREQUENCY} Hz, "
                f"knee {math.degrees(DYNAMOMETER_KNEE_ANGLE):.0f} deg, synthetic activations",
                None, stretches)


# --------------------------------------------------------------------------------------------
# Gait tasks from the recordings
# --------------------------------------------------------------------------------------------

GAIT_WINDOW_START = 10.0   # [s] into the recording: steady treadmill gait
GAIT_WINDOW = 10.0         # [s] (about 8..14 strides): enough strides, short runtime


def gait_task(data_dir: str | Path, name: str, muscles: Sequence[str] = STUDY_MUSCLES,
              start: float = GAIT_WINDOW_START, duration: float = GAIT_WINDOW,
              activation: ActivationParameters = ActivationParameters()) -> Task:
    """A walking or running task from the recordings, a window [start, start + duration] [s]."""
    if name not in GAIT_TRIALS:
        raise ValidationInputError(f"unknown gait task {name!r} (allowed: {', '.join(GAIT_TRIALS)})")
    folder, speed, kind = GAIT_TRIALS[name]
    data_dir = Path(data_dir)
    ik = read_storage(data_dir / folder / "ik.sto")
    emg = read_storage(data_dir / folder / "emgFilt.sto")
    stop = start + duration
    if ik.time[-1] < stop or emg.time[-1] < stop:
        raise ValidationInputError(f"{name}: recording ends at {min(ik.time[-1], emg.time[-1]):g} s, "
                                   f"before the window end {stop:g} s")
    # activation starts one second early so the dynamics forget their initial value
    lead = min(1.0, start - max(ik.time[0], emg.time[0]))
    emg_window = emg.window(start - lead, stop)
    ik_window = ik.window(start, stop)
    time = ik_window.time
    coordinates = mtu_geometry.coordinates_from_storage(data_dir / MODEL_FILE, ik_window)
    lengths = mtu_geometry.mtu_lengths(data_dir / MODEL_FILE, coordinates, muscles)
    inputs = {}
    for m in muscles:
        channel = OPENSIM_NAMES[m]
        if not emg.has(channel):
            raise ValidationInputError(f"{name}: no EMG channel {channel!r} for muscle {m} in "
                                       f"{emg.path} (channels: {', '.join(emg.labels[1:])})")
        envelope = np.clip(emg_window.column(channel), 0.0, 1.0)
        a_lead = integrate_activation(emg_window.time, envelope, activation)
        a = np.interp(time, emg_window.time, a_lead)
        e = np.interp(time, emg_window.time, envelope)
        inputs[m] = MuscleInput(lengths[m], a, e)
    # rounded: the recording's times are decimal (0.01 s steps), the subtraction is not exact
    return Task(name, kind, "degroote", np.round(time - time[0], 9), inputs,
                f"{kind} {speed} km/h (CEINMS-RT subject 06), {start:g}..{stop:g} s of the recording",
                speed)


def build_tasks(data_dir: str | Path, tasks: Sequence[str] | None = None,
                muscles: Sequence[str] = STUDY_MUSCLES, quick: bool = False) -> list[Task]:
    """The tasks by name; ``quick`` shortens the dynamometer to 5 s (both stretches kept) and
    the gait tasks to 3 s."""
    names = list(tasks) if tasks else list(TASK_NAMES)
    unknown = [t for t in names if t not in TASK_NAMES]
    if unknown:
        raise ValidationInputError(f"unknown task(s) {', '.join(unknown)} "
                                   f"(allowed: {', '.join(TASK_NAMES)})")
    bad = [m for m in muscles if m not in OPENSIM_NAMES]
    if bad:
        raise ValidationInputError(f"unknown muscle(s) {', '.join(bad)} "
                                   f"(allowed: {', '.join(OPENSIM_NAMES)})")
    gait_muscles_missing = [m for m in muscles if m not in STUDY_MUSCLES]
    if gait_muscles_missing and any(t in GAIT_TRIALS for t in names):
        raise ValidationInputError(f"muscle(s) {', '.join(gait_muscles_missing)} have no EMG in the "
                                   f"recordings (gait tasks allow: {', '.join(STUDY_MUSCLES)})")
    data_dir = check_data_dir(data_dir, names)
    built = []
    for name in names:
        if name == "dynamometer":
            built.append(dynamometer_task(data_dir, muscles, 5.0 if quick else DYNAMOMETER_DURATION))
        else:
            built.append(gait_task(data_dir, name, muscles, duration=3.0 if quick else GAIT_WINDOW))
    return built
