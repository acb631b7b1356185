"""tumblerlab: the shared contract of the three wings, and the application roof.

The three wings, :mod:`tracking`, :mod:`sim` and :mod:`compare`, never import each
other. They share only the contract that lives here, which imports none of them:

- :mod:`tumblerlab.frame` -- the one tumbler frame (rotation about the axis,
  cylindrical coordinates, the poleward sign, unit conversions at the edge);
- :mod:`tumblerlab.sphere` -- the spherical tumbler's geometry (cap volumes, fill level);
- :mod:`tumblerlab.trackfile` -- the HDF5 track file that ``tracking`` and
  ``sim`` write and ``compare`` reads;
- :mod:`tumblerlab.errors` -- the error types that the ``tumbler`` command
  turns into a one-line message;
- :mod:`tumblerlab.config` -- reading and writing TOML, declared fields with units and ranges;
- :mod:`tumblerlab.threads` -- the one threading policy (numba layer, OpenMP wait);
- :mod:`tumblerlab.lazy` -- the lazy package face each wing uses.

:mod:`tumblerlab.app` is the roof: pipelines that join the wings and the
``tumbler`` command line. No wing imports it. See ``docs/architecture.md``.
"""

from ._version import __version__
from .threads import configure as _configure_threads

_configure_threads()

__all__ = ["__version__"]
