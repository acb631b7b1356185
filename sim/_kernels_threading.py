"""Apply the project's threading policy before any engine kernel runs (private).

The policy (OpenMP layer first, passive OpenMP wait) and the measurements behind it
are in :mod:`tumblerlab.threads`; importing this module before the first parallel
launch makes sure it is in force even when ``sim`` is imported on its own.
"""

from tumblerlab.threads import configure

configure()
