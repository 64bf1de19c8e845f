"""What the held-out probes on skeletal models, matrices and files found (benchmarks/heldout_probes.py).

* Modes that do not move at the sensors (the axial modes of a beam measured transversally): a warning
  of ``ModalData.from_model`` names them (their "shapes" are round-off that the updaters chase).
* Levenberg-Marquardt stops, not converged, at an iterate where no Jacobian can be computed.
* Data read from files that keep 6 digits (UFF dataset 55) are fitted to their own rounding:
  "converged", not "stalled", when the answer is exact.
* UFF coordinates in another length unit than the model's: the error names the length_scale.
"""
import warnings

import numpy as np
import pytest

import skfem_update as su
from skfem_update.data.io import write_uff
from skfem_update.data.modal import InvisibleModeWarning
from skfem_update.objective import Point
from skfem_update.optimize.solvers import levenberg_marquardt
from skfem_update.status import rounding_floor, significant_digits

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def continuous_beam(spans=(5.0, 3.0, 4.0), per_span=4):
    """A beam pinned at its ends and over intermediate supports (axially held at the first only)."""
    xs, sup = [0.0], [0]
    for L in spans:
        xs += list(xs[-1] + L * np.arange(1, per_span + 1) / per_span)
        sup.append(len(xs) - 1)
    X = np.c_[xs, np.zeros(len(xs))]
    m = np.c_[np.arange(len(xs) - 1), np.arange(1, len(xs))]
    return X, m, [(0, "ux")] + [(s, "uy") for s in sup], sup


def test_from_model_warns_about_the_modes_the_sensors_cannot_see():
    X, m, fixed, sup = continuous_beam()
    truth = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    dofs = [(i, "uy") for i in range(len(X)) if i not in sup]
    f, V = truth.modes(8)
    rows = [truth.dof(n, d) for n, d in dofs]
    axial = [j for j in range(8) if np.max(np.abs(V[rows, j])) < 1e-8 * np.max(np.abs(V[:, j]))]
    assert len(axial) == 1                             # the first axial mode is among the lowest eight
    with pytest.warns(InvisibleModeWarning, match=rf"do not move at the sensors: mode {axial[0] + 1} \("):
        su.ModalData.from_model(truth, modes=range(8), dofs=dofs)
    seen = [j for j in range(8) if j not in axial]
    with warnings.catch_warnings():
        warnings.simplefilter("error", InvisibleModeWarning)
        assert su.ModalData.from_model(truth, modes=seen, dofs=dofs).n_modes == 7


def test_continuous_beam_updated_from_its_transverse_modes():
    """The transverse modes alone locate a softer member of a continuous beam (separate truth model)."""
    X, m, fixed, sup = continuous_beam()
    E = np.full(len(m), E0)
    E[[2, 9]] *= [0.7, 0.6]
    truth = su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)
    model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    dofs = [(i, "uy") for i in range(len(X)) if i not in sup]
    f, V = truth.modes(10)
    rows = [truth.dof(n, d) for n, d in dofs]
    seen = [j for j in range(10) if np.max(np.abs(V[rows, j])) > 1e-8 * np.max(np.abs(V[:, j]))][:6]
    res = su.update(model, su.ModalData.from_model(truth, modes=seen, dofs=dofs), parameters=["E"])
    assert res.status == "converged"
    np.testing.assert_allclose(res.changes["E"], E / E0 - 1, atol=1e-6)


class _NoJacobianBeyond:
    """r(x) = x - 1 (two parameters); the Jacobian cannot be computed once x[0] > 0.3."""

    size = 2

    def at(self, x, near=None):
        return Point(x=np.asarray(x, float).copy(), r=np.asarray(x, float) - 1.0)

    def jacobian_at(self, p, cols):
        if p.x[0] > 0.3:
            raise np.linalg.LinAlgError("Nelson's reduced impedance is singular")
        return np.eye(2)[:, cols]


def test_levenberg_marquardt_stops_where_no_jacobian_can_be_computed():
    lo, hi = np.full(2, -1.0), np.full(2, 2.0)
    out = levenberg_marquardt(_NoJacobianBeyond(), np.zeros(2), [0, 1], lo, hi, max_iter=20, tol=1e-12)
    assert not out["converged"] and out["J"] is None
    assert "no Jacobian at the current point" in out["message"] and "singular" in out["message"]
    assert out["x"][0] > 0.3 and out["cost"] < 2.0          # the last accepted point is kept


def test_significant_digits_and_the_rounding_floor():
    assert significant_digits(np.array([1.23457e-2, -0.5, 3.14159])) == 6
    assert significant_digits(np.random.default_rng(0).standard_normal(50)) == 17
    X, m, fixed, sup = continuous_beam()
    model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    data = su.ModalData.from_model(model, modes=[0, 1, 2], dofs=[(1, "uy"), (2, "uy"), (6, "uy")])
    assert rounding_floor(data) == 0.0                                  # doubles: exact
    typed = su.ModalData(frequencies_hz=[1.0, 2.5], shapes=np.eye(2), dofs=[(1, "uy"), (2, "uy")])
    assert rounding_floor(typed) == 0.0                                 # 0 / 1 shapes typed by hand
    six = su.ModalData(frequencies_hz=[12.3457, 45.6789], shapes=[[0.123457, -1.0], [1.0, 0.345679]],
                       dofs=[(1, "uy"), (2, "uy")])
    assert rounding_floor(six) == pytest.approx(np.sqrt(2 * 2 * (0.5e-5) ** 2))


def portal(w=4.0, h=3.0):
    X = np.array([[0, 0], [w, 0], [2 * w, 0], [0, h], [w, h], [2 * w, h], [0, 2 * h], [w, 2 * h], [2 * w, 2 * h]])
    m = np.array([[0, 3], [1, 4], [2, 5], [3, 4], [4, 5], [3, 6], [4, 7], [5, 8], [6, 7], [7, 8]])
    return X.astype(float), m, [0, 1, 2]


def test_six_digit_uff_data_fitted_exactly_are_converged(tmp_path):
    X, m, fixed = portal()
    E = np.full(len(m), E0)
    E[[1, 7]] *= [0.6, 0.75]
    truth = su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)
    model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    dofs = [(3, "ux"), (4, "uy"), (5, "ux"), (5, "uy"), (6, "ux"), (7, "uy"), (8, "ux"), (8, "uy")]
    write_uff(tmp_path / "d.uff", su.ModalData.from_model(truth, modes=range(6), dofs=dofs), truth)
    data = su.ModalData.from_uff(tmp_path / "d.uff")
    assert significant_digits(data.shapes) == 6
    res = su.update(model, data, parameters=["E"])
    np.testing.assert_allclose(res.changes["E"], E / E0 - 1, atol=1e-3)
    assert res.status == "converged", res.status_reason
    assert "rounding" in res.status_reason


def test_uff_in_millimetres_against_a_model_in_metres_names_the_length_scale(tmp_path):
    X, m, fixed = portal()
    in_mm = su.frame2d(X * 1000.0, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    dofs = [(3, "ux"), (4, "uy"), (8, "ux")]
    write_uff(tmp_path / "mm.uff", su.ModalData.from_model(model, modes=range(2), dofs=dofs), in_mm)
    with pytest.raises(ValueError, match=r"length_scale=0\.001 instead.*mm in the file, m in the model"):
        su.ModalData.from_uff(tmp_path / "mm.uff", model=model)
    assert su.ModalData.from_uff(tmp_path / "mm.uff", model=model, length_scale=1e-3).n_measured == 3


class _NoModelBelow:
    """r(x) = x + 1 (minimum at x = -1, the lower bound); no model can be built for x[0] < -0.5."""

    size = 2

    def at(self, x, near=None):
        if x[0] < -0.5:
            raise ValueError("free DOF [(3, 'u')] have neither stiffness nor mass")
        return Point(x=np.asarray(x, float).copy(), r=np.asarray(x, float) + 1.0)

    def jacobian_at(self, p, cols):
        return np.eye(2)[:, cols]


def test_levenberg_marquardt_rejects_trial_points_that_cannot_be_evaluated():
    lo, hi = np.full(2, -1.0), np.full(2, 1.0)
    out = levenberg_marquardt(_NoModelBelow(), np.zeros(2), [0, 1], lo, hi, max_iter=50, tol=1e-12)
    assert -0.5 <= out["x"][0] < -0.45 and out["cost"] < 0.6       # from 2.0, up to the region it can build


def chain_with_massless_links(n=5, k=1e6, m=1e3):
    """n floors on springs; each storey is two springs in series through a massless DOF
    (DOF 2j: the link of storey j, DOF 2j + 1: floor j). Returns (link parts, floor parts, mass)."""
    import scipy.sparse as sp

    def spring(i, j):
        A = sp.lil_matrix((2 * n, 2 * n))
        A[j, j] = k
        if i is not None:
            A[i, i], A[i, j], A[j, i] = k, -k, -k
        return A.tocsr()
    links = [spring(None if j == 0 else 2 * j - 1, 2 * j) for j in range(n)]
    floors = [spring(2 * j, 2 * j + 1) for j in range(n)]
    return links, floors, sp.diags([0.0 if i % 2 == 0 else m for i in range(2 * n)])


def test_matrix_model_with_massless_dof_asks_only_for_its_finite_modes():
    """5 DOF carry mass out of 10: the pairing must not ask the eigen-solver for more than 5 modes."""
    links, floors, M = chain_with_massless_links()
    names = [f"b{j}" for j in range(5)]
    model = su.ParametricModel.from_matrices(floors, mass=M, names=names, K0=sum(links))
    f = np.ones(5)
    f[2] = 0.7
    truth = su.ParametricModel.from_matrices([P * x for P, x in zip(floors, f)], mass=M, names=names,
                                             K0=sum(links))
    assert model.n_finite_modes == 5 and model.ndofs == 10
    data = su.ModalData.from_model(truth, modes=range(4), dofs=[(2 * j + 1, "u") for j in range(5)])
    res = su.update(model, data, parameters=names)
    assert res.status == "converged", res.status_reason
    np.testing.assert_allclose([res.changes[nm][0] for nm in names], f - 1, atol=1e-6)
    with pytest.raises(ValueError, match="only 5 finite modes"):
        su.update(model, su.ModalData(frequencies_hz=np.arange(1.0, 7.0), shapes=np.ones((5, 6)) + np.eye(5, 6),
                                      dofs=[(2 * j + 1, "u") for j in range(5)]), parameters=names)


def test_discover_on_six_digit_uff_data_is_converged(tmp_path):
    """An added mass on a continuous beam, the data through a UFF file: named, and converged."""
    from skfem_update.model.skeletal import mass_group

    X, m, fixed, sup = continuous_beam()
    model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
    truth = model.with_group(mass_group("a", [[model.full_dof(6, "ux"), model.full_dof(6, "uy")]], [150.0]))
    dofs = [(i, "uy") for i in (1, 2, 3, 5, 6, 7, 9, 10, 11)]
    f, V = truth.modes(8)
    rows = [truth.dof(n, d) for n, d in dofs]
    seen = [j for j in range(8) if np.max(np.abs(V[rows, j])) > 1e-8 * np.max(np.abs(V[:, j]))][:6]
    write_uff(tmp_path / "d.uff", su.ModalData.from_model(truth, modes=seen, dofs=dofs), truth)
    rep = su.discover(model, su.ModalData.from_uff(tmp_path / "d.uff"))
    assert [(e.kind, tuple(e.location)) for e in rep.effects] == [("added_mass", (6,))]
    assert rep.effects[0].magnitude == pytest.approx(150.0, rel=1e-3)
    assert rep.status == "converged", rep.status_reason
    assert "rounding" in rep.status_reason
