"""Muscle-tendon-leg physics (CasADi expressions) and the plant FMU of the tendon-force NMPC project."""

__version__ = "0.1.0"
