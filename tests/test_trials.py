"""Exact trial objectives by low-rank updates (skfem_update.linalg.lowrank) against direct evaluation.

Every trial is checked against a new ModalForceState at the trial's x (one assembly and one
expansion per mode): the two must agree to round-off, including removals that leave a member
with zero stiffness and mass (V.D), 3D beams with mass and several section parameters, and pairs.
"""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st_

import skfem_update as su
from skfem_update.objective import ModalForceResidual
from skfem_update.linalg.lowrank import TrialObjectives
from skfem_update.updating import ParameterSpace


def _setup(model, truth, dofs, modes, names, mass):
    data = su.ModalData.from_model(truth, modes=modes, dofs=dofs)
    ps = ParameterSpace(model, names)
    obj = ModalForceResidual(ps, data, data.resolve(model), mass, np.linspace(1.0, 0.5, data.n_modes))
    return ps, obj


@pytest.fixture(scope="module")
def truss():
    model = su.paper_truss()
    A = model.parameters["A"].copy()
    A[[43, 44]] = 1e-3
    truth = model.with_parameters(A=A)
    dofs = [(3, "uy"), (7, "ux"), (9, "uy"), (14, "uy"), (18, "ux"), (20, "uy"), (21, "ux")]
    return _setup(model, truth, dofs, range(3, 9), ["A", "E"], True)


@pytest.fixture(scope="module")
def beam3d():
    model = su.paper_cantilever3d()
    A = model.parameters["A"].copy()
    A[6] *= 0.3
    truth = model.with_parameters(A=A)
    dofs = [(i, c) for i in (3, 6, 9, 12, 15, 18, 20) for c in ("uy", "uz")]
    return _setup(model, truth, dofs, range(5), ["A", "E", "rho", "Iy"], True)


def _direct(obj, x0, t, x_new):
    x = x0.copy()
    x[list(t)] = x_new[list(t)]
    return obj.state(x, want_Q=False).J


def test_removals_and_pairs_exact_on_the_truss(truss):
    ps, obj = truss
    x0 = np.random.default_rng(1).uniform(-0.05, 0.05, ps.size)
    st = obj.state(x0, want_Q=False)
    n0 = obj.n_factorizations
    tr = TrialObjectives(obj, st)
    assert obj.n_factorizations - n0 == obj.data.n_modes          # one factorization per mode, once
    x_new = np.full(ps.size, -1.0)                                 # every member removed (A = 0 or E = 0)
    trials = [(k,) for k in range(ps.size)] + [(43, 44), (23, 45), (0, 50), (44, 96)]
    J = tr.costs(trials, x_new)
    assert obj.n_factorizations - n0 == obj.data.n_modes          # the trials cost no factorization
    assert np.isfinite(J).all()
    Jd = np.array([_direct(obj, x0, t, x_new) for t in trials])
    np.testing.assert_allclose(J, Jd, rtol=1e-10)
    # the missing pair is the best of these trials, by far
    assert int(np.argmin(J)) == trials.index((43, 44)) and J.min() < 1e-3 * np.median(J)


def test_sections_mass_and_same_element_pairs_on_a_3d_beam(beam3d):
    ps, obj = beam3d
    x0 = np.zeros(ps.size)
    st = obj.state(x0, want_Q=False)
    tr = TrialObjectives(obj, st)
    x_new = np.full(ps.size, -0.7)
    A7, E7, Iy7, rho3 = 6, 20 + 6, 60 + 6, 40 + 2
    trials = [(A7,), (E7,), (Iy7,), (rho3,), (A7, rho3), (A7, E7)]
    J = tr.costs(trials, x_new)
    assert np.isfinite(J).all()
    Jd = np.array([_direct(obj, x0, t, x_new) for t in trials])
    # A7 -70 % is the truth: J there is round-off (~1e-19), compared on the scale of J at x0.
    # (A7, E7): one element's matrix at both values (not the sum of the two single changes)
    np.testing.assert_allclose(J, Jd, rtol=1e-9, atol=1e-12 * st.J)


@settings(max_examples=15, deadline=None)
@given(k=st_.integers(0, 101), j=st_.integers(0, 101), v=st_.floats(-0.95, 2.0), seed=st_.integers(0, 10**6))
def test_any_single_or_pair_matches_a_new_state(truss, k, j, v, seed):
    ps, obj = truss
    x0 = np.random.default_rng(seed).uniform(-0.1, 0.1, ps.size)
    st = obj.state(x0, want_Q=False)
    x_new = np.full(ps.size, v)
    t = (k,) if k == j else (k, j)
    J = TrialObjectives(obj, st).costs([t], x_new)[0]
    assert J == pytest.approx(_direct(obj, x0, t, x_new), rel=1e-9)


def test_matrix_groups_decline():
    import scipy.sparse as sp_
    K1 = sp_.diags([2.0, 2.0, 2.0]) - sp_.diags([1.0, 1.0], 1) - sp_.diags([1.0, 1.0], -1)
    K2 = sp_.diags([0.0, 0.0, 1.0])
    model = su.ParametricModel.from_matrices([sp_.csr_matrix(K1), sp_.csr_matrix(K2)], mass=sp_.identity(3).tocsr(),
                                             names=["k1", "k2"])
    data = su.ModalData.from_model(model.with_parameters(k2=np.array([1.5])), modes=range(2),
                                   dofs=[(0, "u"), (2, "u")])
    ps = ParameterSpace(model, ["k1", "k2"])
    obj = ModalForceResidual(ps, data, data.resolve(model), False, np.ones(2))
    st = obj.state(np.zeros(2), want_Q=False)
    assert np.isnan(TrialObjectives(obj, st).costs([(0,), (1,)], np.array([-0.5, 0.5]))).all()


def test_low_rank_state_matches_a_new_state(truss):
    """A whole state (expansions, residuals, residual bases) from low-rank updates, for a move of
    several elements' parameters: what the greedy refits step through."""
    ps, obj = truss
    rng = np.random.default_rng(4)
    x0 = rng.uniform(-0.05, 0.05, ps.size)
    st = obj.state(x0)
    tr = TrialObjectives(obj, st)
    x = x0.copy()
    moved = [3, 23, 44, 60, 74, 95]               # includes A45 / E45: one element, both parameters
    x[moved] = rng.uniform(-0.6, 0.6, len(moved))
    n0 = obj.n_factorizations
    fast = tr.state(x)
    assert obj.n_factorizations == n0
    ref = obj.state(x)
    assert fast.J == pytest.approx(ref.J, rel=1e-9)
    np.testing.assert_allclose(fast.V, ref.V, rtol=0, atol=1e-9 * np.abs(ref.V).max())
    for i in range(len(ref.R)):
        np.testing.assert_allclose(fast.R[i], ref.R[i], rtol=0, atol=1e-9 * np.abs(ref.R[i]).max())
        # same residual space: the projector onto it
        np.testing.assert_allclose(fast.Q[i] @ fast.Q[i].T, ref.Q[i] @ ref.Q[i].T, atol=1e-8)
    A1, g1 = obj.system(fast, np.arange(ps.size))
    A2, g2 = obj.system(ref, np.arange(ps.size))
    # the correction system, in basis-free form (the bases may differ by a rotation)
    np.testing.assert_allclose(A1.T @ g1, A2.T @ g2, rtol=0, atol=1e-8 * np.abs(A2.T @ g2).max())
    np.testing.assert_allclose(A1.T @ A1, A2.T @ A2, rtol=0, atol=1e-8 * np.abs(A2.T @ A2).max())
    same = tr.state(x0)                            # no move: the base state's values, in a new object
    assert same is not st and same.J == st.J and np.array_equal(same.V, st.V)


def test_greedy_with_low_rank_rounds_equals_the_direct_path(monkeypatch):
    """The default call on a truss that lost bay 9's diagonals (V.D-like: 3 rigid + 4 flexible
    modes at 6 random sensors): the greedy selection with its round states from low-rank updates
    finds the same members and values as with every state a new expansion, and pays at most the
    floor's r factorizations per iteration (plus the initial and the final expansion)."""
    from skfem_update.data.modal import rigid_body_shapes

    model = su.paper_truss()
    keep = [k for k in range(model.nelements) if k not in (43, 44)]
    truth = su.truss2d(model.points, model.cells[keep], E=4.0e7, A=1.0, rho=2.588e-4)
    cands = [(n, c) for n in range(model.nnodes) for c in ("ux", "uy")]
    pick = np.random.default_rng(2).choice(len(cands), 6, replace=False)
    flex = su.ModalData.from_model(truth, modes=[4, 5, 11, 12], dofs=[cands[k] for k in sorted(pick)])
    data = su.ModalData(frequencies_hz=np.r_[0.0, 0.0, 0.0, flex.frequencies_hz],
                        shapes=np.c_[rigid_body_shapes(truth, flex.dofs), flex.shapes], dofs=flex.dofs)
    res = su.update(model, data, parameters=["A"], mass=True)
    assert res.method == "greedy"
    c = res.changes["A"]
    assert c[43] < -0.9 and c[44] < -0.9 and np.delete(c, [43, 44]).min() > -0.2
    assert res.cost["low_rank"] > 0
    # r per iteration, plus the initial expansion and the final re-expansion
    assert res.cost["factorizations"] <= data.n_modes * (res.cost["iterations"] + 2)
    # the same call with the low-rank route switched off: every state a new expansion
    monkeypatch.setattr(TrialObjectives, "state", lambda self, x, want_Q=True: None)
    monkeypatch.setattr(TrialObjectives, "costs", lambda self, trials, x_new: np.full(len(trials), np.nan))
    ref = su.update(model, data, parameters=["A"], mass=True)
    np.testing.assert_allclose(c, ref.changes["A"], rtol=0, atol=1e-8)
    assert [h["corrected"] for h in res.history] == [h["corrected"] for h in ref.history]
    assert ref.cost["low_rank"] == 0 and ref.cost["factorizations"] > 3 * res.cost["factorizations"]


def test_small_column_cache_gives_the_same_trials(truss, monkeypatch):
    """The cache of inverse columns starts over when full: the trials do not change."""
    import skfem_update.linalg.lowrank as trials_mod

    ps, obj = truss
    st = obj.state(np.zeros(ps.size), want_Q=False)
    trials = [(k,) for k in range(0, ps.size, 7)] + [(43, 44)]
    x_new = np.full(ps.size, -0.5)
    ref = TrialObjectives(obj, st).costs(trials, x_new)
    monkeypatch.setattr(trials_mod, "CACHE_ENTRIES", 3 * 100)      # about 3 columns of this truss
    small = TrialObjectives(obj, st)
    np.testing.assert_allclose(small.costs(trials, x_new), ref, rtol=1e-12)
    assert max(len(m._col) for m in small.modes) * small.modes[0].size <= max(300, 16 * small.modes[0].size)


def test_a_member_between_two_fixed_nodes_changes_nothing_and_the_update_runs():
    """A member whose DOF are all fixed (here the vertical between the two supports) has no
    free DOF: its trial is the unchanged state (no low-rank columns), and greedy with stiffness
    and mass parameters runs through (it raised on an empty column stack) to the exact truth."""
    X = np.array([[i, 0.0] for i in range(7)] + [[i, 1.0] for i in range(7)])
    m = np.array([[i, i + 1] for i in range(6)] + [[7 + i, 8 + i] for i in range(6)]
                 + [[i, 7 + i] for i in range(7)] + [[i, 8 + i] for i in range(6)])
    mk = lambda E, rho: su.truss2d(X, m, E=E, A=1e-3, rho=rho, fixed=[0, 7])   # noqa: E731
    E0, r0 = np.full(len(m), 2.1e11), np.full(len(m), 7850.0)
    Et, rt = E0.copy(), r0.copy()
    Et[20] *= 0.6
    rt[15] *= 1.5
    dofs = [(3, "uy"), (5, "ux"), (9, "uy"), (10, "ux"), (11, "uy"), (12, "uy"), (13, "ux"), (2, "uy"), (6, "uy")]
    data = su.ModalData.from_model(mk(Et, rt), modes=range(8), dofs=dofs)
    model = mk(E0, r0)
    ps = ParameterSpace(model, ["E", "rho"])
    obj = ModalForceResidual(ps, data, data.resolve(model), True, np.ones(data.n_modes))
    st = obj.state(np.zeros(ps.size))
    fast = TrialObjectives(obj, st)
    k = int(np.flatnonzero((ps.name_of == "E") & (np.arange(ps.size) == 12))[0])   # member 12 = nodes 0-7
    x = np.zeros(ps.size)
    x[k] = -0.5
    assert fast.costs([(k,)], x)[0] == pytest.approx(obj.cost(np.zeros(ps.size)), rel=1e-12)
    res = su.update(model, data, parameters=["E", "rho"], mass=True)
    assert res.status == "converged"
    assert res.changes["E"][20] == pytest.approx(-0.4, abs=1e-6)
    assert res.changes["rho"][15] == pytest.approx(0.5, abs=1e-6)
