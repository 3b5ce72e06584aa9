"""Where the Monte Carlo commands' work items run: this process, local processes, or a Dask cluster.

`verify`, `rollout --trials` and `trials` each split their work into items (a primitive, a trial, a run) whose
result depends only on the item's arguments (the seed and the item's index or name pick its random stream), and
hand them to `map_items`. Without a cluster address the items run here (`jobs` 1) or in `jobs` local processes;
with one (`tcp://HOST:8786`) they run on the workers of that Dask distributed scheduler, which retries an item
whose worker was lost. Either way the results come back in item order, so the output is the same.

The workers unpickle `fn` by reference (its module and name): they must import the same version of Tandem,
which `map_items` checks before submitting anything.
"""

from __future__ import annotations

import asyncio
import functools
import multiprocessing
import signal
import socket
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tandem.compute.process_settings import one_thread_per_process, parent_death_signal
from tandem.errors import UsageError

T = TypeVar("T")
R = TypeVar("R")

CONNECT_TIMEOUT_S = 5.0
"""How long to try reaching the scheduler before giving up (an unreachable address is an error, not a hang)."""
WORKERS_TIMEOUT_S = 30.0
"""How long to wait for the scheduler to have at least one worker."""


class ClusterError(UsageError):
    """The cluster cannot run the work: unreachable, without workers, or running another Tandem."""


def tandem_version() -> str:
    """The version of Tandem this process runs (called on the workers to compare with the submitter's)."""
    import tandem

    return tandem.__version__


def map_items(
    fn: Callable[[T], R],
    items: Sequence[T],
    jobs: int,
    cluster: str | None = None,
    progress: Callable[[int], None] | None = None,
    label: str = "item",
    start_method: str | None = None,
) -> list[R]:
    """`[fn(item) for item in items]`, computed here, in `jobs` processes or on the Dask cluster `cluster`.

    `start_method`: how the local processes start (`multiprocessing`'s; the platform's default when None).
    Work that opens Zenoh sessions needs "spawn": a process forked from one that had a session deadlocks in
    Zenoh's runtime, which is not fork-safe.

    `fn` must be picklable (a module-level function or a `functools.partial` of one, with picklable arguments)
    and depend only on its argument. `progress(i)` is called in this process as item `i` completes, in
    completion order. The results are in item order whatever the order of completion.

    Raises:
        ClusterError: `cluster` cannot be reached in `CONNECT_TIMEOUT_S`, has no worker, or runs another Tandem.
    """
    done = progress or (lambda _i: None)
    if cluster is not None:
        return _map_dask(fn, items, cluster, done, label)
    if jobs <= 1 or len(items) <= 1:
        out = []
        for i, item in enumerate(items):
            out.append(fn(item))
            done(i)
        return out
    results: dict[int, R] = {}
    context = None if start_method is None else multiprocessing.get_context(start_method)
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(items)), initializer=_worker_start, mp_context=context)
    try:
        futures: dict[Future[R], int] = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for f in as_completed(futures):
            results[futures[f]] = f.result()
            done(futures[f])
    except BaseException:
        # Ctrl-C, SIGTERM (the commands take it as Ctrl-C) or a failed item: the workers go now, not after the
        # items they are on (minutes of a synthesis), and none is left behind.
        _terminate(pool)
        raise
    pool.shutdown()
    return [results[i] for i in range(len(items))]


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the workers at once (SIGTERM, then SIGKILL after 5 s)."""
    # The executor keeps its workers in `_processes` (CPython's, no public handle): taken before the shutdown.
    processes = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=5.0)


def _worker_start() -> None:
    # A forked worker inherits the command's SIGTERM handler, which unwinds like Ctrl-C: the executor's worker
    # loop would catch that as the item's failure and go on. `_terminate`'s SIGTERM is to end the worker.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # A worker that outlived a SIGKILLed parent would go on computing for nobody: it is killed with it.
    parent_death_signal(signal.SIGKILL)
    _one_thread()


def _one_thread() -> None:
    # A worker process shares the cores with the others: the compiled solver's own threads would only contend.
    one_thread_per_process()


def _on_one_thread(fn: Callable[[T], R], item: T) -> R:
    """`fn(item)` on a Dask worker, whose processes share the machine's cores like local ones."""
    _one_thread()
    return fn(item)


def _map_dask(
    fn: Callable[[T], R], items: Sequence[T], address: str, done: Callable[[int], None], label: str
) -> list[R]:
    import distributed

    # distributed is untyped: its client is handled as Any.
    connect: Any = distributed.Client
    completed: Any = distributed.as_completed
    try:
        # A plain TCP connect first: a refused or unroutable address fails here at once (or after the timeout),
        # before Dask starts its IO loop thread.
        host, _, port = address.removeprefix("tcp://").rpartition(":")
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
        # Then Dask's own handshake, in a loop of our own: whatever answers there but a Dask server fails here.
        asyncio.run(asyncio.wait_for(_handshake(address), 2 * CONNECT_TIMEOUT_S))
    except (OSError, TimeoutError) as err:  # refused, unroutable, unknown host, timed out
        msg = f"cannot reach the Dask scheduler at {address}: {err or type(err).__name__}"
        raise ClusterError(msg) from err
    except Exception as err:  # a reply, but not Dask's handshake
        msg = f"cannot reach the Dask scheduler at {address}: what answers there is not one ({type(err).__name__})"
        raise ClusterError(msg) from err
    client = connect(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    try:
        _check_workers(client, address)
        # Explicit keys, unique to this run: tasks of other runs on the same scheduler never alias these.
        run = uuid.uuid4().hex[:12]
        keys = [f"tandem-{label}-{run}-{i}" for i in range(len(items))]
        futures: list[Any] = client.map(functools.partial(_on_one_thread, fn), list(items), key=keys)
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, R] = {}
        try:
            for f in completed(futures, loop=client.loop):
                i = index[f.key]
                results[i] = f.result()
                f.release()
                done(i)
        except BaseException:
            client.cancel(futures)
            raise
        return [results[i] for i in range(len(items))]
    finally:
        client.close()


async def _handshake(address: str) -> None:
    from distributed.comm import core

    connect: Any = core.connect  # untyped
    comm = await connect(address, timeout=CONNECT_TIMEOUT_S)
    await comm.close()


def _check_workers(client: Any, address: str) -> None:
    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except TimeoutError as err:
        msg = f"the Dask scheduler at {address} has no worker after {WORKERS_TIMEOUT_S:g} s"
        raise ClusterError(msg) from err
    mine = tandem_version()
    try:
        theirs: dict[str, str] = client.run(tandem_version)
    except Exception as err:  # a worker that cannot import this module fails here, whatever the cause
        msg = f"the workers of {address} cannot run Tandem (pip install tandem=={mine} on them): {err}"
        raise ClusterError(msg) from err
    other = {w: v for w, v in theirs.items() if v != mine}
    if other:
        listed = ", ".join(f"{w} has {v}" for w, v in sorted(other.items()))
        msg = f"the workers of {address} run another Tandem than this {mine}: {listed}"
        raise ClusterError(msg)
