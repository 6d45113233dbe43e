"""Where an experiment's missions run: local processes, or a Dask distributed cluster.

``local`` is what the experiments have always done: a ``ProcessPoolExecutor`` of ``jobs``
processes on this machine (or the missions one after the other in this process when
``jobs`` is 1). ``dask`` hands the same jobs to a Dask distributed scheduler: a
``LocalCluster`` of ``jobs`` single-threaded worker processes started here, or the running
scheduler at ``address`` (``dask scheduler`` / ``dask worker``, docs/scale.md), whose
workers may be on other machines.

Either way a mission is tried at most ``tries`` times, and one that never succeeds comes
back as a failure with its error instead of ending the experiment or going missing: a
mission that raises is retried (the engine's own retries), and so is one whose worker
process died under it (the local pool counts a try against every mission in flight when
one of its processes dies, since it cannot tell which killed it; Dask's scheduler keeps that
count itself, per task, as ``allowed-failures``). Results come back in the order they
finish, to the one process that writes the results store.
"""

from __future__ import annotations

import logging
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from sitl.missions.store import code_commit

__all__ = ["ENGINES", "DEFAULT_TRIES", "Outcome", "flown", "run_tasks"]

#: The engines an experiment runs on (``--engine``).
ENGINES = ("local", "dask")
#: How many times a mission is tried before it is recorded as failed.
DEFAULT_TRIES = 3

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Outcome:
    """How task ``index`` ended: its ``row`` (None if it failed) and the commit of the code
    that flew it, after ``tries`` tries; ``error`` says why it failed."""

    index: int
    row: dict | None
    commit: str
    tries: int
    error: str | None = None


def flown(fn: Callable[[Any], dict], task: Any) -> tuple[dict, str]:
    """``fn(task)`` and the commit of the code that ran it, on the worker: a cluster's
    workers may hold other code than the process that asked."""
    return fn(task), code_commit()


def _error(e: BaseException) -> str:
    """The end of a failure's traceback: enough to find the fault, short enough for a row."""
    text = "".join(traceback.format_exception(e)).strip()
    return text if len(text) <= 4000 else "…" + text[-4000:]


def run_tasks(fn: Callable[[Any], dict], tasks: Sequence[Any], *, engine: str = "local",
              jobs: int = 1, address: str | None = None,
              tries: int = DEFAULT_TRIES) -> Iterator[Outcome]:
    """Run ``fn`` on every task on ``engine``; yield each :class:`Outcome` as it ends.

    ``fn`` and the tasks must pickle (a module-level function and plain data), and ``fn``'s
    module must be importable on the workers. ``address`` (``dask`` only) is a running
    scheduler's; without it ``dask`` starts a ``LocalCluster`` of ``jobs`` workers and
    closes it at the end.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if tries < 1:
        raise ValueError(f"tries must be at least 1, got {tries}")
    if address is not None and engine != "dask":
        raise ValueError("an address is a Dask scheduler's: it needs engine dask")
    if not tasks:
        return iter(())
    if engine == "dask":
        return _run_dask(fn, tasks, max(jobs, 1), address, tries)
    if jobs <= 1:
        return _run_here(fn, tasks, tries)
    return _run_pool(fn, tasks, jobs, tries)


def _run_here(fn: Callable[[Any], dict], tasks: Sequence[Any], tries: int) -> Iterator[Outcome]:
    for i, t in enumerate(tasks):
        for k in range(1, tries + 1):
            try:
                row, commit = flown(fn, t)
            except Exception as e:  # a mission's fault is its row's, not the experiment's
                if k == tries:
                    yield Outcome(i, None, code_commit(), k, _error(e))
            else:
                yield Outcome(i, row, commit, k)
                break


def _run_pool(fn: Callable[[Any], dict], tasks: Sequence[Any], jobs: int,
              tries: int) -> Iterator[Outcome]:
    # No more in the pool than it has processes: every submitted mission is then in
    # flight, and a dead process's collateral is at most the missions running beside it.
    todo, tried = deque(range(len(tasks))), [0] * len(tasks)
    while todo:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            running: dict[Future, int] = {}
            broken = False
            while (todo and not broken) or running:
                while todo and not broken and len(running) < jobs:
                    i = todo.popleft()
                    try:
                        running[pool.submit(flown, fn, tasks[i])] = i
                    except BrokenProcessPool:
                        todo.appendleft(i)
                        broken = True
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for f in done:
                    i = running.pop(f)
                    try:
                        row, commit = f.result()
                    except BrokenProcessPool:
                        broken = True
                        err = "a worker process died while this mission was in flight"
                    except Exception as e:
                        err = _error(e)
                    else:
                        yield Outcome(i, row, commit, tried[i] + 1)
                        continue
                    tried[i] += 1
                    if tried[i] >= tries:
                        yield Outcome(i, None, code_commit(), tried[i], err)
                    else:
                        todo.appendleft(i)
            if broken:
                _log.warning("a worker process died: starting the pool again, %d missions "
                             "to go", len(todo))


def _run_dask(fn: Callable[[Any], dict], tasks: Sequence[Any], jobs: int, address: str | None,
              tries: int) -> Iterator[Outcome]:
    import dask
    from distributed import Client, KilledWorker, LocalCluster, as_completed

    cluster = None
    # A worker that dies under a task makes the scheduler suspect the task; past
    # allowed-failures it gives up on it (KilledWorker). A scheduler started here takes the
    # bound from this setting; a running one has its own (docs/scale.md).
    with dask.config.set({"distributed.scheduler.allowed-failures": tries - 1}):
        if address is None:
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(address if address is not None else cluster)
    def tries_of(key: str, dask_scheduler: Any = None) -> tuple[int, int] | None:
        # On the scheduler (defined here so that it travels by value: a scheduler need not
        # have this package): the workers that died running the task, and its retries used.
        ts = dask_scheduler.tasks.get(key)
        if ts is None:
            return None
        return int(getattr(ts, "suspicious", 0)), tries - 1 - int(getattr(ts, "retries", 0))

    try:
        prefix = f"mission-{uuid.uuid4().hex[:8]}"
        futs = {client.submit(flown, fn, t, key=f"{prefix}-{i}", retries=tries - 1,
                              pure=False): i for i, t in enumerate(tasks)}
        for f in as_completed(futs):
            i = futs[f]
            try:
                count = client.run_on_scheduler(tries_of, f.key)
            except Exception:  # a scheduler that will not run it: the count is unknown
                count = None
            died, used = count if count is not None else (0, 0)
            try:
                row, commit = f.result()
            except KilledWorker as e:
                n = died + used if count is not None else tries
                yield Outcome(i, None, code_commit(), n,
                              f"its worker died each of the {died or n} times it was tried "
                              f"({e})")
            except Exception as e:
                n = died + used + 1 if count is not None else tries
                yield Outcome(i, None, code_commit(), n, _error(e))
            else:
                yield Outcome(i, row, commit, died + used + 1)
            f.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
