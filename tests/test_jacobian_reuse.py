"""A restricted Jacobian at one model is reused by a later request over the same or fewer columns
(``ModalPropertyResidual.jacobian_at``; the identifiability analysis after the element finish) and
not by a request that differs in what the derivatives depend on."""
import numpy as np

import skfem_update as su
from skfem_update.objective import ModalPropertyResidual
from skfem_update.updating import ParameterSpace
from skfem_update.weights import noise_weights

SENSORS = [(i, "uy") for i in (4, 8, 12, 16, 20)]


def _setup():
    model = su.paper_cantilever2d()
    E = model.parameters["E"].copy()
    E[3:6] *= 0.8
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(4), dofs=SENSORS)
    ps = ParameterSpace(model, ["E"])
    rows = data.resolve(model)
    return ps, data, rows


def _objective(ps, data, rows, wf=None, ws=None):
    w0 = noise_weights(data)
    return ModalPropertyResidual(ps, data, rows, False, w0[0] if wf is None else wf, w0[1] if ws is None else ws)


def test_a_restricted_jacobian_is_reused_over_a_subset_and_equals_a_fresh_one():
    ps, data, rows = _setup()
    x = np.zeros(ps.size)
    x[2:7] = -0.15
    a = _objective(ps, data, rows)
    p = a.at(x)
    U = np.arange(1, 9)
    JU = a.jacobian_at(p, cols=U)
    n_fact = a.n_factorizations
    # another objective of the same problem at the same model: the identifiability analysis' case
    b = _objective(ps, data, rows)
    q = b.at_model(p.model, x)
    sub = np.array([2, 3, 5, 6])
    J_reused = b.jacobian_at(q, cols=sub)
    assert b.n_factorizations == 0 and a.n_factorizations == n_fact
    np.testing.assert_array_equal(J_reused, JU[:, [1, 2, 4, 5]])
    # the same derivatives made afresh (the kept one dropped) agree to round-off
    del p.model._cache["jacobian"]
    J_fresh = b.jacobian_at(q, cols=sub)
    assert b.n_factorizations > 0
    np.testing.assert_allclose(J_reused, J_fresh, rtol=1e-10, atol=1e-12 * np.abs(J_fresh).max())
    # a copy: changing the returned array does not change the kept one
    J_reused[:] = 0.0
    np.testing.assert_array_equal(b.jacobian_at(q, cols=sub), J_fresh)


def test_other_weights_or_columns_outside_the_kept_ones_are_linearized_anew():
    ps, data, rows = _setup()
    x = np.zeros(ps.size)
    x[2:7] = -0.15
    a = _objective(ps, data, rows)
    p = a.at(x)
    a.jacobian_at(p, cols=np.arange(1, 9))
    wf, ws = noise_weights(data)
    c = _objective(ps, data, rows, wf=2.0 * wf, ws=ws)
    q = c.at_model(p.model, x)
    J2 = c.jacobian_at(q, cols=np.array([2, 3]))
    assert c.n_factorizations > 0
    d = _objective(ps, data, rows)
    r = d.at_model(p.model, x)
    J3 = d.jacobian_at(r, cols=np.array([0, 3]))           # column 0 is not among the kept ones
    assert d.n_factorizations > 0
    # column 3 in both; the first frequency row scales with its weight
    np.testing.assert_allclose(J2[0, 1], 2.0 * J3[0, 1], rtol=1e-10)
