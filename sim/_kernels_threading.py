"""Pick numba's threading layer before any engine kernel runs (private).

The engine launches three short parallel regions per time step. With numba's
TBB layer (selected by default when the TBB library is installed) the cost of
a parallel region called from compiled code grows with every call (measured
here: 11 us per region after 2,000 calls, 330 us after 12,000), which makes
long runs at 2 threads unusable; OpenMP stays at about 1.6 us. Unless the user
chose a layer (``NUMBA_THREADING_LAYER``), we therefore prefer OpenMP, then
workqueue, then TBB. This only has an effect if no numba parallel code ran
before in the process (the layer is chosen once, at the first launch).
"""

import os

import numba

if not os.environ.get("NUMBA_THREADING_LAYER") and numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
