"""The Dask executor behind ``station calibrate-many`` and the paper-experiment sweeps (``--scheduler``).

Without a scheduler address, a local cluster of worker processes (one thread each) bound to 127.0.0.1 with no
dashboard; with one, a client of that existing ``dask.distributed`` scheduler, whose workers need this project
installed and, for files, the same paths. Either is closed when the ``with`` block ends.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from types import ModuleType
from typing import TYPE_CHECKING, TypeVar

from station.errors import StationError

if TYPE_CHECKING:
    from dask.distributed import Client

log = logging.getLogger(__name__)
T = TypeVar("T")
R = TypeVar("R")

#: how long connecting to a given scheduler may take before the command gives up
CONNECT_TIMEOUT_S = 10.0


class ClusterError(StationError):
    """The Dask scheduler cannot be reached, or the local cluster does not start."""


@contextmanager
def dask_client(
    scheduler: str | None = None, workers: int | None = None, *, pickle_by_value: Sequence[ModuleType] = ()
) -> Iterator[Client]:
    """A ``dask.distributed`` client: of ``scheduler`` (an address such as ``tcp://10.0.0.5:8786``), else of a
    local cluster of ``workers`` processes (default: one per core).

    ``pickle_by_value``: modules the workers cannot import (a script loaded from a file, like the benchmarks):
    their functions and classes travel with the tasks (cloudpickle), the packages they import must be installed.
    """
    import cloudpickle
    from dask.distributed import Client, LocalCluster

    # distributed logs every connection at INFO; the station's -vv (DEBUG) still shows them
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("distributed").setLevel(logging.WARNING)
    for module in pickle_by_value:
        cloudpickle.register_pickle_by_value(module)
    cluster = None
    try:
        try:
            if scheduler is None:
                n = workers or os.cpu_count() or 1
                # Loopback only, any free port, no dashboard (its HTTP server, for health checks, on loopback too).
                cluster = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
                    dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                    worker_dashboard_address=None, silence_logs=logging.ERROR,
                )  # fmt: skip
                client = Client(cluster)
                log.info("local Dask cluster of %d worker processes at %s", n, cluster.scheduler_address)
            else:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
                log.info("connected to the Dask scheduler at %s", scheduler)
        except OSError as exc:  # also TimeoutError: no scheduler there
            where = f"the Dask scheduler at {scheduler}" if scheduler else "a local Dask cluster"
            raise ClusterError(f"cannot use {where}: {exc}") from None
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
        for module in pickle_by_value:
            cloudpickle.unregister_pickle_by_value(module)


def _call_pickled(payload: bytes) -> bytes:
    import cloudpickle

    fn, item = cloudpickle.loads(payload)
    return bytes(cloudpickle.dumps(fn(item)))


def map_by_value(client: Client, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
    """``[fn(item) for item in items]`` on the client's workers, in order, with ``fn``, the items and the results
    serialised by cloudpickle: together with ``dask_client(pickle_by_value=...)`` for functions and classes of a
    module the workers cannot import (Dask itself pickles such a task by reference when the client can)."""
    import cloudpickle

    payloads = [cloudpickle.dumps((fn, item)) for item in items]
    futures = client.map(_call_pickled, payloads, pure=False)
    return [cloudpickle.loads(f.result()) for f in futures]
