"""sim: a Numba discrete-element model of the rotating spherical tumbler."""
