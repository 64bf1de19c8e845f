"""Trial points without an eigen-solution (skfem_update.methods.ritz): the reduced residual matches
the full one near an evaluated point, and a reduced acceptance the full check rejects falls back to
the full path."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from skfem_update.methods.ritz import REDUCED, HeldFactor, RitzTrials, screened_first
from skfem_update.objective import ModalPropertyResidual
from skfem_update.parameters import ParameterSpace
from skfem_update.weights import noise_weights

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def plate():
    spec = importlib.util.spec_from_file_location("localize_plate", ROOT / "examples" / "localize_plate.py")
    lp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lp)
    case = lp.build_case(2000, patch_elements=29, seed=1, where="edge")
    ps = ParameterSpace(case.model, ["E"])
    prob = ModalPropertyResidual(ps, case.data, case.data.resolve(case.model), False, *noise_weights(case.data))
    return case, prob


def test_reduced_residual_matches_the_full_one_near_the_point(plate):
    case, prob = plate
    p0 = prob.at(np.zeros(prob.size))
    held = HeldFactor({})
    try:
        rz = RitzTrials.build(prob, p0, held)
        assert rz is not None
        for size in (0.02, 0.1, 0.3):
            x = np.zeros(prob.size)
            x[case.patch] = -size
            rp, pf = rz.at(x), prob.at(x, near=p0)
            assert rp.state == REDUCED and pf.state is None
            # the reduced residual carries the change of the full one to a small fraction of it
            err = np.linalg.norm(rp.r - pf.r) / np.linalg.norm(pf.r - p0.r)
            assert err < 0.01, (size, err)           # measured 0.15-0.23 %
            assert (rp.cost < p0.cost) == (pf.cost < p0.cost)
    finally:
        held.close()


def _trials(case, prob):
    return [np.where(np.isin(np.arange(prob.size), case.patch), -s, 0.0) for s in (0.1, 0.2, 0.3)]


def test_a_reduced_acceptance_the_full_check_rejects_falls_back_to_the_full_path(plate):
    case, prob = plate
    p0 = prob.at(np.zeros(prob.size))
    xs = _trials(case, prob)

    def accept(p, k):          # the reduced model accepts every trial, the full evaluation only the last
        return p.state == REDUCED or k == 2

    held, counters = HeldFactor({}), {}
    try:
        got, k, spent = screened_first(prob, p0, lambda i: xs[i], 3, accept, lambda i: p0.cost, counters, held)
    finally:
        held.close()
    ref, k_ref, spent_ref = screened_first(prob, p0, lambda i: xs[i], 3, accept, lambda i: p0.cost, {}, None)
    assert counters["reduced_misses"] == 1 and counters["reduced_trials"] == 1
    assert k == k_ref == 2 and spent == spent_ref == 3 and got.state is None
    assert counters["eigensolutions"] == 3
    np.testing.assert_allclose(got.r, ref.r, rtol=1e-8, atol=1e-12)


def test_clear_reduced_rejections_cost_no_eigen_solution(plate):
    """Trials the reduced model rejects by a clear margin are skipped; the one accepted is decided
    in full, and it is the one the full path accepts."""
    case, prob = plate
    p0 = prob.at(np.zeros(prob.size))
    xs = _trials(case, prob)
    costs = [prob.at(x, near=p0).cost for x in xs]
    # a limit only the last trial passes, clearly above the costs of the others
    lim = costs[2] * 1.01
    assert min(costs[:2]) > 1.5 * lim

    def accept(p, k):
        return p.cost < lim

    held, counters = HeldFactor({}), {}
    try:
        got, k, spent = screened_first(prob, p0, lambda i: xs[i], 3, accept, lambda i: lim, counters, held)
    finally:
        held.close()
    assert (k, spent) == (2, 1) and got.state is None and abs(got.cost - costs[2]) <= 1e-10 * costs[2]
    assert counters["reduced_skips"] == 2 and "reduced_misses" not in counters
    assert counters["eigensolutions"] == 3            # the budget's ledger charges the skipped trials
