"""Wall-clock rate of the engine's steps at N threads, under the process's OpenMP wait policy.

One process per setting (the wait policy is fixed at the first parallel launch): an
engine on ``BED`` (an ``.npz`` or a run's checkpoint, as ``bench_size_flatness.py`` reads
them), 15 rpm, the paper's law, smooth or rough wall, 50 steps of warm-up, then 5 x
``STEPS`` steps at ``THREADS`` threads; the median wall-clock rate and CPU/wall ratio.
tumblerlab sets ``OMP_WAIT_POLICY=passive`` unless the environment names a policy or
``GOMP_SPINCOUNT`` (tumblerlab/threads.py), so::

    python bench/bench_threads.py BED smooth 1 400
    python bench/bench_threads.py BED smooth 2 400                      # passive wait
    GOMP_SPINCOUNT=200000 python bench/bench_threads.py BED smooth 2 400  # bounded spin
"""
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bench_kernels as bk
from bench_size_flatness import read_bed


def main(argv):
    if len(argv) != 4:
        raise SystemExit("usage: bench_threads.py BED smooth|rough THREADS STEPS")
    bed, wall, threads, steps = argv[0], argv[1], int(argv[2]), int(argv[3])
    pos, vel, radii = read_bed(bed)
    path = Path(tempfile.mkdtemp(prefix="bench_threads_")) / "bed.npz"
    np.savez(path, pos=pos, vel=vel, radii=radii)
    eng = bk.make_engine(path, wall == "rough", False, 50, None, None)
    eng.threads = threads
    eng.run(50)
    times = []
    for _ in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        eng.run(steps)
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    wall_s = np.median([t[0] for t in times])
    cpu_s = np.median([t[1] for t in times])
    policy = f"{os.environ.get('OMP_WAIT_POLICY', '-')}/{os.environ.get('GOMP_SPINCOUNT', '-')}"
    print(f"{policy} {wall} threads={threads}: "
          f"{eng.n_particles * steps / wall_s / 1e6:.2f} M particle-steps/s wall, CPU/wall "
          f"{cpu_s / wall_s:.2f} (median of 5 x {steps}); walls "
          f"{[round(t[0], 3) for t in times]}")


if __name__ == "__main__":
    main(sys.argv[1:])
