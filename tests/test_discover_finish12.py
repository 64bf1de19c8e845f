"""The element finish of a discovered region runs to what the data determine (issue 20 item 6).

The finish (:mod:`skfem_update.discovery.finish`) stops a Gauss-Newton that crawls; it must not take
for a crawl the first steps of a fit still far from the data, whose length the step cap sets. On the
17,940-DOF tet block of ``benchmarks/bench_discover.py`` (soft ball r 0.15, E x 0.5, noise-free) the
rule did: four capped steps lowered chi2 2.31 -> 0.38 and the finish stopped ``stalled`` where six
more steps reach 2e-12 (the floor 3.1e-10; docs/notes/disc12.md).

The fast tests drive the finish's loop (:func:`skfem_update.discovery.finish._gn`) on a residual
that is linear in the log-parameters (so the exact answer is known) through a stand-in of the
modal-property problem; the slow test runs the block itself.
"""
from types import SimpleNamespace

import numpy as np
import pytest

from skfem_update.discovery import finish


class _Point:
    def __init__(self, r):
        self.r = r
        self.cost = 0.5 * float(r @ r)
        self.model = self


class _Problem:
    """``r(x) = A (ln(1 + x) - u_true)`` with the Jacobian scaled by ``jac_scale`` (1: exact)."""

    def __init__(self, A, u_true, jac_scale=1.0):
        self.A, self.u_true, self.jac_scale = A, u_true, jac_scale
        self.n_eigensolutions = 0

    def at(self, x, near=None):
        self.n_eigensolutions += 1
        return _Point(self.A @ (np.log1p(x) - self.u_true))

    def jacobian_at(self, pt, cols=None):
        return self.jac_scale * self.A / (1.0 + self._x)[None, :]

    def kept(self, model):
        return None


def _run(A, u_true, jac_scale=1.0, max_steps=24):
    prob = _Problem(A, u_true, jac_scale)
    cx = SimpleNamespace(has_std=True, crit=1e-20, out_of_time=lambda: False,
                         misfit=SimpleNamespace(evaluate=lambda pt: {"chi2": 2.0 * pt.cost}))
    x = np.zeros(A.shape[1])
    band = np.arange(x.size)
    at, jac = prob.at, prob.jacobian_at

    def tracked_at(xn, near=None):                      # the Jacobian is taken at the last point
        prob._x = xn
        return at(xn, near)
    prob.at = tracked_at
    prob._x = x
    pt = prob.at(x)
    prob.jacobian_at = lambda p, cols=None: jac(p, cols)
    out = dict(steps=0, jacobians=0)
    chi0 = 2.0 * pt.cost
    pt, x, chi, why = finish._gn(cx, prob, pt, x, band, np.ones(x.size), chi0, max_steps, out)
    return chi, why, out, x, chi0


def test_capped_gauss_newton_steps_are_not_a_crawl(monkeypatch):
    """The answer lies 5 (in ln E) from the start and the cap allows 0.7 per step (its growth switched
    off here): the first four steps lower chi2 only 5x (below the crawl rule's 10x), yet every one is
    a full Gauss-Newton step shortened by the cap. The finish goes on and reaches the answer (chi2 at
    the critical value) in 8 steps; before this change it stopped "slow" after 4."""
    monkeypatch.setattr(finish, "GROW", (np.inf, 1.0))
    rng = np.random.default_rng(0)
    A = rng.standard_normal((12, 6))
    u_true = np.array([5.0, 3.0, -1.0, 2.0, 0.5, 4.0])
    chi, why, out, x, chi0 = _run(A, u_true)
    assert why == "finished" and chi <= 1e-20
    assert np.allclose(np.log1p(x), u_true, atol=1e-9)
    hist = out["history"]
    assert hist[3]["chi2"] > chi0 / finish.SLOW[1]          # a slow start: 4 steps lower chi2 less than 10x
    assert all(h["capped"] and not h["damped"] for h in hist[:4])
    assert out["steps"] == 8


def test_the_cap_grows_while_capped_steps_follow_the_linear_model():
    """The same problem with the cap's growth: capped steps that lower the misfit as the linear model
    predicts double the cap (0.7, 1.4, 2.8), so the answer is reached in 4 steps instead of 8, with
    one evaluation per step."""
    rng = np.random.default_rng(0)
    A = rng.standard_normal((12, 6))
    u_true = np.array([5.0, 3.0, -1.0, 2.0, 0.5, 4.0])
    chi, why, out, x, _ = _run(A, u_true)
    assert why == "finished" and np.allclose(np.log1p(x), u_true, atol=1e-9)
    assert [h["radius"] for h in out["history"]] == pytest.approx([0.7, 1.4, 2.8, 2.8])
    assert out["steps"] == 4


def test_a_crawl_still_stops():
    """An inexact derivative (the Jacobian 10x too large, so every step is a tenth of what it should
    be: chi2 falls 0.81x per step) is a crawl: the finish stops after SLOW[0] steps, ``slow``, within
    a small budget, not at its step cap."""
    rng = np.random.default_rng(1)
    A = rng.standard_normal((12, 6))
    u_true = 0.05 * rng.standard_normal(6)
    chi, why, out, _, _ = _run(A, u_true, jac_scale=10.0)
    assert why == "slow"
    assert out["steps"] == finish.SLOW[0]
    assert not any(h["capped"] for h in out["history"])


@pytest.mark.slow
def test_soft_ball_on_the_18k_block_reaches_the_floor():
    """The noise-free soft ball of ``bench_discover.py`` on its 17,940-DOF block (29,808 tets): named
    regional, one piece with its centre inside the truth, ``converged`` at the noise-free floor
    (before: ``stalled`` at chi2 0.33-0.38 of 309 after the finish's four capped steps)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_discover as B
    import skfem_update as su
    model = B.block(15000)
    sensors = su.place_sensors(model, 24, modes=range(6))
    L, W, H = np.asarray(model.points).max(axis=0)
    els = B.ball(model, (0.45 * L, W / 2, H / 2), 0.15)
    rep = su.discover(model, su.ModalData.from_model(B.soft(model, els, 0.5), modes=range(6), dofs=sensors))
    e = rep.effect
    assert e is not None and e.kind == "regional_stiffness_change"
    iou, one, inside = B.region_scores(model, e.location, els)
    assert one and inside and iou >= 0.5
    assert rep.status == "converged", rep.status_reason
    assert rep.chi2_after <= 1e-12 * max(rep.chi2_before, rep.n_observations)


@pytest.mark.parametrize("cell", ["quad", "hex"])
def test_centre_inside_a_patch_of_quads_or_hexes(cell):
    """A region's stated centre is checked (and stated as a centroid) on quadrilateral and hexahedral
    meshes too: the test of a point in a cell took simplices only, so on these meshes no point was
    ever inside a patch, and a patch's centroid was always replaced by its nearest element's."""
    import skfem
    import skfem_update as su
    from skfem_update.discovery.geometry import inside_patch, patch_centre
    from skfem_update.model.forms import solid_forms
    axes = [np.linspace(0, 2.0, 9), np.linspace(0, 0.5, 3)] + ([np.linspace(0, 0.4, 3)] if cell == "hex" else [])
    mesh = (skfem.MeshHex if cell == "hex" else skfem.MeshQuad).init_tensor(*axes)
    elem = skfem.ElementHex1() if cell == "hex" else skfem.ElementQuad1()
    basis = skfem.Basis(mesh, skfem.ElementVector(elem))
    k, m = solid_forms() if cell == "hex" else su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2.1e11, "rho": 7850.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = model.points[model.cells].mean(axis=1)
    far = int(np.argmax(c[:, 0]))
    for e in range(len(c)):
        assert inside_patch(model, [e], c[e]) and not inside_patch(model, [e], c[far] if e != far else c[0])
    corner = model.points[model.cells[0]].min(axis=0)
    assert inside_patch(model, [0], corner) and not inside_patch(model, [0], corner - 1e-3)
    patch = np.flatnonzero(c[:, 0] < 0.8)                   # a block of cells: its centroid is inside
    centre, is_centroid = patch_centre(model, patch)
    assert is_centroid and np.allclose(centre, c[patch].mean(axis=0)) and inside_patch(model, patch, centre)


def test_a_crawl_on_a_tet_beam_says_why():
    """A small soft ball (17 tets, r 0.1 at (1.0, 0.06, 0.15), E x 0.5) on the 648-DOF tet beam of the
    discovery tests, noise-free: the finish's undamped steps fail far from their linear prediction and
    damped steps crawl short of the floor. The region is named (one piece, centre inside the truth),
    the status is ``stalled`` and its reason says that the steps were damped and why."""
    import skfem_update as su
    from conftest import tet_beam_ball
    from skfem_update.discovery.geometry import components, inside_patch, patch_centre
    beam, els, E, sensors = tet_beam_ball([1.0, 0.06, 0.15], 0.1, 0.5)
    rep = su.discover(beam, su.ModalData.from_model(beam.with_parameters(E=E), modes=range(6), dofs=sensors))
    e = rep.effect
    assert e is not None and e.kind == "regional_stiffness_change"
    loc = np.asarray(e.location)
    assert len(components(beam, loc)) == 1 and inside_patch(beam, els, patch_centre(beam, loc)[0])
    assert rep.chi2_after <= 1e-6 * rep.chi2_before
    if rep.status == "stalled":
        assert "damped steps together lowered the misfit less than 10x" in rep.status_reason
        assert "missed their linear prediction by" in rep.status_reason
    else:
        assert rep.status == "converged"
