"""Run independent tasks (per-mode factorizations, candidates, multi-starts) locally or on dask.

One entry point, :func:`map_tasks`. The engine hands it a picklable top-level function, a list of
items (one per mode, candidate or start) and a dict of large read-only objects (K, M, ...); it gets the
results back in the order of the items, whichever scheduler ran them:

* ``scheduler=None``: the local default, a plain in-process loop (see :func:`map_tasks` for the
  measurement that chose it). dask is not imported.
* ``"sync"``, ``"threads"``, ``"processes"``: dask's local schedulers.
* a ``dask.distributed.Client``, or an address string such as ``"tcp://10.0.0.5:8786"``: the same call
  on a cluster.

dask is imported only inside :func:`map_tasks` and only when a dask scheduler is asked for, so
``import skfem_update`` has no dask import and no side effect.

Who sends what to it (``update(..., scheduler=...)``):

==============  ==================================  ==========================================
method          tasks                               task function
==============  ==================================  ==========================================
"sbebe"         one per mode and state: Eq. 15      ``linalg.expansion._expand_task``
"greedy"        the same; one per candidate refit;  ``_expand_task``, ``methods.greedy.
                the bound probes in one chunk per   _refit_task``, ``_costs_task``
                worker
"modal",        one per paired mode and Jacobian:   ``linalg.sensitivity._nelson_adjoint_task``
"regions"       the Nelson adjoint
"modal-greedy"  the same; one per candidate LM fit  ``..., methods.modal._candidate_fit``
==============  ==================================  ==========================================

What stays in this process is said where a method is given a scheduler ("sbebe": a
``UserWarning``; the others' docstrings: the eigen-solutions, the greedy swap pass, the region
line searches, which are sequential).

What moves between processes per call (``record()`` measures it: pickle protocol-5 bytes). The
shared objects go to each worker once per call (``client.scatter(..., broadcast=True)``; the tasks
carry only their futures); a task carries its own item and returns its result:

* expansion (``_expand_task``): shared K and M (CSR, about 12 bytes per stored entry of each) and
  the sensor indices; per task in: the measured eigenvalue and the n_M measured values; per task
  out: the expanded shape, the residual and Q, ``(2 + n_M) n`` floats. Measured on V.A (44 DOF,
  8 modes, 7 sensors): 13.0 kB shared per call, 185 B in and 3.4 kB out per task.
* Nelson adjoint (``_nelson_adjoint_task``): shared K, M and the sensor rows; in: the eigenvalue
  and the cluster's shapes (``m n`` floats); out: ``W``, ``n n_rows`` floats. V.A: 13.0 kB shared,
  485 B in, 2.6 kB out.
* greedy candidates: shared the problem (model, data, options) and the round's state; in: a
  parameter index or a chunk of trial tuples; out: a refitted state, or one cost per trial. V.A:
  109 kB shared, 5 B in and 53 kB out per refit; 40-570 B in and 0.2-0.5 kB out per probe chunk.

At 1e5 DOF (``benchmarks/bench_dask.py``): the plate's default update ("regions", 100,016 DOF,
38 sensors) shares 34.2 MB per Jacobian call (K, M, rows; 68 MB sent with 2 workers), a Nelson task
carries 800 kB (its mode's shape) and returns 30.4 MB (``W``); the frame's "sbebe" (100,467 DOF,
40 sensors) shares 36.8 MB per state, an expansion task carries 0.4 kB and returns 33.8 MB. What
comes back dominates: ``W`` and ``Q`` return whole because the element products that use them
run in the calling process.

A worker derives what several of its tasks need once (:func:`task_cache`): the union pattern of
K and M and a factorization whose analysis its next mode reuses (Nelson), the round's trial
evaluator (greedy).
"""
from __future__ import annotations

import contextlib
import contextvars
import itertools
import os
import pickle
import socket
import threading
import time
import uuid
from functools import partial
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping, Sequence

if TYPE_CHECKING:
    from dask.distributed import Client

__all__ = ["map_tasks", "LOCAL_SCHEDULERS", "task_cache", "n_workers", "record", "payload_bytes"]

#: The dask local scheduler names :func:`map_tasks` accepts.
LOCAL_SCHEDULERS = ("sync", "threads", "processes")

_ACCEPTED = ("None (in-process loop), 'sync', 'threads', 'processes', a dask.distributed.Client, "
             "or a scheduler address string such as 'tcp://host:port'")

# Shared objects of the running map_tasks calls, by token. In the calling process (sync / threads)
# map_tasks fills it; in a "processes" worker the pool initializer does, once per worker process.
_SHARED: dict = {}
_SHARED_LOCK = threading.Lock()
_TOKENS = itertools.count()

# Per-call objects that tasks derive from the shared ones (a pencil, a kept factorization, a trial
# evaluator), by call token then name: built by the first task of a call on a process, reused by
# the call's next tasks there. The calling process drops a call's entries when the call returns;
# a worker keeps those of its last _CACHE_CALLS calls (it is not told when a call ends).
_TASK_CACHE: dict = {}
_CACHE_CALLS = 2
_CURRENT = contextvars.ContextVar("skfem_update_map_tasks_token", default=None)

# Open record() logs: every map_tasks call appends what it moved between processes.
_RECORDERS: list = []


def _add_note(exc: BaseException, note: str) -> None:
    """Attach ``note`` to ``exc`` (PEP 678); on Python 3.10 store it in ``__notes__`` by hand."""
    try:
        exc.add_note(note)
    except AttributeError:  # Python < 3.11: no add_note; keep the note where 3.11+ tools look for it
        try:
            notes = list(getattr(exc, "__notes__", ()))
            exc.__notes__ = notes + [note]
        except Exception:  # an exception type that refuses attributes: the type still propagates
            pass


def _call(fn, index, item, shared, token=None):
    """Run ``fn(item, **shared)`` with ``token`` as the current call (for :func:`task_cache`); a
    failure keeps its type and gains a note naming the item index."""
    reset = _CURRENT.set(token)
    try:
        return fn(item, **shared)
    except Exception as exc:
        _add_note(exc, f"raised by map_tasks task for items[{index}]")
        raise
    finally:
        _CURRENT.reset(reset)


def _call_token(fn, index, item, token):
    """Local dask task: look the shared objects up by token (this process or this worker process)."""
    return _call(fn, index, item, _SHARED[token], token)


def _release(obj) -> None:
    """Free what a cached object holds outside Python (a factorization's memory)."""
    free = getattr(obj, "free", None)
    if callable(free):
        free()


def _drop_call(token) -> None:
    with _SHARED_LOCK:
        entries = _TASK_CACHE.pop(token, {})
    for obj in entries.values():
        _release(obj)


def task_cache(name: str, build: Callable[[], Any], scope: Any = None) -> Any:
    """Inside a :func:`map_tasks` task: the object ``name`` of the current call on this process,
    made by ``build()`` the first time a task of the call asks for it here.

    This is how a task derives something once per worker and call from the shared objects (the
    union pattern of K and M, a factorization whose analysis the worker's next mode reuses, the
    trial evaluator of a state) instead of once per task. Outside a task it simply calls ``build``.
    ``scope``: a hashable key that outlives one call (e.g. a token of the state several calls start
    from), so that successive calls on that worker share the object; default: the current call.
    An object with a ``free()`` method is freed when it leaves the cache (in the calling process at
    the end of the call, on a worker when newer calls or scopes replace it)."""
    token = _CURRENT.get()
    if token is None:
        return build()
    token = token if scope is None else ("scope", scope)
    with _SHARED_LOCK:
        per = _TASK_CACHE.get(token)
        if per is None:
            per = _TASK_CACHE[token] = {}
            old = list(_TASK_CACHE)[:-_CACHE_CALLS]
            evicted = [_TASK_CACHE.pop(t) for t in old]
        else:
            evicted = []
        hit = per.get(name)
    for entries in evicted:
        for obj in entries.values():
            _release(obj)
    if hit is None:
        hit = build()
        with _SHARED_LOCK:
            hit = per.setdefault(name, hit)
    return hit


def _new_token() -> tuple:
    return (socket.gethostname(), os.getpid(), next(_TOKENS))


def payload_bytes(obj: object) -> int:
    """Bytes of ``obj`` as pickle protocol 5 sends it (out-of-band buffers counted, not copied;
    cloudpickle where plain pickle fails, as dask does): the size of what a process pool or a dask
    cluster moves for it. -1 when it does not pickle."""
    dumps = [pickle.dumps]
    try:  # what dask falls back to for functions and closures (it ships with distributed)
        import cloudpickle
        dumps.append(cloudpickle.dumps)
    except ImportError:
        pass
    for dump in dumps:
        bufs: list = []
        try:
            head = dump(obj, protocol=5, buffer_callback=bufs.append)
        except Exception:  # noqa: BLE001 - this pickler cannot: try the next, else "size unknown"
            continue
        return len(head) + sum(memoryview(b).nbytes for b in bufs)
    return -1


def n_workers(scheduler: str | Client | None) -> int:
    """How many tasks ``scheduler`` runs at once: 1 in-process and for ``"sync"``, the cores for
    ``"threads"`` / ``"processes"`` (and an address string), the worker threads of a client's
    cluster. For splitting a batch into as many chunks as run in parallel."""
    if scheduler is None or scheduler == "sync":
        return 1
    if isinstance(scheduler, str):
        return max(1, os.cpu_count() or 1)
    if _is_client(scheduler):
        return max(1, int(sum(scheduler.nthreads().values())))
    raise ValueError(f"scheduler must be {_ACCEPTED}; got {scheduler!r}")


@contextlib.contextmanager
def record() -> Iterator[list]:
    """Log what every :func:`map_tasks` call inside the block moved between processes.

    Yields a list that receives one dict per call: ``fn`` (name), ``scheduler`` ("in-process",
    "sync", "threads", "processes" or "distributed"), ``tasks``, ``workers`` (copies of the shared
    objects sent), ``shared_bytes`` (one copy of the shared objects), ``moved_shared_bytes``
    (``shared_bytes`` x workers; 0 in-process), ``item_bytes`` and ``result_bytes`` (summed over the
    tasks; 0 in-process) and ``seconds``. Sizes are :func:`payload_bytes`: pickling costs time, so
    they are measured only inside this block."""
    log: list = []
    _RECORDERS.append(log)
    try:
        yield log
    finally:
        _RECORDERS.remove(log)


def _log_call(fn, items, shared, results, scheduler, seconds) -> None:
    if not _RECORDERS:
        return
    kind = ("in-process" if scheduler is None else scheduler if isinstance(scheduler, str) and "://" not in scheduler
            else "distributed")
    moves = kind not in ("in-process", "sync", "threads")
    workers = n_workers(scheduler) if kind == "distributed" else min(len(items), n_workers(scheduler)) if moves else 0
    one = sum(max(payload_bytes(v), 0) for v in shared.values()) if moves else 0
    entry = dict(fn=getattr(fn, "__name__", repr(fn)), scheduler=kind, tasks=len(items), workers=workers,
                 shared_bytes=one, moved_shared_bytes=one * workers,
                 item_bytes=sum(max(payload_bytes(v), 0) for v in items) if moves else 0,
                 result_bytes=sum(max(payload_bytes(v), 0) for v in results) if moves else 0,
                 seconds=seconds)
    for log in _RECORDERS:
        log.append(entry)


def _install_shared(token, shared):
    """Process-pool initializer: store the shared objects once per worker process (``shared``: the
    dict, or its cloudpickle bytes: a model may hold closures plain pickle refuses)."""
    if isinstance(shared, bytes):
        import cloudpickle
        shared = cloudpickle.loads(shared)
    _SHARED[token] = shared


def _call_distributed(index, item, fn=None, shared=None, token=None):
    """Distributed task: ``shared`` arrives with the scattered futures already resolved to data (the
    worker's one copy: every task of the call on that worker gets the same objects)."""
    return _call(fn, index, item, shared, token)


def _import_dask(scheduler, distributed: bool = False):
    try:
        import dask  # noqa: F401
        if distributed:
            import distributed as _distributed  # noqa: F401
    except ImportError as e:
        raise ImportError(f"dask is required for scheduler={scheduler!r}; "
                          "pip install skfem-update[distributed]") from e


def _is_client(obj) -> bool:
    """True for a ``dask.distributed.Client``, without importing distributed when it is absent."""
    if not any(c.__module__.split(".")[0] == "distributed" for c in type(obj).__mro__):
        return False
    from distributed import Client
    return isinstance(obj, Client)


def _run_serial(fn, items, shared):
    token = _new_token()
    try:
        return [_call(fn, i, item, shared, token) for i, item in enumerate(items)]
    finally:
        _drop_call(token)


def _run_local_dask(fn, items, shared, scheduler):
    import dask

    token = _new_token()
    tasks = [dask.delayed(_call_token, pure=False)(fn, i, item, token) for i, item in enumerate(items)]
    pool = None
    try:
        if scheduler == "processes":
            from concurrent.futures import ProcessPoolExecutor

            from dask.multiprocessing import get_context
            from dask.system import CPU_COUNT

            # dask's own pool would pickle the shared objects into every task; this one receives
            # them once per worker process through the initializer, in dask's multiprocessing
            # context (spawn unless configured), after dask's own worker set-up where it exists.
            try:
                import cloudpickle
                payload = cloudpickle.dumps(shared)
            except ImportError:  # dask without cloudpickle: plain pickle through the pool
                payload = shared
            init = partial(_install_shared, token, payload)
            try:
                from dask.multiprocessing import initialize_worker_process
            except ImportError:  # older dask: no worker set-up hook
                pass
            else:
                init = partial(initialize_worker_process, user_initializer=init)
            pool = ProcessPoolExecutor(max(1, min(CPU_COUNT, len(items))), mp_context=get_context(),
                                       initializer=init)
            # chunksize=1: dask's default (6) would batch six heavy tasks onto one worker.
            return list(dask.compute(*tasks, scheduler="processes", pool=pool, chunksize=1))
        with _SHARED_LOCK:
            _SHARED[token] = shared
        return list(dask.compute(*tasks, scheduler=scheduler))
    finally:
        with _SHARED_LOCK:
            _SHARED.pop(token, None)
        _drop_call(token)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


def _run_client(fn, items, shared, client):
    # Each large object goes to every worker once (broadcast); the tasks carry only its future.
    # Wrapped in a list so that a list/dict value is scattered as one object, not element-wise.
    shared_futures = {name: client.scatter([value], broadcast=True, hash=False)[0]
                      for name, value in shared.items()}
    futures = []
    try:
        # keys named by the task function (the dashboard's and the task stream's task prefix)
        call = uuid.uuid4().hex
        keys = [f"{getattr(fn, '__name__', 'task')}-{call}-{i}" for i in range(len(items))]
        futures = client.map(_call_distributed, range(len(items)), items, fn=fn, shared=shared_futures,
                             token=_new_token(), key=keys)
        return client.gather(futures)
    finally:
        client.cancel(futures + list(shared_futures.values()))


def map_tasks(fn: Callable[..., Any], items: Sequence[Any], scheduler: str | Client | None = None,
              shared: Mapping[str, Any] | None = None) -> list:
    """Apply ``fn(item, **shared)`` to every item, locally or on dask; results in item order.

    Parameters
    ----------
    fn : callable
        A picklable top-level function ``fn(item, **shared) -> result`` (a lambda or a closure works
        with ``None``, ``"sync"`` and ``"threads"`` only).
    items : iterable
        One entry per task (a mode, a candidate, a start point).
    scheduler : None, str or dask.distributed.Client, optional
        * ``None`` (default): an in-process loop; dask is not needed.
        * ``"sync"``, ``"threads"``, ``"processes"``: dask's local schedulers (one thread; a thread
          pool; a process pool, one worker per core, at most one per item).
        * a ``dask.distributed.Client``: run on that client's cluster (the client stays open).
        * an address string containing ``"://"`` (``"tcp://host:port"``): connect a client to that
          scheduler, run, and close the client afterwards.
    shared : dict, optional
        Large read-only objects (sparse K, M, dense arrays) passed to ``fn`` as keyword arguments.
        They are sent once per worker, not once per task: passed by reference in-process (``None``,
        ``"sync"``, ``"threads"``; do not modify them in ``fn``), handed to each worker process once by
        the pool initializer (``"processes"``), and ``client.scatter(..., broadcast=True)`` to every
        worker of a cluster, the tasks carrying only the futures.

    Returns
    -------
    list
        ``[fn(items[0], **shared), fn(items[1], **shared), ...]``.

    Raises
    ------
    ValueError
        If ``scheduler`` is none of the accepted values.
    ImportError
        If a dask scheduler is requested and dask (or, for a cluster, distributed) is not installed.
    Exception
        An exception raised by a task propagates with its own type (not a dask wrapper), with a note
        ``raised by map_tasks task for items[i]`` (PEP 678; stored in ``__notes__`` on Python 3.10).
        When several tasks fail, one of their exceptions is raised (in-process: the first in item
        order); the remaining tasks of a cluster run are cancelled.

    Notes
    -----
    Why the default is an in-process loop. ``benchmarks/bench_parallel.py`` on the reference machine
    (2 cores, shared with other jobs: load average 2-12 during the runs, so wall times moved by 2x
    between runs), r = 6 tasks, each ``splu(K - lam_i M)`` of a clamped plane-stress P1 plate
    (``MeshTri.init_tensor``, ``plane_stress_forms``) and ``lu.solve`` of an (n, 38) right-hand side,
    all through this function; wall seconds, best of 2 (the LocalCluster is warm: workers started,
    scattering K, M, B timed)::

        free DOF  BLAS thr  load   serial  "threads"  "processes"  LocalCluster(2 procs x 1 thr)
        19 800    default   2-5     6.50     9.06       11.72          5.31
        19 800    default   8-10    9.81     6.06       13.60         12.28
        19 800    1         12      9.11     9.06       25.57          5.91
        99 904    default   5       31.0     40.6       11.1           11.0
        99 904    default   11     155.1    184.4       94.6           92.1
        99 904    1         10-12   52.7     80.1      103.4           80.8

    * Threads give nothing: ``splu`` releases the GIL around SuperLU, but SuperLU's every internal
      malloc/free takes it back (scipy records the pointers in a Python dict), so two factorizations in
      two threads ran 0.6-1.0x as fast as one after the other (five probes), and ``"threads"``
      used the loop's CPU time (2.4 s vs 2.3 s, third row) without a wall-clock gain in 4 runs of 5.
    * Processes overlap, but each call spawns fresh interpreters that import numpy, scipy and this
      package (seconds on a loaded machine): a loss at 2e4 DOF. At 1e5 DOF they gained 1.6-2.8x over
      a loop slowed by BLAS threads (next point), and lost 0.5x against a loop with 1 BLAS thread at
      load 10-12. A warm cluster pays no spawn: 1.2-1.5x at 2e4 DOF in 2 runs of 3; at 1e5 DOF
      1.7-2.8x against the BLAS-threaded loop, 0.65x against the 1-thread loop.
    * BLAS threads matter more than the scheduler: SuperLU calls BLAS on small supernodes, and
      OpenBLAS with 2 threads made the same serial loop cost 3x the CPU time (7.5 s vs 2.3 s at 2e4
      DOF; 155 s vs 53 s wall at 1e5 DOF, same load). distributed's workers always run with 1 BLAS
      thread (its nanny sets ``OPENBLAS_NUM_THREADS=1``), which is part of their lead in the rows
      with the default; the same loop inside one warm worker ran 1.2-2.1x faster than in process
      (1.2-1.5x with 1 BLAS thread in both).

    The default can not tell a 1e5-DOF factorization from a cheap task, and no parallel route won
    robustly against a 1-BLAS-thread loop on this loaded 2-core machine, so it runs in process,
    imports nothing and starts no subprocess. Ask for ``"processes"`` or a cluster when cores are idle
    and the factorizations large (a cluster for repeated calls: workers stay up); for in-process
    ``splu`` loops, run with ``OPENBLAS_NUM_THREADS=1``.

    Dependency: dask stays in the ``distributed`` extra (``pip install skfem-update[distributed]``,
    which installs ``dask[distributed]``) rather than a required dependency, because the default
    path does not use it; every dask scheduler, local or distributed, needs only that extra.

    Examples
    --------
    One factorize-and-solve per shift, K and M shared by all tasks:

    >>> import numpy as np, scipy.sparse as sp
    >>> from scipy.sparse.linalg import splu
    >>> def shifted_solve(lam, K, M, b):
    ...     return splu((K - lam * M).tocsc()).solve(b)
    >>> K, M = sp.diags([4.0, 5.0, 6.0], format="csc"), sp.identity(3, format="csc")
    >>> x = map_tasks(shifted_solve, [1.0, 2.0], scheduler="sync", shared={"K": K, "M": M, "b": np.ones(3)})
    >>> [round(float(v.sum()), 4) for v in x]  # 1/3 + 1/4 + 1/5, 1/2 + 1/3 + 1/4
    [0.7833, 1.0833]
    >>> map_tasks(abs, [-1, 2, -3])
    [1, 2, 3]
    >>> map_tasks(abs, [1], scheduler="gpu")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: scheduler must be None (in-process loop), 'sync', ..., or a scheduler address ...; got 'gpu'
    """
    items = list(items)
    shared = {} if shared is None else dict(shared)
    t0 = time.perf_counter()
    out = _dispatch(fn, items, shared, scheduler)
    _log_call(fn, items, shared, out, scheduler, time.perf_counter() - t0)
    return out


def _dispatch(fn, items: list, shared: dict, scheduler) -> list:
    """Run the tasks on the scheduler :func:`map_tasks` was given."""
    if scheduler is None:
        return _run_serial(fn, items, shared)
    if isinstance(scheduler, str):
        if scheduler in LOCAL_SCHEDULERS:
            _import_dask(scheduler)
            if not items:
                return []
            return _run_local_dask(fn, items, shared, scheduler)
        if "://" in scheduler:
            _import_dask(scheduler, distributed=True)
            if not items:
                return []
            from distributed import Client

            with Client(scheduler, set_as_default=False) as client:
                return _run_client(fn, items, shared, client)
        raise ValueError(f"scheduler must be {_ACCEPTED}; got {scheduler!r}")
    if _is_client(scheduler):
        if not items:
            return []
        return _run_client(fn, items, shared, scheduler)
    raise ValueError(f"scheduler must be {_ACCEPTED}; got {scheduler!r}")
