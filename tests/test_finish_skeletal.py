"""Skeletal and small-model updates that finish (benchmarks/heldout_probes.py, heldout_skeletal.py).

* A shear building's 19 storey factors fitted to noise-free modes ("modal"): the misfit has a
  curved valley, along which plain Levenberg-Marquardt took ever shorter steps and ran out of
  iterations; the second-order correction of a rejected step bends it along the valley.
* The same with noisy data and standard deviations: the fit of all factors stops once chi2 is at
  the number of observations (the discrepancy principle) instead of fitting the noise.
* "modal-greedy" on noisy data: a first choice between two changed members blocked both
  (forward selection cannot take a choice back); exchanges after the forward selection reach the
  set of lower BIC.
"""
import warnings

import pytest

import numpy as np
import scipy.sparse as sp

import skfem_update as su
from skfem_update.objective import WhitenedModalMisfit
from skfem_update.optimize.solvers import levenberg_marquardt

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def chain_parts(n, k):
    """Storey stiffness matrices of an n-floor shear building (floor j joined to j-1)."""
    parts = []
    for j in range(n):
        A = sp.lil_matrix((n, n))
        A[j, j] = k[j]
        if j > 0:
            A[j - 1, j - 1] = k[j]
            A[j - 1, j] = A[j, j - 1] = -k[j]
        parts.append(A.tocsr())
    return parts


def shear_case(seed, noise):
    """A 10-30 storey shear building (stiffer at the base), 1-2 storeys softened, 6 modes at half
    the floors and the roof."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(10, 31))
    k = 2e8 * np.linspace(1.0, 0.4, n) * rng.uniform(0.9, 1.1, n)
    m = 2.5e5 * rng.uniform(0.9, 1.1, n)
    names = [f"story{j + 1}" for j in range(n)]
    model = su.ParametricModel.from_matrices(chain_parts(n, k), mass=sp.diags(m), names=names)
    f = np.ones(n)
    bad = rng.choice(n, int(rng.integers(1, 3)), replace=False)
    f[bad] *= rng.uniform(0.6, 0.85, bad.size)
    truth = su.ParametricModel.from_matrices(chain_parts(n, k * f), mass=sp.diags(m), names=names)
    floors = np.unique(np.r_[rng.choice(n, n // 2, replace=False), n - 1])
    kw = dict(noise=0.01, frequency_noise=0.001, seed=seed) if noise else {}
    data = su.ModalData.from_model(truth, modes=range(6), dofs=[(int(i), "u") for i in floors], **kw)
    return model, data, names, f - 1, truth


def test_shear_building_noise_free_is_fitted_to_its_floor():
    """Seed 1 (19 storeys, storeys 2 and 7 soft) and seed 4 ended ``max_iter`` after 50 LM
    iterations at 3e-3 of the start; now converged and exact in < 25 iterations."""
    for seed in (1, 4):
        model, data, names, truth, _ = shear_case(seed, 0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = su.update(model, data, parameters=names)
        x = np.array([res.changes[nm][0] for nm in names])
        assert res.method == "modal"
        assert res.status == "converged", res.status_reason
        assert np.max(np.abs(x - truth)) < 1e-6
        assert len(res.history) < 26


def test_second_order_correction_bends_the_step_along_a_curved_valley():
    """A narrow curved valley, the residual (1000 (x1 - x0^2), 1 - x0) (Rosenbrock's, 100 x
    narrower): plain LM takes > 100 iterations from each start, with the second-order correction
    fewer than a third of them; both end at (1, 1)."""
    from skfem_update.objective import Point

    class Valley:
        class ps:
            @staticmethod
            def label(q):
                return f"x{q}"

        def at(self, x, near=None):
            x = np.asarray(x, float)
            return Point(x=x, r=np.array([1e3 * (x[1] - x[0] ** 2), 1.0 - x[0]]))

        def jacobian_at(self, p, cols):
            return np.array([[-2e3 * p.x[0], 1e3], [-1.0, 0.0]])[:, cols]

    lo, hi = np.full(2, -10.0), np.full(2, 10.0)
    for x0 in ([-1.2, 1.0], [2.0, 0.0]):
        runs = {}
        for so in (False, True):
            hist = []
            out = levenberg_marquardt(Valley(), np.array(x0), [0, 1], lo, hi, 500, 1e-14, history=hist,
                                      second_order=so)
            assert np.allclose(out["x"], 1.0, atol=1e-8), (x0, so, out["x"])
            runs[so] = len(hist) - 1
        assert runs[False] > 100 and runs[True] < runs[False] / 3, runs


def test_noisy_shear_fit_stops_within_the_noise():
    """Noisy data with std, all 19 factors ("modal"): the fit stops at the first iterate with chi2
    at most the number of observations; it ran 50 iterations into the noise before (chi2 33.5 for
    54 numbers)."""
    model, data, names, truth, truth_model = shear_case(1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, parameters=names)
    mis = WhitenedModalMisfit(data, 1e-3, 1e-2)
    assert res.method == "modal"
    assert "discrepancy principle" in res.message
    assert mis(res.model) <= mis.n_obs
    assert len(res.history) < 10
    assert res.status == "converged", res.status_reason
    x = np.array([res.changes[nm][0] for nm in names])
    assert np.max(np.abs(x - truth)) < 0.12


def portal(nb=3, ns=3, w=4.0, h=3.0):
    x, y = np.meshgrid(np.arange(nb + 1) * w, np.arange(ns + 1) * h)
    nodes = np.c_[x.ravel(), y.ravel()]
    idx = np.arange((nb + 1) * (ns + 1)).reshape(ns + 1, nb + 1)
    members = []
    for j in range(1, ns + 1):
        members += [[idx[j - 1, i], idx[j, i]] for i in range(nb + 1)] + [[idx[j, i], idx[j, i + 1]] for i in range(nb)]
    return nodes, np.array(members), [int(i) for i in idx[0]]


def stiff_soft_case(seed, noise):
    """A 3 x 3 portal whose members' E spans 1e-2..1e3 x nominal; two members x 0.5-0.8."""
    rng = np.random.default_rng(seed)
    X, m, fixed = portal(3, 3)
    E = E0 * 10.0 ** rng.uniform(-2, 3, len(m))
    mk = lambda E: su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)   # noqa: E731
    Et = E.copy()
    mid = np.flatnonzero((E > E0 * 0.3) & (E < E0 * 30))
    bad = rng.choice(mid if mid.size >= 2 else np.arange(len(m)), 2, replace=False)
    Et[bad] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(i), str(rng.choice(["ux", "uy"]))) for i in rng.choice(free, 10, replace=False)]
    kw = dict(noise=0.01, frequency_noise=0.001, seed=seed) if noise else {}
    data = su.ModalData.from_model(mk(Et), modes=range(8), dofs=dofs, **kw)
    return mk(E), data, np.sort(bad), mk(Et)


def test_modal_greedy_exchanges_a_blocking_first_choice():
    """Stiff + soft portal seed 2, noisy: the forward selection took E14 and then a -0.7 % E20, and
    adding the second changed member E21 fell short of its BIC price (8.52 < 8.95): one member
    short, chi2 82.6 against the truth's 77.9. Exchanging E20 reaches {E14, E21}, of lower BIC."""
    model, data, bad, truth_model = stiff_soft_case(2, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, parameters=["E"])
    assert res.method == "modal (greedy)"
    changed = np.flatnonzero(np.abs(res.changes["E"]) > 1e-9)
    assert set(changed.tolist()) == set(bad.tolist()), changed
    assert "exchanged" in res.message
    mis = WhitenedModalMisfit(data, 1e-3, 1e-2)
    assert mis(res.model) < mis(truth_model)
    assert res.status == "converged", res.status_reason


@pytest.mark.slow
def test_modal_greedy_leaves_a_wrong_basin_through_the_fit_of_all_members():
    """3 x 3 portal (``benchmarks/heldout_skeletal.py frame``, seed 0): E13 and E17 at -49 %, 8
    single-direction sensors that barely tell the modes at 40-58 Hz apart, 1 % / 0.1 % noise with
    std. The forward selection, from the MAC pairing or the frequency pairing alike, chose members
    on the shape-dominated whitened misfit and stopped at chi2 ~7e4 (critical ~60) with 12-13
    members and changes up to +627 %. The retries weighted frequencies first (the fit of all 21
    members, and the sparse selection), then whitened and pruned by BIC, reach the noise with the two
    truth members (both find them; the one of lower BIC is kept)."""
    rng = np.random.default_rng(0)
    X, m, fixed = portal(3, 3)
    mk = lambda E: su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)   # noqa: E731
    bad = rng.choice(len(m), 2, replace=False)
    Et = np.full(len(m), E0)
    Et[bad] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed and i != 8]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 8, replace=False)]
    data = su.ModalData.from_model(mk(Et), modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.001, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(mk(np.full(len(m), E0)), data, parameters=["E"])
    assert res.method == "modal (greedy)"
    assert res.status == "converged", res.status_reason
    assert "frequencies first" in res.message
    ch = res.changes["E"]
    assert set(np.argsort(-np.abs(ch))[:2].tolist()) == set(bad.tolist())
    assert np.max(np.abs(ch[bad] - (Et[bad] / E0 - 1))) < 0.05
    mis = WhitenedModalMisfit(data, 1e-3, 1e-2)
    assert mis(res.model) <= mis(mk(Et))
