"""Reference contraction models (CEINMS-style damped equilibrium, De Groote 2016 implicit)."""

REFERENCE_MODELS = ("ceinms", "degroote")


def fiber_velocity(model, activation, fiber_length, mtu_length, muscle, params):
    raise NotImplementedError(model)
