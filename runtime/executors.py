"""Where a campaign's runs execute: this process, a local process pool, or a cluster, behind one
``concurrent.futures.Executor`` interface.

``--executor`` names it:

==========================  ==========================================================================
``local`` (default)         ``--jobs 1``: in this process; ``--jobs J``: a pool of J worker processes
``dask-local``              a ``dask.distributed`` LocalCluster of ``--jobs`` single-threaded worker
                            processes on this machine (to try a cluster setup before pointing at one)
``dask://HOST:PORT``        the ``dask.distributed`` scheduler at HOST:PORT (``tcp://HOST:PORT`` too)
``ray`` / ``ray://HOST:PORT``  Ray: a local instance, or the cluster at that address
==========================  ==========================================================================

Dask and Ray are optional (``pip install 'rhex-servo[cluster]'``); naming one that is not installed is a
one-line :class:`ExecutorError`. A campaign's runs take their random streams from ``SeedSequence.spawn`` by
index, so the results are the same whatever the executor (``tests/integration/test_executors.py``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import Any

LOCAL = "local"


class ExecutorError(ValueError):
    """An executor that cannot be used here: unknown name, package not installed, scheduler unreachable."""


class _RayExecutor(Executor):
    """``submit`` as a Ray task; its ObjectRef's ``future()`` is the concurrent.futures Future."""

    def __init__(self, ray: Any) -> None:
        self._ray = ray
        self._remote: dict[Callable[..., Any], Any] = {}

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self._ray.remote(fn)
        future: Future[Any] = remote.remote(*args, **kwargs).future()
        return future


def _import(name: str, extra: str) -> Any:
    try:
        return __import__(name)
    except ImportError:
        raise ExecutorError(
            f"--executor {extra}: the {name} package is not installed (pip install 'rhex-servo[cluster]')"
        ) from None


@contextlib.contextmanager
def open_executor(spec: str | None, jobs: int = 1, connect_timeout_s: float = 10.0) -> Iterator[Executor | None]:
    """The executor named by ``spec`` (see the module docstring); None means "run in this process".

    Closed (cluster connections, pools, a LocalCluster) when the block ends. A dask scheduler that does not
    answer within ``connect_timeout_s`` is an :class:`ExecutorError` naming its address.
    """
    name = (spec or LOCAL).strip()
    if name == LOCAL:
        if jobs <= 1:
            yield None
            return
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            yield pool
        return
    if name == "dask-local" or name.startswith(("dask://", "tcp://")):
        _import("distributed", name)
        from distributed import Client, LocalCluster

        # distributed ships py.typed but leaves Client/LocalCluster and their methods unannotated
        if name == "dask-local":
            cluster = LocalCluster(  # type: ignore[no-untyped-call]
                n_workers=max(1, jobs), threads_per_worker=1, processes=True, dashboard_address=None
            )
            client = Client(cluster)  # type: ignore[no-untyped-call]
        else:
            address = "tcp://" + name.split("://", 1)[1]
            cluster = None
            try:
                client = Client(address, timeout=connect_timeout_s)  # type: ignore[no-untyped-call]
            except OSError as e:
                raise ExecutorError(f"--executor {name}: no dask scheduler at {address}: {e}") from None
        try:
            yield client.get_executor()  # type: ignore[no-untyped-call]
        finally:
            client.close()  # type: ignore[no-untyped-call]
            if cluster is not None:
                cluster.close()
        return
    if name == "ray" or name.startswith("ray://"):
        ray = _import("ray", name)
        ray.init(address=None if name == "ray" else name, num_cpus=max(1, jobs) if name == "ray" else None)
        try:
            yield _RayExecutor(ray)
        finally:
            ray.shutdown()
        return
    raise ExecutorError(f"--executor {name!r}: expected local, dask-local, dask://HOST:PORT, ray or ray://HOST:PORT")


def ordered_map(
    executor: Executor | None, fn: Callable[[Any], Any], items: list[Any], progress: Callable[[int, int], None] | None
) -> list[Any]:
    """``fn`` over ``items`` on ``executor`` (in this process when None), results in the items' order;
    ``progress(done, total)`` after each result."""
    results: list[Any] = []
    mapped = map(fn, items) if executor is None else executor.map(fn, items)
    for r in mapped:
        results.append(r)
        if progress:
            progress(len(results), len(items))
    return results
