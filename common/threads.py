"""How many threads the numerical libraries may start: set once, at a process's entry, before numpy loads.

The calibration's matrices are small (4x4 blocks, a few hundred rows by 4 to 64 columns): OpenBLAS's threads cost
more than they give there, and its idle threads spin on a core the detection workers or the recorder want.
Measured on the 7,000 + 300 pose core (``benchmarks/bench_calib.py``, a shared 2-core machine): ``refined`` took
0.59 s of CPU with one BLAS thread and 1.35 s with OpenBLAS's default of one per core, for no gain in wall time.
The parallel work of the station is coarse instead: one detection worker per core, one calibration per Dask
worker.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

#: the environment variables of the BLAS / OpenMP builds numpy and OpenCV may load
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


def limit_blas_threads(threads: int = 1) -> None:
    """Limit BLAS / OpenMP to ``threads`` per process unless the user set a variable already (then it wins).

    Takes effect only before numpy is first imported in this process; child processes inherit it.
    """
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, str(threads))


@contextmanager
def blas_threads_limited(threads: int = 1) -> Iterator[None]:
    """Within the block, BLAS runs on ``threads`` threads (threadpoolctl), unless a variable of
    :data:`THREAD_VARIABLES` is set (by the user, or by :func:`limit_blas_threads` at the process's entry: then
    it wins and nothing changes).

    For the calibration called as a library from a process that started with OpenBLAS's default of one thread per
    core: the 7,000 + 300 pose calibration (``benchmarks/bench_calib.py``'s data, ``refined``) took 0.50 s of CPU
    and 0.58 s wall with two threads against 0.25 s and 0.30 s with one (the shared 2-core machine at load 3).
    Costs about 0.4 ms.
    """
    if any(name in os.environ for name in THREAD_VARIABLES):
        yield
        return
    from threadpoolctl import threadpool_limits  # only where a limit is applied

    with threadpool_limits(limits=threads, user_api="blas"):
        yield
