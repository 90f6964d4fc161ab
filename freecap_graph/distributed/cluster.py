"""The Dask client a batch runs on, and a ``map`` over it for ``chunked``.

With no scheduler address, ``batch_client`` starts a ``distributed.LocalCluster`` on
loopback (worker processes with one thread each, one per available core unless told);
with an address it connects to that scheduler and leaves it as it is. An address that no
Dask scheduler answers within ``connect_timeout_s`` raises ``SchedulerUnreachable``, an
``InputError``, so the CLI prints one line and exits 2.
"""

from __future__ import annotations

import asyncio
import logging
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from freecap_graph.io.errors import InputError

log = logging.getLogger(__name__)


class SchedulerUnreachable(InputError):
    """No Dask scheduler answered at the given address."""


def quiet_dask_logs(level: int = logging.WARNING) -> None:
    """Raise the level of Dask's loggers in this process (for the CLI edge). Importing
    ``distributed`` sets them from its config, so it is imported first."""
    import distributed  # noqa: F401

    logging.getLogger("distributed").setLevel(level)


def default_workers() -> int:
    """Worker processes for a local cluster: the cores this process may run on."""
    from freecap_graph.core.forked import usable_cores

    return usable_cores()


async def _identity(address: str, timeout_s: float) -> dict:
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout_s)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await asyncio.wait_for(comm.read(), timeout_s)
    finally:
        comm.abort()


def check_scheduler(address: str, connect_timeout_s: float = 5.0) -> None:
    """Raise ``SchedulerUnreachable`` unless a Dask scheduler answers at ``address``.

    Probes with one ``identity`` call before a ``Client`` is made, so that a wrong address
    fails fast with one reason (a ``Client`` would retry until its timeout, then report the
    failure again while it is garbage-collected).
    """
    try:
        ident = asyncio.run(asyncio.wait_for(_identity(address, connect_timeout_s),
                                             connect_timeout_s + 1.0))
    except TimeoutError:
        raise SchedulerUnreachable(address, "--scheduler",
                                   f"no Dask scheduler answered within {connect_timeout_s:g} s"
                                   ) from None
    except Exception as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise SchedulerUnreachable(address, "--scheduler",
                                   f"no Dask scheduler reachable ({reason})") from None
    if not isinstance(ident, dict) or ident.get("type") != "Scheduler":
        kind = ident.get("type") if isinstance(ident, dict) else type(ident).__name__
        raise SchedulerUnreachable(address, "--scheduler",
                                   f"not a Dask scheduler (it answered as {kind!r})")


@contextmanager
def batch_client(scheduler: str | None = None, workers: int | None = None,
                 connect_timeout_s: float = 5.0) -> Iterator:
    """A ``distributed.Client``: on ``scheduler`` if given, else on a new ``LocalCluster``
    of ``workers`` single-threaded processes (``default_workers()`` if None), closed on
    exit. An external scheduler and its workers are left running."""
    from distributed import Client, LocalCluster

    if scheduler:
        check_scheduler(scheduler, connect_timeout_s)
        client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
        try:
            log.info("connected to %s (%d workers)", scheduler,
                     len(client.scheduler_info().get("workers", {})))
            yield client
        finally:
            client.close()
        return
    if workers is not None and workers < 1:
        raise InputError("--workers", str(workers), "must be at least 1")
    n = workers or default_workers()
    # Everything on loopback, on free ports (no dashboard: 8787 may be another user's).
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address="127.0.0.1:0",
                           scheduler_kwargs={"dashboard": False}, silence_logs=logging.ERROR)
    try:
        client = Client(cluster, set_as_default=False)
        try:
            log.info("local cluster: %d worker processes at %s", n, cluster.scheduler_address)
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def client_map(client, retries: int = 1) -> Callable[[Callable, Sequence], list]:
    """A ``map_fn`` for ``chunked.solve_chunked`` that runs each call as a Dask task on
    ``client`` (retried ``retries`` times on error; a lost worker's tasks are rerun by the
    scheduler) and returns the results in order."""

    def map_fn(fn: Callable, items: Sequence) -> list:
        # The items go into the task graph rather than being scattered: scattered data dies
        # with its worker, while the scheduler can rerun a task whose inputs it holds.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Sending large graph")
            futures = client.map(fn, list(items), pure=False, retries=retries)
        return client.gather(futures)

    return map_fn
