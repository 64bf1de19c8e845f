"""Close and repeated modes in the modal-property residual (issue #20), and the per-mode shape std floor.

A beam of square section has repeated bending pairs; a soft patch off the symmetry planes splits
each pair a little, and within the pair the eigen-solver's vectors rotate at a rate of order
1 / gap. Measured modes closer than ``close_rtol`` form one cluster: each measured shape is
compared with the cluster's sensor subspace, the frequencies are paired in sorted order."""
import dataclasses
import functools

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.model.forms import solid_forms
from skfem_update.objective import ModalPropertyResidual, modal_property_residual
from skfem_update.parameters import ParameterSpace
from skfem_update.weights import modal_residual_weights, shape_std_floored


def _square_beam(nx, ny, length):
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, length, nx + 1), np.linspace(0, 0.5, ny + 1),
                                     np.linspace(0, 0.5, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementHex1()))
    k, m = solid_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    return model, mesh.p[:, mesh.t].mean(axis=1).T


@functools.lru_cache(maxsize=1)
def _small_data():
    """216-DOF square beam; truth E -3 % in a corner patch: both bending pairs split by 3e-3 and 7e-4."""
    model, c = _square_beam(8, 2, 2.0)
    patch = np.flatnonzero((c[:, 0] < 0.5) & (c[:, 1] < 0.25) & (c[:, 2] < 0.25))
    xt = np.zeros(model.nelements)
    xt[patch] = -0.03
    truth = model.with_parameters(E=model.parameters["E"] * (1 + xt))
    nodes = np.random.default_rng(1).choice(np.flatnonzero(model.points[:, 0] > 0.1), 8, replace=False)
    data = su.ModalData.from_model(truth, modes=range(5), dofs=[(int(n), d) for n in nodes for d in ("ux", "uy", "uz")])
    return model, data, xt, patch


def _small_case():
    """The objective, evaluated once at the symmetric start (its repeated pairs fix the clusters)."""
    model, data, xt, patch = _small_data()
    ps = ParameterSpace(model, ["E"])
    obj = ModalPropertyResidual(ps, data, data.resolve(model), False, *modal_residual_weights(data))
    obj.at(np.zeros(ps.size))
    return obj, xt, patch


def test_close_clusters_come_from_the_data_and_the_start():
    model, data, _, _ = _small_data()
    ps = ParameterSpace(model, ["E"])
    obj = ModalPropertyResidual(ps, data, data.resolve(model), False, *modal_residual_weights(data))
    fm = data.frequencies_hz
    assert 1e-3 < (fm[1] - fm[0]) / fm[1] < 5e-3 and (fm[4] - fm[3]) / fm[4] < 1e-3
    assert obj.close_groups() == [[3, 4]]               # measured within REPEATED_RTOL
    obj.at(np.zeros(ps.size))                           # the start: both bending pairs repeated
    assert obj.close_groups() == [[0, 1], [3, 4]]
    obj.close_rtol = 0.0
    assert obj.close_groups() == []


def test_subspace_residual_is_rotation_invariant_within_a_cluster():
    obj, xt, _ = _small_case()
    obj.handover = True
    p = obj.at(0.3 * xt)
    lam = obj.data.eigenvalues[obj.flex] * (1 + p.r[:obj.flex.size] / obj.wf[obj.flex])
    groups = obj.close_groups()
    t = 0.7
    Q = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    W = p.shapes.copy()
    W[:, [3, 4]] = W[:, [3, 4]] @ Q                       # another basis of the second pair
    args = (obj.data, obj.rows, obj.wf, obj.ws)
    mix = [obj.handover_weight(G, lam)[0] for G in groups]
    assert mix[0] > 0 and mix[1] == 0                     # the resolved first pair is partly handed over
    r0 = modal_property_residual(lam, p.shapes, *args, groups, mix)
    np.testing.assert_allclose(r0, p.r, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(modal_property_residual(lam, W, *args, groups, mix), r0, rtol=1e-9, atol=1e-13)
    obj.handover = False                                  # the default: the subspace at every split
    assert obj.handover_weight(groups[0], lam) == (0.0, {})
    # the per-mode residual depends on the basis
    single = modal_property_residual(lam, W, *args)
    assert np.linalg.norm(single - r0) > 0.1 * np.linalg.norm(r0)


@pytest.mark.parametrize("t", [1e-4, 1e-2, 0.5, 1.0])
def test_subspace_jacobian_matches_central_differences_across_a_pair_split(t):
    """Along the path x = t x_truth the pairs split from gap 3e-7 (t = 1e-4) to 3e-3 (t = 1); the
    per-mode residual's Jacobian is off by 100 % at gap 3e-6 (FD step 1e-8); the subspace's is not.
    With ``handover`` (t = 0.5 here) the first pair (measured split 3e-3, resolved) is blended
    halfway into the per-vector residual (0 < w < 1: the weight's derivative in the rows)."""
    obj, xt, patch = _small_case()
    obj.handover = t == 0.5
    x = t * xt
    p = obj.at(x)
    f = np.sort(np.sqrt(obj.kept(p.model)[1][:5]))
    assert (f[1] - f[0]) / f[1] < 5e-3
    lam = obj.kept(p.model)[1][obj.kept(p.model)[3]]
    w = [obj.handover_weight(G, lam)[0] for G in obj.close_groups()]
    assert w[1] == 0.0                                  # [3, 4]: measured within close_rtol
    if t == 0.5:
        assert 0.2 < w[0] < 0.8
    cols = np.r_[patch[:2], 20]
    J = obj.jacobian_at(p, cols)
    h = 1e-6
    for a, q in enumerate(cols):
        e = np.zeros_like(x)
        e[q] = h
        fd = (obj.at(x + e, near=p).r - obj.at(x - e, near=p).r) / (2 * h)
        assert np.linalg.norm(fd - J[:, a]) <= 1e-3 * np.linalg.norm(fd)


def _hex1_case(noise):
    """576-DOF square beam (108 hexahedra), E x 0.69 in the 8 cells nearest a random point, 30 random
    sensors (seed 1: the pairs' measured gaps 0.96 % and 1.7 %)."""
    model, c = _square_beam(12, 3, 2.0)
    rng = np.random.default_rng(1)
    centre = np.array([rng.uniform(0.3, 1.5), rng.uniform(0, 0.5), rng.uniform(0.0, 0.5)])
    patch = np.sort(np.argsort(np.linalg.norm(c - centre, axis=1))[:8])
    f = rng.uniform(0.5, 0.7)
    truth = model.with_parameters(E=np.where(np.isin(np.arange(model.nelements), patch), f, 1.0))
    labels = model.dof_labels()
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 30, replace=False))]
    kw = dict(noise=0.01, frequency_noise=0.001, seed=1) if noise else {}
    return model, patch, f - 1, su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **kw)


@pytest.mark.parametrize("noise", [0, 1])
def test_a_split_square_section_pair_that_stalled_now_converges(noise, monkeypatch):
    model, patch, change, data = _hex1_case(noise)
    fm = data.frequencies_hz
    assert np.min(np.diff(fm) / fm[1:]) < 0.02                 # a close measured pair
    res = su.update(model, data, parameters=["E"])
    assert res.status == "converged"
    dE = res.changes["E"]
    if noise:                                               # issue #20 item 3's noisy targets
        assert abs(np.mean(dE[patch]) / change - 1) <= 0.25
        assert np.sum(np.abs(dE[patch])) >= 0.8 * np.sum(np.abs(dE))
    else:
        np.testing.assert_allclose(dE[patch], change, atol=1e-6)
        assert np.sum(np.abs(dE[patch])) >= 0.999 * np.sum(np.abs(dE))
    # the per-mode residual (no clusters) on the same data does not get there
    monkeypatch.setattr(ModalPropertyResidual, "close_rtol", 0.0)
    assert su.update(model, data, parameters=["E"]).status != "converged"


# ------------------------------------------------------------------ per-mode shape std floor
def _noisy_frame():
    X = np.array([[0, 0], [4, 0], [0, 3], [4, 3], [0, 6], [4, 6]], float)
    m = np.array([[0, 2], [1, 3], [2, 3], [2, 4], [3, 5], [4, 5]])
    E = np.full(6, 2.1e11)
    E[3] *= 0.6
    truth = su.frame2d(X, m, E=E, A=0.01, I=8e-5, rho=7850.0, fixed=[0, 1])
    return su.ModalData.from_model(truth, modes=range(4), dofs=[(2, "ux"), (3, "uy"), (4, "ux"), (5, "uy"),
                                   (5, "ux")], noise=0.01, frequency_noise=0.001, seed=0)


def test_shape_std_floor_is_per_mode_and_scale_free():
    d = _noisy_frame()
    S = d.shape_std
    np.testing.assert_array_equal(shape_std_floored(d),
                                  np.maximum(S, 0.1 * np.median(S, axis=0, keepdims=True)))
    c = np.array([1e-3, 1.0, 1e3, 1.0])                    # the same data, shapes scaled per mode
    s = dataclasses.replace(d, shapes=d.shapes * c, shape_std=d.shape_std * c)
    np.testing.assert_allclose(modal_residual_weights(s)[1], modal_residual_weights(d)[1], rtol=1e-12)
    # a mode measured 100x better than the others keeps its own weights (x 100)
    b = np.array([1.0, 1.0, 0.01, 1.0])
    better = dataclasses.replace(d, shape_std=d.shape_std * b)
    np.testing.assert_allclose(modal_residual_weights(better)[1][:, 2], 100 * modal_residual_weights(d)[1][:, 2])
    # a zero entry is raised to 0.1 x its own mode's median
    S0 = d.shape_std.copy()
    S0[1, 3] = 0.0
    z = shape_std_floored(dataclasses.replace(d, shape_std=S0))
    assert z[1, 3] == 0.1 * np.median(S0[S0[:, 3] > 0, 3])


def test_a_flexible_mode_with_all_zero_shape_std_is_refused():
    d = _noisy_frame()
    S0 = d.shape_std.copy()
    S0[:, 2] = 0.0
    with pytest.raises(ValueError, match="shape_std is 0 for the flexible modes"):
        dataclasses.replace(d, shape_std=S0)                 # the data refuse it
    object.__setattr__(d, "shape_std", S0)                 # past the data's check: the weights refuse it too
    with pytest.raises(ValueError, match=r"shape_std is 0 at every sensor for the flexible modes \[3\]"):
        modal_residual_weights(d)
