"""Process-wide choice of numba's threading layer and OpenMP's wait policy.

Both ``tracking`` and ``sim`` launch short numba parallel regions many times a
second, sometimes from different Python threads in one process (``tumbler
demo`` tracks, then simulates). The layer and OpenMP's wait policy are fixed
at the first parallel launch in the process, so they are chosen here, when
:mod:`tumblerlab` is first imported, before any kernel runs:

- the OpenMP layer is preferred (then workqueue, then TBB), because the cost of
  a TBB parallel region called from compiled code grows with every call
  (measured here: 11 us per region after 2,000 calls, 330 us after 12,000, which
  made long 2-thread engine runs unusable; OpenMP stays at about 1.6 us);
- OpenMP threads sleep when idle (``OMP_WAIT_POLICY=passive``): with the
  default spinning, the idle pool of one user (the tracker's) takes the cores
  the other (the engine's) needs; measured here, the demo's simulation ran at
  40 steps/s after tracking instead of 3,500.

A user's own ``NUMBA_THREADING_LAYER``, ``OMP_WAIT_POLICY`` or
``GOMP_SPINCOUNT`` is left untouched.
"""

import os
import sys


def configure() -> None:
    """Prefer the OpenMP layer and the passive wait policy, unless the user chose.

    Idempotent; it takes effect only before the process's first parallel launch.
    """
    if not os.environ.get("NUMBA_THREADING_LAYER"):
        os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
        numba = sys.modules.get("numba")
        if numba is not None and numba.config.THREADING_LAYER == "default":
            numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "passive"
