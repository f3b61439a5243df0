"""Sweeps: run one function over many trials through any ``concurrent.futures.Executor``.

An experiment is a list of independent trials, so it scales out by handing the trials to an
executor: serial in this process, a local process pool, or a ``dask.distributed`` cluster
(``Client.get_executor()``), so a user who outgrows one machine points the same command at a
Dask scheduler. Results come back in item order whatever the executor, and a trial draws its
random numbers from its own seed (:func:`seeded_items`), never from a generator shared between
trials, so the numbers do not depend on the executor, the number of workers or the completion
order.

Examples
--------
>>> def trial(seed):
...     return float(np.random.default_rng(seed).normal())
>>> serial = map_trials(trial, seeded_items(0, 4))
>>> serial == [trial(s) for s in seeded_items(0, 4)]
True
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import numpy as np

from uvsopt.errors import InputError, InputTypeError

__all__ = ["map_trials", "seeded_items", "LOCAL_DASK_MEMORY_LIMIT"]

logger = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

#: Memory limit per worker of the cluster started by ``dask="local"``: a trial holds one
#: simulated world and a database of a few thousand samples, far below this.
LOCAL_DASK_MEMORY_LIMIT = "2GiB"

# Bits of entropy per trial seed: as many as a SeedSequence pools, so seeds drawn for
# different trials collide with negligible probability.
_SEED_WORDS = 4


def one_blas_thread() -> Any:
    """A context in which BLAS uses one thread: for a trial worker whose matrices are tiny
    (workers that each start a BLAS thread per core oversubscribe the machine, and servo step
    times come out several times too long). A no-op without ``threadpoolctl`` (a dev
    dependency, through scikit-learn)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1)


def seeded_items(seed: int | None, n: int) -> list[int]:
    """Independent per-trial seeds spawned from one seed (``numpy.random.SeedSequence.spawn``).

    Each seed is a plain ``int`` (128 bits of the spawned child's state), so it pickles to any
    worker, prints in a log, and is accepted wherever an ``rng`` is (``as_rng``,
    ``np.random.default_rng``). Giving every trial its own seed is what makes a sweep's numbers
    independent of the executor that ran it.

    Parameters
    ----------
    seed : int or None
        The sweep's seed, >= 0; None draws fresh entropy (not reproducible).
    n : int
        Number of trials, >= 0.

    Returns
    -------
    list of int, length n
        Trial ``i``'s seed; the first ``n`` seeds for ``n`` trials are the same for any larger
        ``n`` (growing a sweep keeps the trials already run).

    Examples
    --------
    >>> a = seeded_items(7, 3)
    >>> a == seeded_items(7, 5)[:3], len(set(a))
    (True, 3)
    """
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
    ):
        raise InputTypeError(f"seed must be an int or None, got {type(seed).__name__}: {seed!r}")
    if seed is not None and seed < 0:
        raise InputError(f"seed must be >= 0, got {seed!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise InputTypeError(f"n must be an int, got {type(n).__name__}: {n!r}")
    if n < 0:
        raise InputError(f"n must be >= 0, got {n!r}")
    children = np.random.SeedSequence(None if seed is None else int(seed)).spawn(int(n))
    return [
        int.from_bytes(c.generate_state(_SEED_WORDS, np.uint32).tobytes(), "little")
        for c in children
    ]


def map_trials(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    dask: str | None = None,
    progress: bool = False,
    desc: str = "trials",
) -> list[R]:
    """``[fn(item) for item in items]``, run serially, on a process pool or on Dask.

    Parameters
    ----------
    fn : callable
        One trial, ``fn(item) -> result``. For a process pool or Dask it must be picklable (a
        module-level function, or a ``functools.partial`` of one), and so must the items and
        the results. It should draw random numbers only from its item (see
        :func:`seeded_items`).
    items : iterable
        The trials' inputs (consumed once).
    executor : concurrent.futures.Executor, optional
        Run on this executor; it is left open (the caller owns it).
    workers : int, optional
        None or 1: serial, in this process. > 1: a local ``ProcessPoolExecutor`` of that many
        processes (at most one per item), shut down at the end. With ``dask="local"``: the
        number of Dask workers.
    dask : str, optional
        ``"local"``: start a local Dask cluster (worker processes, one thread each,
        :data:`LOCAL_DASK_MEMORY_LIMIT` each, no dashboard, on 127.0.0.1) for this call and
        close it at the end. Otherwise the address of a running Dask scheduler
        (``"tcp://host:8786"``), whose workers run the trials.
    progress : bool
        Show a ``tqdm`` progress bar (on stderr) advancing as trials finish.
    desc : str
        The progress bar's label.

    Returns
    -------
    list
        ``fn(item)`` for every item, in item order.

    Raises
    ------
    InputError, InputTypeError
        Bad arguments: ``fn`` not callable, more than one of ``executor``, ``workers > 1``
        and a Dask address, a bad ``workers`` or ``dask`` value, Dask not installed or its
        scheduler unreachable.
    Exception
        The first exception raised by a trial (the first in item order when serial, the first
        to be collected otherwise) is re-raised as it is, with a note naming the item that
        raised it; the trials not started yet are cancelled.

    Examples
    --------
    >>> map_trials(abs, [-2, 3, -1])
    [2, 3, 1]
    """
    if not callable(fn):
        raise InputTypeError(f"fn must be callable, got {type(fn).__name__}: {fn!r:.60}")
    if executor is not None and not isinstance(executor, cf.Executor):
        raise InputTypeError(
            "executor must be a concurrent.futures.Executor (e.g. ProcessPoolExecutor(4) or "
            f"a dask Client's get_executor()), got {type(executor).__name__}"
        )
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
    ):
        raise InputTypeError(f"workers must be an int or None, got {type(workers).__name__}")
    if workers is not None and workers < 1:
        raise InputError(f"workers must be >= 1, got {workers!r}")
    if dask is not None and not isinstance(dask, str):
        raise InputTypeError(
            f"dask must be 'local' or a scheduler address string, got {type(dask).__name__}"
        )
    if dask is not None and not dask.strip():
        raise InputError("dask must be 'local' or a scheduler address, got an empty string")
    parallel = workers is not None and workers > 1
    remote = dask is not None and dask != "local"
    if executor is not None and (parallel or dask is not None):
        raise InputError(
            "give at most one of executor, workers > 1 and dask: an executor given by the "
            f"caller already decides where trials run (got workers={workers!r}, dask={dask!r})"
        )
    if remote and parallel:
        raise InputError(
            f"workers={workers!r} applies to a local pool or dask='local'; the Dask cluster at "
            f"{dask!r} has its own workers"
        )
    items = list(items)
    if not items:
        return []
    with contextlib.ExitStack() as stack:
        # How to drop the trials not started when one fails: an executor made here is shut
        # down; the caller's stays open, so only its futures are cancelled.
        owned = executor is None
        if executor is None and dask is not None:
            executor = stack.enter_context(_dask_executor(dask, workers))
        elif executor is None and parallel:
            n_proc = min(int(workers), len(items))  # type: ignore[arg-type]
            logger.debug("map_trials: %d trials on %d processes", len(items), n_proc)
            executor = stack.enter_context(cf.ProcessPoolExecutor(n_proc))
        bar = stack.enter_context(_progress_bar(progress, len(items), desc))
        if executor is None:
            results = _run_serial(fn, items, bar)
        else:
            results = _run_on(executor, fn, items, bar, owned)
    return results


def _note(e: BaseException, i: int, n: int, item: Any) -> None:
    e.add_note(f"map_trials: raised by fn(items[{i}]) (trial {i + 1} of {n}), item = {item!r:.200}")


def _run_serial(fn: Callable[[T], R], items: list[T], bar: Any) -> list[R]:
    out = []
    for i, item in enumerate(items):
        try:
            out.append(fn(item))
        except Exception as e:
            _note(e, i, len(items), item)
            raise
        bar.update(1)
    return out


def _run_on(
    executor: cf.Executor, fn: Callable[[T], R], items: list[T], bar: Any, owned: bool
) -> list[R]:
    futures = {executor.submit(fn, item): i for i, item in enumerate(items)}
    results: list[Any] = [None] * len(items)
    try:
        for fut in cf.as_completed(futures):
            i = futures[fut]
            try:
                results[i] = fut.result()
            except Exception as e:
                _note(e, i, len(items), items[i])
                raise
            bar.update(1)
    except BaseException:
        # Also on KeyboardInterrupt: trials not started yet are dropped, not run to the end.
        # Shutting down an executor of our own cancels them on its side; cancelling Dask's
        # futures one by one races with its own bookkeeping and logs spurious errors.
        if isinstance(executor, cf.ProcessPoolExecutor) and owned:
            executor.shutdown(wait=False, cancel_futures=True)
        elif owned:
            executor.shutdown(wait=False)  # a Dask ClientExecutor: cancels on the cluster
        else:
            for fut in futures:
                fut.cancel()
        raise
    return results


@contextlib.contextmanager
def _progress_bar(show: bool, total: int, desc: str) -> Iterator[Any]:
    if not show:
        yield _NoBar()
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit="trial") as bar:
        yield bar


class _NoBar:
    def update(self, n: int) -> None:
        pass


@contextlib.contextmanager
def _dask_executor(address: str, workers: int | None) -> Iterator[cf.Executor]:
    """A Dask client's executor, closing the client (and a local cluster) afterwards."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise InputError(
            f"dask={address!r} needs dask.distributed: pip install 'dask[distributed]' ({e})"
        ) from e
    with contextlib.ExitStack() as stack:
        if address == "local":
            n = workers if workers is not None else min(4, os.cpu_count() or 1)
            logger.debug("map_trials: starting a local Dask cluster of %d workers", n)
            target: Any = stack.enter_context(
                LocalCluster(
                    n_workers=int(n),
                    threads_per_worker=1,
                    processes=True,
                    memory_limit=LOCAL_DASK_MEMORY_LIMIT,
                    host="127.0.0.1",
                    dashboard_address=None,
                    silence_logs=logging.WARNING,
                )
            )
        else:
            target = address
        try:
            client = stack.enter_context(Client(target, set_as_default=False))
        except (OSError, TimeoutError) as e:
            raise InputError(
                f"dask: cannot reach a Dask scheduler at {address!r} ({type(e).__name__}: {e})"
            ) from e
        # pure=False: every item is its own task even when two items are equal, as with a
        # process pool (Dask would otherwise run equal calls once and share the result).
        yield client.get_executor(pure=False)
