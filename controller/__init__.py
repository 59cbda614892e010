"""The tendon-force NMPC: one NLP formulation, solver back-ends, the controller and its FMU."""

__version__ = "0.1.0"
