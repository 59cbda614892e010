"""A plant step that turns non-finite names the contraction model that diverged and what drove
it; only the undamped model's message mentions its singularity near zero activation."""

from __future__ import annotations

from fmu_src.mtu_leg_plant import MtuLegPlant


def _diverge(model: str, actuator_force: float, steps: int = 3000) -> str:
    """The first line of the error the plant logs when its step is refused."""
    plant = MtuLegPlant(instance_name=model)
    plant.contraction_model = model
    plant.setup_experiment(0.0, None, None)
    plant.enter_initialization_mode()
    plant.exit_initialization_mode()
    plant.actuator_force = actuator_force
    for k in range(steps):
        if not plant.do_step(k * 1e-3, 1e-3):
            return plant.log_queue[-1].msg.splitlines()[0]
    raise AssertionError(f"the {model} plant did not diverge in {steps} steps")


def test_a_diverging_linearised_plant_does_not_blame_the_undamped_model():
    message = _diverge("linearised", 1e300)     # an absurd command throws the leg
    assert "the linearised model's state became non-finite" in message, message
    assert "undamped" not in message, message
    assert "actuator force 1e+300 N" in message, message


def test_the_undamped_models_divergence_names_its_singularity():
    message = _diverge("undamped", 0.0, steps=10)   # singular at a = 0: the first step
    assert "the undamped model's state became non-finite" in message, message
    assert "singular near zero activation" in message, message
