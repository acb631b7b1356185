"""Pick numba's threading layer before any engine kernel runs (private).

The engine launches three short parallel regions per time step, so the cost
of a region matters:

- With numba's TBB layer (chosen by default when the TBB library is
  installed) the cost of a parallel region called from compiled code grows
  with every call (measured here: 11 us per region after 2,000 calls, 330 us
  after 12,000), which makes long runs at 2 threads unusable. OpenMP stays at
  about 1.6 us. Unless the user chose a layer (``NUMBA_THREADING_LAYER``), we
  prefer OpenMP, then workqueue, then TBB.
- OpenMP threads spin while they wait for work by default. On a machine
  shared with other jobs the spinning thread takes the core that another
  process needs, and 2-thread runs became 4x slower than 1-thread runs (load
  average 5 on 2 cores). Unless the user set ``OMP_WAIT_POLICY`` or
  ``GOMP_SPINCOUNT``, we ask for the passive policy (threads sleep at once);
  on a dedicated workstation ``OMP_WAIT_POLICY=active`` may gain a few per cent.

Both only take effect if no numba parallel code (and no other OpenMP user)
ran earlier in the process: the layer and the policy are fixed at the first
launch.
"""

import os

import numba

if not os.environ.get("NUMBA_THREADING_LAYER") and numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
    os.environ["OMP_WAIT_POLICY"] = "passive"
