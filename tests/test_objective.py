"""The one objective interface (skfem_update.objective) and the shared solvers (skfem_update.optimize.solvers).

Each implementation's Jacobian is checked against finite differences of its own definition, and
one solver (bounded Levenberg-Marquardt) is run on each implementation from a separate truth.
"""
import numpy as np
import pytest
import scipy.sparse as sp

import skfem_update as su
from skfem_update.objective import WhitenedModalMisfit as Misfit, modes_of
from skfem_update.weights import modal_residual_weights
from skfem_update.objective import ModalForceResidual, ModalPropertyResidual, Objective
from skfem_update.linalg.sensitivity import ModalLinearization
from skfem_update.optimize.solvers import levenberg_marquardt, projected_gains, tsvd_solve
from skfem_update.updating import ParameterSpace

SENSORS = [(i, "uy") for i in (4, 8, 12, 16, 20)]


@pytest.fixture(scope="module")
def cantilever():
    model = su.paper_cantilever2d()
    E = model.parameters["E"].copy()
    E[3:6] *= 0.8
    truth = model.with_parameters(E=E)
    data = su.ModalData.from_model(truth, modes=range(4), dofs=SENSORS)
    return model, truth, data


def test_every_objective_is_an_objective(cantilever):
    model, _, data = cantilever
    ps = ParameterSpace(model, ["E"])
    rows = data.resolve(model)
    objs = [ModalForceResidual(ps, data, rows, False, np.ones(data.n_modes)),
            ModalPropertyResidual(ps, data, rows, False, *modal_residual_weights(data)),
            Misfit(data, 1e-3, 1e-2).over(lambda s: model.with_parameters(E=model.parameters["E"] * (1 + s[0])), 1)]
    for obj in objs:
        assert isinstance(obj, Objective)
        x = np.zeros(obj.size)
        p = obj.at(x)
        assert p.r.shape == obj.weights.shape
        assert p.cost == pytest.approx(float(obj.residual(x) @ obj.residual(x)))
        assert obj.jacobian_at(p).shape == (p.r.size, obj.size)


def test_whitened_misfit_scores_models_and_is_the_objective_of_strengths(cantilever):
    """One class: ``evaluate(model)`` scores a model; ``over(build, n)`` is the Objective of the
    strengths, its residual at x the evaluation of build(x), its own cost counters."""
    model, truth, data = cantilever
    mis = Misfit(data, 1e-3, 1e-2)
    assert isinstance(mis, Objective) and mis.size == 0
    with pytest.raises(ValueError, match="over"):
        mis.at(np.zeros(0))
    obj = mis.over(lambda s: model.with_parameters(E=model.parameters["E"] * (1 + s[0])), 1)
    p = obj.at(np.array([-0.1]))
    np.testing.assert_array_equal(p.r, mis.evaluate(model.with_parameters(E=model.parameters["E"] * 0.9))["res"])
    assert obj.n_eigensolutions == 1 and mis.n_eigensolutions == 0


def test_modal_force_jacobian_is_eq13_with_the_expansion_frozen(cantilever):
    """SB-EBE's Jacobian: d/dx of [w_i (K(x) - w_i^2 M(x)) v_i] with v_i held at the expansion."""
    model, _, data = cantilever
    ps = ParameterSpace(model, ["E", "rho"])
    rows = data.resolve(model)
    w = np.array([1.0, 0.5, 2.0, 1.5])
    obj = ModalForceResidual(ps, data, rows, True, w)
    x = np.random.default_rng(0).normal(0, 0.05, ps.size)
    p = obj.at(x)
    cols = np.array([0, 7, 19, 20, 31])
    J = obj.jacobian_at(p, cols).toarray()

    def frozen(xx):
        m = ps.model_at(xx, True)
        K, M = m.K(), m.M()
        return np.concatenate([w[i] * ((K - data.eigenvalues[i] * M) @ p.shapes[:, i]) for i in range(4)])

    h = 1e-3                    # r is linear in E and rho: no truncation error, less round-off
    Jfd = np.column_stack([(frozen(x + h * np.eye(ps.size)[q]) - frozen(x - h * np.eye(ps.size)[q])) / (2 * h)
                           for q in cols])
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-9 * np.abs(Jfd).max())
    # the paper's unprojected system is this Jacobian and residual
    obj.projection = False
    A, g = obj.system(p.state, cols)
    np.testing.assert_allclose(A, J, rtol=1e-12, atol=1e-14 * np.abs(J).max())
    np.testing.assert_allclose(g, p.r, rtol=1e-12)


def _spring_candidate(model):
    """A grounded spring at the tip's uy, strength s (K + s k0 e e^T), and its exact derivatives."""
    j = model.full2free[model.full_dof(20, "uy")]
    k0 = float(model.K()[j, j])
    dK = sp.csr_matrix(([k0], ([j], [j])), shape=model.K().shape)
    K0, M0 = model.K(), model.M()

    def build(s):
        return (K0 + s[0] * dK, M0, model)

    def derivatives(s, ev):
        K = K0 + s[0] * dK
        lam = (2 * np.pi * ev["f"]) ** 2
        lin = ModalLinearization(K, M0, lam, ev["V"], ev["rows"], modes=ev["pair"])
        return lin.eigenvalue_derivatives([dK]), lin.shape_derivatives([dK])

    return build, derivatives, k0


def test_candidate_misfit_jacobian_from_sensitivities_matches_differences(cantilever):
    model, _, data = cantilever
    build, derivatives, _ = _spring_candidate(model)
    exact = Misfit(data, 1e-3, 1e-2).over(build, 1, derivatives=derivatives)
    fd = Misfit(data, 1e-3, 1e-2).over(build, 1, h=1e-7)
    p = exact.at([0.02])
    J = exact.jacobian_at(p)
    Jfd = fd.jacobian_at(fd.at([0.02]))
    np.testing.assert_allclose(J, Jfd, rtol=2e-4, atol=1e-4 * np.abs(Jfd).max())


def test_one_solver_fits_every_objective(cantilever):
    """Bounded LM recovers a separate truth through each modal objective."""
    model, truth, data = cantilever
    ps = ParameterSpace(model, ["E"], elements={"E": [3, 4, 5]})
    rows = data.resolve(model)
    lo, hi = np.full(3, -0.9), np.full(3, 1.0)
    prop = ModalPropertyResidual(ps, data, rows, False, *modal_residual_weights(data))
    out = levenberg_marquardt(prop, np.zeros(3), np.arange(3), lo, hi, 30, 1e-14)
    np.testing.assert_allclose(out["x"], -0.2, atol=1e-5)
    assert prop.n_factorizations > 0

    # the spring candidate: truth = model + a tip spring of strength 0.05 k0
    build, derivatives, _ = _spring_candidate(model)
    K, M, _ = build([0.05])
    fs, Vs = modes_of(K, M, 6, -1.0)             # data of the spring truth at the same sensors
    sdata = su.ModalData(frequencies_hz=fs[:4], shapes=Vs[rows][:, :4], dofs=data.dofs)
    obj = Misfit(sdata, 1e-3, 1e-2).over(build, 1, derivatives=derivatives)
    # from a start inside the basin (the misfit of a strength is not convex: discovery brackets
    # the strength on a grid first; from s = 0 LM stops in the local minimum near s = 0.00085)
    out = levenberg_marquardt(obj, np.array([0.03]), np.arange(1), np.array([0.0]), np.array([1.0]), 30, 1e-14)
    assert out["x"][0] == pytest.approx(0.05, rel=1e-4)


def test_tsvd_and_gains_agree_with_least_squares():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(12, 4))
    g = rng.normal(size=12)
    dx, rank = tsvd_solve(A, g, 1e-12)
    np.testing.assert_allclose(dx, -np.linalg.lstsq(A, g, rcond=None)[0], rtol=1e-10)
    assert rank == 4
    gain = projected_gains(A, g, [0])
    for k in (1, 2, 3):                 # the exact decrease of adding column k to column 0
        r0 = g - A[:, [0]] @ np.linalg.lstsq(A[:, [0]], g, rcond=None)[0]
        r1 = g - A[:, [0, k]] @ np.linalg.lstsq(A[:, [0, k]], g, rcond=None)[0]
        assert gain[k] == pytest.approx(r0 @ r0 - r1 @ r1, rel=1e-10)
    assert gain[0] == -1.0
    # with bounds, the step is clipped: gain of the clipped step
    clipped = projected_gains(A, g, [], lo=np.full(4, -0.01), hi=np.full(4, 0.01))
    for k in range(4):
        a = np.clip(-(A[:, k] @ g) / (A[:, k] @ A[:, k]), -0.01, 0.01)
        assert clipped[k] == pytest.approx(g @ g - np.sum((g + a * A[:, k]) ** 2), rel=1e-10)


def test_a_mode_zero_at_every_sensor_has_the_whole_measured_shape_as_residual(cantilever):
    """An analytical partner that is zero at every sensor (no multiple of it matches the measured
    shape) leaves the whole measured shape as its residual -- a relative shape residual of 1 -- not
    NaN (a RuntimeWarning, an error under pytest), and its Jacobian rows are zero, not NaN."""
    from skfem_update.objective import modal_property_residual

    model, _, data = cantilever
    rows = data.resolve(model)
    V = np.array(model.modes(data.n_modes)[1], dtype=float)
    V[rows, 1] = 0.0                                     # the second partner unseen at the sensors
    lam_a = data.eigenvalues * 1.01
    wf, ws = np.ones(data.n_modes), np.ones((rows.size, data.n_modes))
    r = modal_property_residual(lam_a, V, data, rows, wf, ws)
    assert np.all(np.isfinite(r))
    shape = r[data.n_modes:].reshape(data.n_modes, rows.size)
    np.testing.assert_allclose(shape[1], -data.shapes[:, 1] / np.linalg.norm(data.shapes[:, 1]))
    assert np.linalg.norm(shape[1]) == pytest.approx(1.0)
    assert np.linalg.norm(shape[0]) < 1.0                # a seen partner is matched in part
    ps = ParameterSpace(model, ["E"])
    prop = ModalPropertyResidual(ps, data, rows, False, wf, ws)
    blk = np.full((rows.size, ps.size), np.nan)
    prop._vector_rows(1, np.ones((rows.size, ps.size)), V[rows, 1], blk)
    np.testing.assert_array_equal(blk, 0.0)
