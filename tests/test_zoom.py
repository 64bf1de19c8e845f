"""The paper's zoom (Sec. IV.A, Eq. 28-31, Appendix B) on V.A: ``method="sbebe", zoom=True``.

Measured data come from the nominal truss (the truth); the updater sees the perturbed analytical
model (E24 +50 %, E46 -50 %) and the measurements only. The truth to find: EA24 -33.3 %, EA46 +100 %.
"""
import importlib.util
import sys
from pathlib import Path

from types import SimpleNamespace

import numpy as np
import pytest

import skfem_update as su
from skfem_update.methods import sbebe as U
from skfem_update.methods.modal_force import ForceProblem, start
from skfem_update.updating import _prepare
from skfem_update.weights import force_weights

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def va():
    spec = importlib.util.spec_from_file_location("paper_va", EXAMPLES / "paper_va.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_va"] = mod
    spec.loader.exec_module(mod)
    return mod


def zoomed(model, data, **kw):
    kw.setdefault("max_iter", 100)
    return su.update(model, data, parameters=["A", "E"], mass=False, method="sbebe", zoom=True, **kw)


def complete_data(truth, model):
    return su.ModalData.from_model(truth, modes=range(8), dofs=list(range(model.ndofs)))


def floor_reached(res, tol=1e-10):
    """The loop's floor: J <= tol J0, i.e. residual <= sqrt(tol) x the initial one."""
    h = res.history
    return h[-1]["residual"] <= np.sqrt(tol) * h[0]["residual"]


def test_complete_data_finds_24_and_46(va):
    """Every free DOF measured, exact data: the modal force residual lives at the nodes of 24 and
    46 only, and the zoom corrects exactly those two members (within 1 %), errors >= 100x down."""
    truth, model = va.models()
    res = zoomed(model, complete_data(truth, model))
    ea = res.effective_changes["EA"]
    assert abs(ea[23] + 1 / 3) <= 0.01 / 3 and abs(ea[45] - 1.0) <= 0.01
    others = np.delete(np.abs(ea), [23, 45])
    assert others.max() < 1e-3
    s = res.summary()
    assert s["max_frequency_error_after"] * 100 <= s["max_frequency_error_before"]
    assert res.status == "converged" and floor_reached(res)
    # the zoom stays on the erroneous members: nothing but their parameters is ever corrected
    corrected = {lab for h in res.history[1:] for lab in h["corrected"]}
    assert corrected <= {"A24", "E24", "A46", "E46"}, corrected


def test_first_zoom_set_with_complete_data_is_the_erroneous_members(va):
    """Eq. 28-31 at the first iteration: the residual is non-zero at the nodes of 24 and 46 only;
    the DOF set, its elements and the Eq. 30 scores retain members 24 and 46 and nothing else."""
    truth, model = va.models()
    data = complete_data(truth, model).labelled(model)
    problem, _ = _prepare(model, data, ["A", "E"], False, 50, None, "sbebe", None, None, None, False, None, None,
                          None, None)
    fp, st, _ = start(problem, force_weights(problem.data, "relative"))
    ps = problem.space
    R = np.max(np.abs(np.column_stack(st.R)), axis=1)
    nodes = {model.dof_label(int(j))[0] for j in np.flatnonzero(R > 1e-8 * R.max())}
    assert nodes == set(model.cells[23].tolist()) | set(model.cells[45].tolist())
    chosen, _ = U.zoom_set(fp, st, 0.5)
    assert {int(ps.element_of[k]) for k in chosen} == {23, 45}


def test_paper_seven_sensor_draw_localizes(va):
    """The paper's case (3 horizontal + 4 vertical DOF at distinct random nodes, examples/paper_va.py
    SEED): 24 and 46 are the two largest |EA| changes with the right signs, at their true values."""
    res = va.run("sbebe", zoom=True, max_iter=100)
    assert va.located(res) and va.found(res, tol=0.01)
    s = res.summary()
    assert s["max_frequency_error_after"] * 100 <= s["max_frequency_error_before"]
    assert res.status == "converged" and floor_reached(res)
    # a zoom: fewer parameters per iteration than the 102 of the unzoomed loop
    assert max(len(h["corrected"]) for h in res.history[1:]) < 0.3 * 102


def test_frame_with_complete_data_localizes():
    """Another structure: the V.B cantilever frame with E of elements 6 and 15 wrong (+40 %, -30 %);
    complete exact data, parameters E and A: the zoom corrects those two E and finds the truth."""
    truth = su.paper_cantilever2d()
    E = truth.parameters["E"].copy()
    E[[5, 14]] *= [1.4, 0.7]
    model = truth.with_parameters(E=E)
    data = su.ModalData.from_model(truth, modes=range(5), dofs=list(range(model.ndofs)))
    res = su.update(model, data, parameters=["E", "A"], method="sbebe", zoom=True, max_iter=50)
    dE = res.changes["E"]
    np.testing.assert_allclose(dE[[5, 14]], [1 / 1.4 - 1, 1 / 0.7 - 1], rtol=1e-3)
    assert np.max(np.abs(np.delete(dE, [5, 14]))) < 1e-4
    assert res.status == "converged"


def test_stopped_short_is_not_converged(va):
    """Two iterations on the paper's 7-sensor case: the residual is not at its floor, so the status
    says max_iter, not converged."""
    res = va.run("sbebe", zoom=True, max_iter=2)
    assert res.status == "max_iter" and not res.converged
    assert not floor_reached(res)


def test_zoom_that_cannot_fit_does_not_claim_convergence(va):
    """Only members 1-10 may change while the errors are in 24 and 46: the zoom stalls above the
    floor and says so (stagnated / max_iter / worse_than_start), never converged."""
    truth, model = va.models()
    els = list(range(10))
    res = zoomed(model, complete_data(truth, model), elements={"A": els, "E": els}, max_iter=30)
    assert res.status != "converged" and not res.converged
    assert not floor_reached(res)
    if res.status == "stagnated":
        assert "above the floor" in res.message


def test_converged_zoom_reaches_the_floor(va):
    """Whatever the draw: a zoomed run that says converged has its residual at the floor and its
    frequency errors down 100x; one that does not is not called converged."""
    truth, model = va.models()
    for seed in (1, 2):
        res = zoomed(model, va.data_for(truth, seed))
        s = res.summary()
        if res.status == "converged":
            assert floor_reached(res)
            assert s["max_frequency_error_after"] * 100 <= s["max_frequency_error_before"]
        else:
            assert not floor_reached(res)


def test_damping_meets_the_step_limit():
    """The Levenberg-Marquardt parameter of the zoom's step: 0 when the Gauss-Newton step is within
    the limit, else the one whose largest component equals the limit."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((12, 4))
    A[:, 3] *= 1e-4                          # a nearly blind parameter: huge Gauss-Newton component
    g = rng.standard_normal(12)
    gn = np.linalg.lstsq(A, -g, rcond=None)[0]
    assert U._damping(A, g, 2 * np.max(np.abs(gn)), 1e-12) == 0.0
    mu = U._damping(A, g, 0.5, 1e-12)
    dx = -np.linalg.solve(A.T @ A + mu ** 2 * np.eye(4), A.T @ g)
    assert mu > 0 and np.max(np.abs(dx)) == pytest.approx(0.5, rel=1e-6)


def test_own_step_scores_are_the_linearized_decrease():
    """Eq. 30 with a parameter's own correction: sqrt of the linearized decrease of J, and with the
    correction clipped to the step limit a nearly blind column explains only what one step may."""
    rng = np.random.default_rng(1)
    A = rng.standard_normal((20, 3))
    A[:, 2] *= 1e-3
    g = A[:, 2] * 50.0 + 0.01 * rng.standard_normal(20)     # explained by column 2 with dx = -50

    class St:
        x = np.zeros(3)

    def fp(max_step):
        problem = SimpleNamespace(lo=np.full(3, -np.inf), hi=np.full(3, np.inf),
                                  options=SimpleNamespace(max_step=max_step))
        return ForceProblem(problem, None, None, [])

    free = U._own_step_scores(fp(np.inf), St(), A, g)
    np.testing.assert_allclose(free, np.abs(A.T @ g) / np.linalg.norm(A, axis=0))
    assert np.argmax(free) == 2
    limited = U._own_step_scores(fp(0.5), St(), A, g)
    d, n = abs(A[:, 2] @ g), A[:, 2] @ A[:, 2]
    np.testing.assert_allclose(limited[2] ** 2, 2 * 0.5 * d - 0.25 * n)      # J decrease with |dx| = 0.5
    np.testing.assert_allclose(limited[:2], free[:2])                         # within the limit: unchanged
    assert limited[2] < 0.2 * free[2] and np.argmax(limited) != 2


@pytest.mark.slow
def test_random_seven_sensor_draws(va):
    """10 seeded draws of the paper's sensor rule (3 x + 4 y DOF at distinct nodes), noise-free:
    localized = 24 and 46 the two largest |EA| changes with the right signs (measured 10/10, every
    one also within 1 % of the truth with max frequency error down >= 1e4x)."""
    truth, model = va.models()
    ok, exact = [], []
    for seed in range(10):
        res = zoomed(model, va.data_for(truth, seed))
        ok.append(bool(va.located(res)))
        exact.append(bool(va.found(res, tol=0.01)))
        if res.status == "converged":
            assert floor_reached(res)
    print(f"V.A zoom, random 7-DOF draws: localized {sum(ok)}/10, within 1 % {sum(exact)}/10")
    assert sum(ok) >= 8, ok
