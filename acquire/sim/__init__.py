"""The simulated engine test bed: the built-in default source."""
