"""tumblerlab: shared conventions and the track-file contract.

The three working packages, :mod:`tracking`, :mod:`sim` and :mod:`compare`,
never import each other. They share only what lives here:

- :mod:`tumblerlab.frame` -- the one tumbler frame (rotation about the axis,
  cylindrical coordinates, the poleward sign, unit conversions at the edge);
- :mod:`tumblerlab.trackfile` -- the HDF5 track file that ``tracking`` and
  ``sim`` write and ``compare`` reads;
- :mod:`tumblerlab.errors` -- the error type that the ``tumbler`` command
  turns into a one-line message.
"""

from ._threading import configure as _configure_threads
from ._version import __version__

_configure_threads()

__all__ = ["__version__"]
