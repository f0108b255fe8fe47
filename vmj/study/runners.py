"""Where a sweep's tasks run: this process, or a Dask ``distributed`` cluster.

A :class:`Runner` submits a task (``submit`` -> handle, ``gather`` -> its value), shares
a value every task reads (``share``), and ``stream``s many tasks: it pulls them from an
iterator as places free up (at most ``window`` under way, so a plan of many cells does
not hold all of their inputs at once) and yields each result, with the tag it was given,
as it finishes.  :class:`InProcess` runs every task when it is pulled; :class:`DaskRunner`
sends it to a cluster.  A task's numbers depend only on its arguments, so the results
are the same bytes either way.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import Any, Protocol

from vmj.errors import VmjError

__all__ = ["DaskRunner", "InProcess", "Runner", "Task", "dask_runner", "import_distributed"]

#: a task to stream: a tag (returned with the result), the function, its arguments
Task = tuple[Any, Callable[..., Any], tuple[Any, ...]]


class Runner(Protocol):
    def submit(self, fn: Callable[..., Any], *args: Any) -> Any: ...

    def gather(self, handle: Any) -> Any: ...

    def share(self, value: Any) -> Any: ...

    def stream(self, tasks: Iterable[Task]) -> Iterator[tuple[Any, Any]]: ...


class InProcess:
    """Every task runs here, when it is submitted (or pulled)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return fn(*args)

    def gather(self, handle: Any) -> Any:
        return handle

    def share(self, value: Any) -> Any:
        return value

    def stream(self, tasks: Iterable[Task]) -> Iterator[tuple[Any, Any]]:
        for tag, fn, args in tasks:
            yield tag, fn(*args)


def import_distributed() -> Any:
    """The ``distributed`` module (the ``distributed`` extra), imported when used."""
    return importlib.import_module("distributed")


class DaskRunner:
    """Tasks on a ``distributed`` client; ``window`` tasks under way at most.

    ``client`` gives the client (it may wait for a cluster still starting).
    """

    def __init__(self, client: Callable[[], Any], window: int) -> None:
        self._client = client
        self.window = window

    @property
    def client(self) -> Any:
        return self._client()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def gather(self, handle: Any) -> Any:
        return handle.result()

    def share(self, value: Any) -> Any:
        return self.client.scatter(value, broadcast=False)

    def stream(self, tasks: Iterable[Task]) -> Iterator[tuple[Any, Any]]:
        client = self.client  # waits for a cluster still starting (a servo plan shares nothing)
        done = import_distributed().as_completed(loop=client.loop)
        tags: dict[Any, Any] = {}
        for tag, fn, args in tasks:
            future = self.submit(fn, *args)
            tags[future] = tag
            done.add(future)
            while len(tags) >= self.window:
                finished = next(done)
                yield tags.pop(finished), finished.result()
        for finished in done:
            yield tags.pop(finished), finished.result()


def _window(client: Any) -> int:
    """Two tasks a worker under way: one running, one waiting its turn."""
    return max(2, 2 * len(client.scheduler_info().get("workers", {})))


#: the local cluster's workers: one core each; they may start processes of their own (the
#: image source's ``jobs``); and no eager return of freed memory to the system (Dask's
#: MALLOC_TRIM_THRESHOLD_ = 64 KiB made the estimate's numpy temporaries cost twice the
#: CPU time in system calls, measured)
_LOCAL_CONFIG = {
    "distributed.worker.daemon": False,
    "distributed.nanny.pre-spawn-environ": {
        "OMP_NUM_THREADS": 1,
        "MKL_NUM_THREADS": 1,
        "OPENBLAS_NUM_THREADS": 1,
        "NUMBA_NUM_THREADS": 1,
    },
}


def _local_cluster(workers: int, preload: Sequence[str]) -> tuple[Any, Any]:
    """A local cluster of ``workers`` processes importing ``preload`` as they start."""
    dist, dask = import_distributed(), importlib.import_module("dask")
    config = _LOCAL_CONFIG | {"distributed.worker.preload": list(preload)}
    with dask.config.set(config):  # read when the workers are spawned, below
        cluster = dist.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            # no dashboard: dashboard_address=None alone still serves the scheduler's
            # HTTP routes on port 8787 (a busy port: a UserWarning on stderr); on port 0
            # of the loopback the system picks a free port, and dashboard=False leaves
            # only the plain routes (health, metrics) on it
            dashboard_address="127.0.0.1:0",
            scheduler_kwargs={"dashboard": False},
            silence_logs=logging.CRITICAL + 1,  # task errors come back as exceptions
        )
    try:
        return cluster, dist.Client(cluster)
    except BaseException:
        cluster.close()
        raise


@contextmanager
def dask_runner(
    workers: int | None, scheduler: str | None, preload: Sequence[str] = ()
) -> Iterator[DaskRunner]:
    """A client of a new local cluster of ``workers`` processes, or of ``scheduler``.

    The local cluster starts in the background (``distributed`` is imported there
    too): its workers spawn and import ``preload`` (the modules of the tasks) while this
    process does the shared work; the first task waits for them.
    """
    if scheduler is not None:
        dist = import_distributed()
        try:
            client = dist.Client(scheduler, timeout="10s")
        except OSError as exc:  # a time-out, a refused connection
            raise VmjError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        except ValueError as exc:  # an address distributed cannot parse (a port too large)
            raise VmjError(f"not a Dask scheduler address: {scheduler} ({exc})") from None
        with client:
            yield DaskRunner(lambda: client, _window(client))
        return
    if importlib.util.find_spec("distributed") is None:
        import_distributed()  # the missing extra's error, here and now
    n = int(workers or 1)
    with ThreadPoolExecutor(1) as pool:
        started = pool.submit(_local_cluster, n, preload)
        try:
            yield DaskRunner(lambda: started.result()[1], max(2, 2 * n))
        finally:
            if started.cancel() is False and started.exception() is None:
                cluster, client = started.result()
                client.close()
                cluster.close()
