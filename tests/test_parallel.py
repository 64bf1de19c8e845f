"""map_tasks: same results on every scheduler, shared objects reach the workers, errors keep their type.

One LocalCluster on loopback for the module (fixture), used both as a Client and by its address.
"""
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from skfem_update.parallel import map_tasks

pytest.importorskip("dask")
pytest.importorskip("distributed")


# --- task functions: top level, so that they pickle by reference ------------------------------------

_SEEN = []  # keeps every shared object a task saw alive, so that equal ids mean the same object


def factor_solve(lam, K=None, M=None, B=None):
    """A miniature per-mode task: factorize K - lam M and solve a block right-hand side.

    Also reports which process ran it and which K object it saw.
    """
    from scipy.sparse.linalg import splu

    _SEEN.append(K)
    return splu((K - lam * M).tocsc()).solve(B), os.getpid(), id(K)


def fail_on_three(item):
    if item == 3:
        raise KeyError(f"bad item {item}")
    return item


class CustomError(Exception):
    pass


def raise_custom(item, payload=None):
    raise CustomError(f"custom {item} {payload}")


def len_payload(item, payload=None):
    return len(payload)


# --- fixtures ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


@pytest.fixture(scope="module")
def problem():
    n = 300
    rng = np.random.default_rng(0)
    main = 2.0 + rng.random(n)
    K = sp.diags([-np.ones(n - 1), main + 2.0, -np.ones(n - 1)], [-1, 0, 1], format="csc")
    M = sp.diags(1.0 + rng.random(n), 0, format="csc")
    B = rng.standard_normal((n, 5))
    return {"K": K, "M": M, "B": B}, [0.0, 0.3, 0.7, 1.1, 1.9, 2.4, 3.0, 3.3]


def _schedulers(client, processes=True):
    # "processes" starts a fresh spawn pool per call (seconds): used once per test that needs it
    return [None, "sync", "threads"] + (["processes"] if processes else []) + [client, client.scheduler.address]


# --- tests ---------------------------------------------------------------------------------------------

def test_identical_results_and_shared_once_per_worker(client, problem):
    shared, lams = problem
    ref = [splu_x for splu_x, _, _ in (factor_solve(lam, **shared) for lam in lams)]
    for sched in _schedulers(client):
        out = map_tasks(factor_solve, lams, scheduler=sched, shared=shared)
        assert isinstance(out, list) and len(out) == len(lams), sched
        for (x, _, _), x_ref in zip(out, ref, strict=True):  # same order, bit-identical (same code, same data)
            np.testing.assert_array_equal(x, x_ref, err_msg=repr(sched))
        pids = {pid for _, pid, _ in out}
        if sched in (None, "sync", "threads"):  # in process, by reference
            assert pids == {os.getpid()}, sched
            assert {k for _, _, k in out} == {id(shared["K"])}, sched
        else:  # in worker processes, one copy per worker, whatever the number of tasks
            assert os.getpid() not in pids, sched
            ids = {pid: {k for _, p, k in out if p == pid} for pid in pids}
            assert all(len(v) == 1 for v in ids.values()), (sched, ids)


def test_order_kept_with_uneven_tasks(client):
    items = list(range(-12, 12, 3))[::-1]
    for sched in _schedulers(client, processes=False):
        assert map_tasks(abs, items, scheduler=sched) == [abs(i) for i in items], sched


def test_empty_items(client):
    for sched in _schedulers(client):
        assert map_tasks(abs, [], scheduler=sched) == []


def test_shared_list_value_stays_one_object(client):
    payload = [np.ones(3), np.ones(4)]
    for sched in ("sync", client):
        assert map_tasks(len_payload, [0, 1], scheduler=sched, shared={"payload": payload}) == [2, 2]


def test_task_error_keeps_type_and_names_index(client):
    for sched in _schedulers(client):
        with pytest.raises(KeyError, match="bad item 3") as info:
            map_tasks(fail_on_three, [0, 1, 2, 3, 4], scheduler=sched)
        if sys.version_info >= (3, 11):
            assert any("items[3]" in n for n in info.value.__notes__), (sched, info.value.__notes__)
    for sched in _schedulers(client, processes=False):
        with pytest.raises(CustomError, match=r"custom [01] 1"):
            map_tasks(raise_custom, [0, 1], scheduler=sched, shared={"payload": 1})
    # the cluster is still usable after failures
    assert map_tasks(abs, [-1], scheduler=client) == [1]


@pytest.mark.parametrize("bad", ["gpu", "thread", "", 4, object(), ["threads"]])
def test_bad_scheduler_raises_value_error(bad):
    with pytest.raises(ValueError, match="'threads'.*Client.*tcp://"):
        map_tasks(abs, [1], scheduler=bad)


def test_no_dask_import_at_package_import():
    code = ("import sys, skfem_update, skfem_update.parallel as p; "
            "assert p.map_tasks(abs, [-2]) == [2]; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')]; "
            "assert not bad, bad")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


def test_missing_dask_gives_install_hint(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.split(".")[0] in ("dask", "distributed"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    for sched in ("threads", "tcp://127.0.0.1:1"):
        with pytest.raises(ImportError, match=r"skfem-update\[distributed\]") as info:
            map_tasks(abs, [1], scheduler=sched)
        assert isinstance(info.value.__cause__, ImportError)
    assert map_tasks(abs, [-1]) == [1]  # the default needs no dask


def test_note_fallback_without_add_note():
    """Python 3.10 has no BaseException.add_note: the note still lands in __notes__."""
    from skfem_update.parallel import _add_note

    class OldStyle(ValueError):
        def add_note(self, note):  # what 3.10 does: the attribute does not exist
            raise AttributeError("add_note")

    exc = OldStyle("x")
    _add_note(exc, "raised by map_tasks task for items[2]")
    _add_note(exc, "second")
    assert exc.__notes__ == ["raised by map_tasks task for items[2]", "second"]


# --- per-call objects on the workers, and what moves -------------------------------------------------

def cached_owner(item):
    """Which per-call object this task saw: one per process and call (task_cache)."""
    from skfem_update.parallel import task_cache

    obj = task_cache("owner", lambda: [os.getpid()])
    return os.getpid(), id(obj)


def test_task_cache_one_object_per_process_and_call(client):
    from skfem_update import parallel

    for sched in (None, "sync", client):
        first = map_tasks(cached_owner, range(6), scheduler=sched)
        second = map_tasks(cached_owner, range(6), scheduler=sched)
        for out in (first, second):
            by_pid = {}
            for pid, oid in out:
                by_pid.setdefault(pid, set()).add(oid)
            assert all(len(v) == 1 for v in by_pid.values()), (sched, by_pid)
        if sched in (None, "sync"):  # in process: dropped when the call returns, a new one next call
            assert not parallel._TASK_CACHE
    # outside a task: a plain call of build
    from skfem_update.parallel import task_cache
    assert task_cache("x", lambda: [1]) is not task_cache("x", lambda: [1])


def test_record_says_what_moves(client, problem):
    from skfem_update.parallel import n_workers, payload_bytes, record

    shared, lams = problem
    assert n_workers(None) == 1 and n_workers("sync") == 1 and n_workers(client) == 2
    with record() as log:
        map_tasks(factor_solve, lams, scheduler=None, shared=shared)
        map_tasks(factor_solve, lams, scheduler=client, shared=shared)
    local, dist = log
    assert local["scheduler"] == "in-process" and local["moved_shared_bytes"] == 0 and local["item_bytes"] == 0
    one = sum(payload_bytes(v) for v in shared.values())
    assert dist["scheduler"] == "distributed" and dist["tasks"] == len(lams) and dist["workers"] == 2
    assert dist["shared_bytes"] == one and dist["moved_shared_bytes"] == 2 * one
    assert one > shared["K"].data.nbytes + shared["B"].nbytes        # K, M, B, pickled once
    assert dist["item_bytes"] < 200 * len(lams)                     # a float per task
    n, m = shared["B"].shape
    assert dist["result_bytes"] >= len(lams) * n * m * 8            # each task's solution comes back
    assert payload_bytes(lambda: 1) > 0                             # cloudpickle where pickle fails
