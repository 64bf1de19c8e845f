"""update(..., scheduler=...) runs the per-mode factorizations on dask and gives the same answer."""
import importlib.util
import pathlib

import numpy as np
import pytest


def _case():
    spec = importlib.util.spec_from_file_location(
        "localize_plate", pathlib.Path(__file__).resolve().parents[1] / "examples" / "localize_plate.py")
    lp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lp)
    return lp, lp.build_case(1200, patch_elements=40, seed=2)


@pytest.mark.slow
def test_same_result_in_process_threads_and_local_cluster():
    pytest.importorskip("dask")
    distributed = pytest.importorskip("distributed")
    lp, case = _case()
    ref = lp.run(case)
    thr = lp.run(case, scheduler="threads")
    np.testing.assert_allclose(thr.changes["E"], ref.changes["E"], rtol=1e-10, atol=1e-12)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        clu = lp.run(case, scheduler=client)
    # worker processes sum in another order (their own BLAS): a roundoff of 1e-16 per product,
    # carried along the 17 Jacobians of the relaxed boundary search, ends at ~4e-9 relative on the
    # smallest changes (3e-11 with the 4 Jacobians of the search without the relaxation)
    np.testing.assert_allclose(clu.changes["E"], ref.changes["E"], rtol=1e-7, atol=1e-10)
    assert clu.status == ref.status
    assert ref.cost["factorizations"] == clu.cost["factorizations"]
