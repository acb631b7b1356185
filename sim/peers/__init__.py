"""Hand-over to and from peer DEM engines (LAMMPS, LIGGGHTS).

- :mod:`sim.peers.dump` reads LAMMPS / LIGGGHTS ``dump custom`` files, streaming, into
  track files (``tumbler import``).
"""
