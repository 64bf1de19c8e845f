"""Every update method sends its per-mode / per-candidate work to a dask cluster it is given.

A real 2-worker ``distributed.LocalCluster(processes=True)`` on loopback; the tasks the scheduler ran
are counted from its task stream (``distributed.get_task_stream``) by the function each task ran.
Small models (the paper's truss of V.A, a 300-DOF plate for "regions"); the result on the cluster
is the in-process result (same code on the same data, so to rounding; on the truss the E A
products, since A and E of one member tie).
"""
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su
from skfem_update import parallel

pytest.importorskip("dask")
pytest.importorskip("distributed")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


def _va(noise=0.0):
    import paper_va

    truth, model = paper_va.models()
    return model, paper_va.data_for(truth, noise=noise, frequency_noise=noise / 10)


def _plate():
    import localize_plate

    case = localize_plate.build_case(ndofs=300, patch_elements=8, n_modes=4, n_sensors=16)
    return case.model, case.data


def _tasks_by_function(stream) -> dict:
    out: dict = {}
    for t in stream:
        name = t["key"][0] if isinstance(t["key"], tuple) else t["key"]
        name = name.rsplit("-", 2)[0]                 # "<function>-<call>-<index>"
        out[name] = out.get(name, 0) + 1
    return out


def _run(client, model, data, **kw):
    from distributed import get_task_stream

    ref = su.update(model, data, **kw)
    with get_task_stream(client) as ts, parallel.record() as log, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = su.update(model, data, scheduler=client, **kw)
    fns = {e["fn"]: e["tasks"] for e in log}
    said = [str(w.message) for w in caught if issubclass(w.category, UserWarning) and "scheduler" in str(w.message)]
    return ref, res, _tasks_by_function(ts.data), log, fns, said


CASES = {
    # method: (case, update keywords, functions whose tasks must reach the scheduler)
    "sbebe": (_va, dict(parameters=["A", "E"], method="sbebe", max_iter=3), {"_expand_task"}),
    "greedy": (_va, dict(parameters=["A", "E"], method="greedy", max_iter=5),
               {"_expand_task", "_refit_task", "_costs_task"}),
    "modal": (_va, dict(parameters=["E"], method="modal", max_iter=3), {"_nelson_adjoint_task"}),
    "modal-greedy": (lambda: _va(noise=0.01), dict(parameters=["E"], method="modal-greedy", weights="std",
                                                   max_iter=3, options={"max_terms": 2}),
                     {"_nelson_adjoint_task", "_candidate_fit"}),
    "regions": (_plate, dict(parameters=["E"], method="regions"), {"_nelson_adjoint_task"}),
}


@pytest.mark.parametrize("method", list(CASES))
def test_method_work_reaches_the_scheduler(client, method):
    make, kw, expected = CASES[method]
    model, data = make()
    ref, res, ran, log, fns, said = _run(client, model, data, **kw)
    for fn in expected:
        assert ran.get(fn, 0) > 0, (method, fn, ran)
        assert fns.get(fn, 0) > 0, (method, fn, fns)
    assert sum(ran.values()) == sum(e["tasks"] for e in log), (ran, log)   # no task outside map_tasks
    assert res.status == ref.status and res.method == ref.method
    if set(kw["parameters"]) == {"A", "E"}:
        # a truss sees E A only: A and E of one member tie, and rounding may pick either of them
        np.testing.assert_allclose(res.effective_changes["EA"], ref.effective_changes["EA"], rtol=1e-6, atol=1e-9,
                                   err_msg=method)
    else:
        np.testing.assert_allclose(res.x, ref.x, rtol=1e-6, atol=1e-9, err_msg=method)
    if method == "sbebe":  # what stays in process is said, once
        assert len(said) == 1 and "sbebe" in said[0] and "in this process" in said[0], said
    else:
        assert not said, said


def test_matrices_go_once_per_worker_not_per_task(client):
    """The per-mode tasks carry their mode's numbers only; K and M are the shared objects, sent to
    each worker once per call."""
    model, data = _va()
    _, _, _, log, _, _ = _run(client, model, data, parameters=["A", "E"], method="sbebe", max_iter=2)
    for e in log:
        assert e["workers"] == 2 and e["moved_shared_bytes"] == 2 * e["shared_bytes"]
        K_bytes = model.K().data.nbytes
        assert e["shared_bytes"] > 2 * K_bytes                     # K and M are shared ...
        assert e["item_bytes"] / e["tasks"] < 0.1 * K_bytes         # ... and not in any task's item
