"""The co-simulation master and every command a user runs: ``python -m cosim ...``."""
