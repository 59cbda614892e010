"""``python -m cosim run --set / --disconnect / --configuration`` (issue 16: the actuator cases
are measured through the FMUs with options the README documents), and the optional controller
input behind ``--disconnect`` (:func:`cosim.master.system.describe_system`).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.defaults import CONTROLLER_FMU, PD_FMU, PLANT_FMU
from cosim.master import MasterError
from cosim.master.system import Connection, describe_system


def cosim_run(fmu_dir: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", "run", "--quiet", "--fmu-dir",
                           str(fmu_dir), "--out", str(out), *args], cwd=out.parent, text=True,
                          capture_output=True, timeout=600)


def _changed(out: Path) -> dict[str, dict[str, object]]:
    summary = json.loads((out / "summary.json").read_text())
    return {k: {n: v["value"] for n, v in values.items()}
            for k, values in summary["changed_parameters"].items()}


# ------------------------------------------------------------------------------------ the system
def test_the_force_sensor_input_is_connected_unless_disconnected(fmu_dir):
    plant, nmpc = fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU
    sensor = Connection("plant", "applied_actuator_force", "controller", "applied_actuator_force")
    connected = describe_system(plant, nmpc)
    assert connected.unconnected == [] and sensor in connected.connections
    without = describe_system(plant, nmpc, disconnected=["applied_actuator_force"])
    assert without.unconnected == ["applied_actuator_force"]
    assert without.connections == [c for c in connected.connections if c != sensor]


def test_a_required_input_cannot_be_disconnected(fmu_dir):
    with pytest.raises(MasterError, match="tendon_force.*optional inputs.*applied_actuator_force"):
        describe_system(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU,
                        disconnected=["tendon_force"])
    # the PD has no optional input: nothing to leave unconnected
    with pytest.raises(MasterError, match="none"):
        describe_system(fmu_dir / PLANT_FMU, fmu_dir / PD_FMU,
                        disconnected=["applied_actuator_force"])


def test_a_per_component_value_wins_and_shared_values_reach_both(fmu_dir):
    system = describe_system(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU,
                             {"actuator_time_constant": 0.02, "configuration": "actuator_aware"},
                             component_parameters={"controller": {"actuator_time_constant": 0.0}})
    plant, controller = system.component("plant"), system.component("controller")
    assert plant.start_values["actuator_time_constant"] == 0.02
    assert controller.start_values["actuator_time_constant"] == 0.0
    copied = describe_system(fmu_dir / PLANT_FMU, fmu_dir / CONTROLLER_FMU,
                             component_parameters={"plant": {"actuator_delay": 0.003}})
    # a shared parameter: the controller is told the plant's value
    assert copied.component("controller").start_values["actuator_delay"] == 0.003


# ------------------------------------------------------------------------------------ the command
def test_set_and_configuration_reach_the_fmus(fmu_dir, tmp_path):
    out = tmp_path / "known"
    done = cosim_run(fmu_dir, out, "--duration", "0.5", "--deadline", "0", "--configuration",
                     "actuator_aware", "--set", "actuator_time_constant=0.02", "--set",
                     "actuator_delay=0.003")
    assert done.returncode == 0, done.stderr
    changed = _changed(out)
    assert changed["plant"] == {"actuator_time_constant": 0.02, "actuator_delay": 0.003}
    assert changed["controller"]["configuration"] == "actuator_aware"
    assert changed["controller"]["actuator_time_constant"] == 0.02
    assert changed["controller"]["actuator_delay"] == 0.003


def test_an_unmodelled_lag_is_a_per_component_value(fmu_dir, tmp_path):
    out = tmp_path / "unmodelled"
    done = cosim_run(fmu_dir, out, "--duration", "0.5", "--deadline", "0",
                     "--set", "plant.actuator_time_constant=0.02",
                     "--set", "controller.actuator_time_constant=0",
                     "--disconnect", "applied_actuator_force")
    assert done.returncode == 0, done.stderr
    changed = _changed(out)
    assert changed["plant"] == {"actuator_time_constant": 0.02}
    assert "actuator_time_constant" not in changed["controller"]


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "no_such_parameter=1"], "no FMU has a parameter or input named no_such_parameter"),
    (["--set", "force_threshold=1400"], "use --threshold"),
    (["--configuration", "default", "--set", "controller.actuator_time_constant=0.02"],
     "actuator_time_constant = 0.02"),
    (["--set", "actuator_delay=0.0025"], "actuator_delay"),
    (["--set", "nonsense"], "is not NAME=VALUE"),
    (["--configuration", "fastest"], "configuration"),
    (["--disconnect", "tendon_force"], "no optional input"),
    (["--controller", "none", "--disconnect", "applied_actuator_force"], "there is no controller"),
    (["--controller", "none", "--set", "controller.weight_u=2"], "there is no controller"),
])
def test_bad_values_give_one_line_and_a_nonzero_exit(fmu_dir, tmp_path, args, message):
    done = cosim_run(fmu_dir, tmp_path / "bad", "--duration", "0.1", *args)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_the_default_controller_identifies_an_actuator_it_is_not_told_about(fmu_dir, tmp_path):
    """The README's row: the plant lags 20 ms, the controller FMU (its start value, robust) is
    told an ideal actuator; it identifies the lag while standing and holds the threshold (the
    default configuration, which cannot, harms: 2265.7 N against 1885.2 N unassisted)."""
    out = tmp_path / "lag"
    done = cosim_run(fmu_dir, out, "--deadline", "0", "--duration", "1.2",
                     "--set", "plant.actuator_time_constant=0.02",
                     "--set", "controller.actuator_time_constant=0")
    assert done.returncode == 0, done.stderr
    assert _changed(out) == {"plant": {"actuator_time_constant": 0.02},
                             "controller": {"solve_deadline": 0.0}}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["assisted"]["peak_after_first_hop_N"] <= 1.03 * 1500.0
    assert summary["unassisted"]["peak_after_first_hop_N"] > 1800.0
