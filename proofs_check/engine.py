"""Independent tasks (ledger claims, sweep points, experiment grid cells) run in one process or
on a dask.distributed cluster, with identical results.

``map_tasks(fn, items, scheduler=...)`` returns ``[fn(item) for item in items]`` in item
order, however it ran:

* ``scheduler=None`` or ``"serial"``: a loop in this process;
* ``"local"``: an embedded ``distributed.LocalCluster`` sized to the machine (one
  single-threaded worker process per core, or ``n_workers``), started for the call and
  closed after it; nothing to start beforehand;
* an address (``"tcp://host:8786"``): an existing scheduler, e.g. one that dask-jobqueue
  started on Slurm (``SLURMCluster(...).scheduler_address``).

Why dask.distributed: tasks here are coarse Python functions of plain arguments (seconds to
minutes each, a few hundred at most), so a scheduler with futures, retries of lost workers
and an embedded local cluster fits; the same call reaches a batch-system cluster through
dask-jobqueue without code changes. Ray would serve as well but brings a larger runtime and
its own object store for no gain at this task size.

Identical results: every task is a pure function of its item (seeds are part of the item),
and the worker sets the same ``LEXISAFE_PROFILE`` and results-directory variables
(``proofs_check.outputs``; and any variables in ``env``) before it runs the task, so a
worker on another machine measures what this process would. Torch and BLAS use one thread
per worker. Progress: a tqdm bar over completed tasks, labelled with
the last finished item (``label(item)``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from tqdm.auto import tqdm

from .outputs import ENV_VARS as OUTPUT_ENV
from .settings import ENV_VAR as PROFILE_ENV

__all__ = ["map_tasks", "SCHEDULER_ENV", "default_workers"]

log = logging.getLogger(__name__)

#: Environment variable naming the default scheduler (``serial``, ``local`` or an address).
SCHEDULER_ENV = "LEXISAFE_SCHEDULER"
#: Variables every task sees as in the calling process (the profile, where results go, the
#: thread counts).
_FORWARDED = (
    PROFILE_ENV,
    *OUTPUT_ENV,
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
)


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _private_sizeof_random() -> None:
    """Give ``dask.sizeof`` its own random generator (in a worker process, once).

    A dask worker runs a task in one thread while its event loop, in another, measures the
    messages it sends with ``dask.sizeof``, which samples large collections with the
    *global* ``random`` module. A hypothesis search in the task seeds that global state and
    checks it around every draw, so the event loop's samples showed up as
    ``HypothesisDeprecationWarning: Do not use the random module inside strategies`` (and
    any task code reading the global state would see another thread's draws). With its own
    ``random.Random`` the event loop no longer touches the task's global state; sizes are
    estimates either way."""
    import random

    import dask.sizeof

    if getattr(dask.sizeof, "random", None) is random:
        dask.sizeof.random = random.Random(0)


class _Task:
    """``fn(item)`` with the caller's environment variables set first (picklable); on a
    cluster (``isolate``), with the worker's ``dask.sizeof`` on its own random generator."""

    def __init__(self, fn: Callable[[Any], Any], env: Mapping[str, str], isolate: bool = False):
        self.fn, self.env, self.isolate = fn, dict(env), isolate

    def __call__(self, item: Any) -> Any:
        os.environ.update(self.env)
        if self.isolate:
            _private_sizeof_random()
        return self.fn(item)


def map_tasks(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    env: Mapping[str, str] | None = None,
    label: Callable[[Any], str] = str,
    desc: str = "tasks",
    progress: bool = True,
) -> list[Any]:
    """``[fn(item) for item in items]``, in item order, run as the module doc says.

    Args:
        fn: a picklable function of one item (a module-level function, or a picklable
            callable); it must not depend on state of this process other than ``env``.
        scheduler: ``None`` (``$LEXISAFE_SCHEDULER``, else serial), ``"serial"``,
            ``"local"`` or a scheduler address.
        n_workers: workers of a local cluster (default: one per core).
        env: extra environment variables every task sees.
        label: names an item in the progress bar.
    """
    items = list(items)
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or "serial"
    task_env = {k: os.environ[k] for k in _FORWARDED if k in os.environ}
    task_env.update(env or {})
    task = _Task(fn, task_env)
    if scheduler == "serial":
        out = []
        bar = tqdm(items, desc=desc, disable=not progress)
        for item in bar:
            bar.set_postfix_str(label(item), refresh=False)
            out.append(task(item))
        return out
    task.isolate = True
    return _distributed(task, items, scheduler, n_workers, label, desc, progress)


def _distributed(
    task: _Task,
    items: Sequence[Any],
    scheduler: str,
    n_workers: int | None,
    label: Callable[[Any], str],
    desc: str,
    progress: bool,
) -> list[Any]:
    from distributed import Client, LocalCluster, as_completed

    # importing distributed sets its logger to INFO with its own stderr handler: its start-up
    # and connection messages are shown only when this module logs at INFO (lexisafe -v)
    if not log.isEnabledFor(logging.INFO):
        logging.getLogger("distributed").setLevel(logging.WARNING)

    cluster = None
    if scheduler == "local":
        n = n_workers or default_workers()
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            env={"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **task.env},
        )
        client = Client(cluster)
        log.info("dask LocalCluster: %d single-threaded workers", n)
    else:
        client = Client(scheduler)
        log.info("dask scheduler %s", scheduler)
    try:
        futures = client.map(task, items, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[Any] = [None] * len(items)
        bar = tqdm(total=len(items), desc=desc, disable=not progress)
        for fut in as_completed(futures):
            i = index[fut.key]
            out[i] = fut.result()
            bar.set_postfix_str(label(items[i]), refresh=False)
            bar.update(1)
        bar.close()
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
