"""Held-out continuum cases that failed the default call (``benchmarks/heldout_probes.py``).

Every case builds a separate truth model (the analytical model with a patch of changed elements)
and gives ``su.update`` / ``su.discover`` only the analytical model and the data.
"""
import numpy as np
import pytest
import scipy.linalg as sla
import skfem

import skfem_update as su
from skfem_update.correlation import align_degenerate
from skfem_update.methods.regions import share_inside
from skfem_update.model.forms import solid_forms


def square_plate(n=12):
    """Plane-stress Q1 square clamped all round: its symmetry (D4) gives pairs of equal eigenvalues."""
    x = np.linspace(0, 1, n + 1)
    basis = skfem.Basis(skfem.MeshQuad.init_tensor(x, x), skfem.ElementVector(skfem.ElementQuad1()))
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs().all())


def nearest(model, centre, n):
    c = model.points[model.cells].mean(axis=1)
    return np.sort(np.argsort(np.linalg.norm(c - centre, axis=1))[:n])


def test_align_degenerate_keeps_the_eigenbasis_and_takes_the_measured_one():
    """A rotated basis of a repeated eigenvalue is still an M-orthonormal eigenbasis, and the paired
    column is the measured shape when the sensors see it; a simple mode is left alone."""
    rng = np.random.default_rng(3)
    n = 8
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    lam = np.array([1.0, 2.0, 2.0, 2.0, 5.0, 6.0, 7.0, 8.0])
    Mh = np.diag(rng.uniform(1.0, 2.0, n))             # M = Mh^2
    K = Mh @ Q @ np.diag(lam) @ Q.T @ Mh
    M = Mh @ Mh
    w, V = sla.eigh(K, M)
    rows = np.arange(6)
    truth = V[:, 1:4] @ np.linalg.qr(rng.standard_normal((3, 3)))[0]     # another basis of the triple
    measured = np.c_[V[rows, 0], truth[rows, 0], truth[rows, 2]]
    W = align_degenerate(w, V, [0, 2, 3], rows, measured)
    assert np.allclose(W.T @ M @ W, np.eye(n), atol=1e-10)
    assert np.allclose(K @ W, M @ W * w, atol=1e-9)
    assert np.allclose(W[:, [0, 4, 5, 6, 7]], V[:, [0, 4, 5, 6, 7]])
    for col, m in ((2, measured[:, 1]), (3, measured[:, 2])):
        mac = (W[rows, col] @ m) ** 2 / ((W[rows, col] @ W[rows, col]) * (m @ m))
        assert mac > 1 - 1e-10
    # nothing degenerate paired: the same array back
    assert align_degenerate(w, V, [0, 4], rows, measured[:, :2]) is V


def test_square_plate_with_repeated_pairs_localized():
    """The square's pairs of equal eigenvalues: the solver's basis of each pair is arbitrary, the
    data's is the damaged truth's. Scored against the solver's basis, the region search's first
    region raised the misfit and the update returned the model unchanged (status ``max_iter``,
    frequency error 3.22 % -> 3.22 %); in the data's basis it finds the patch exactly."""
    model = square_plate()
    patch = nearest(model, np.array([0.362, 0.275]), 6)
    E = model.parameters["E"].copy()
    E[patch] *= 0.445
    truth = model.with_parameters(E=E)
    # the probe's sensor draw (square, seed 0, case 3): 24 DOF at random
    dofs = [(19, "uy"), (24, "uy"), (40, "uy"), (41, "uy"), (43, "uy"), (55, "ux"), (68, "ux"), (71, "uy"),
            (88, "uy"), (93, "uy"), (98, "uy"), (106, "uy"), (107, "uy"), (114, "ux"), (118, "ux"), (121, "ux"),
            (124, "ux"), (128, "uy"), (137, "uy"), (138, "ux"), (138, "uy"), (141, "ux"), (147, "uy"), (148, "ux")]
    f0, _ = model.modes(8)
    assert np.sum(np.isclose(f0[:-1], f0[1:], rtol=1e-9)) >= 2          # the model has repeated pairs
    data = su.ModalData.from_model(truth, modes=range(8), dofs=dofs)
    res = su.update(model, data, parameters=["E"])
    ch = res.changes["E"]
    assert res.method == "regions" and res.status == "converged", res.status_reason
    assert share_inside(model, ch, patch, rings=0) > 0.99
    assert np.allclose(ch[patch], -0.555, atol=1e-3)


def test_no_region_paying_is_stalled_not_the_iteration_limit():
    """When not even the first region pays the stop rule the search stopped by itself: the status
    says ``stalled`` with the reason, not "the iteration limit was reached"."""
    model = square_plate(10)
    rng = np.random.default_rng(1)
    labels = model.dof_labels()
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 20, replace=False))]
    # noisy data of the model itself, no standard deviations: nothing to find
    clean = su.ModalData.from_model(model, modes=range(6), dofs=dofs)
    noisy = su.ModalData.from_model(model, modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.001, seed=2)
    data = su.ModalData(frequencies_hz=noisy.frequencies_hz, shapes=noisy.shapes, dofs=clean.dofs)
    res = su.update(model, data, parameters=["E"], method="regions")
    assert res.regions == [] or np.max(np.abs(res.changes["E"])) == 0
    assert res.status == "stalled" and "iteration limit" not in res.status_reason, res.status_reason


def free_plate():
    """Plane-stress P1 plate 2 x 1 with no support: three rigid-body modes at 0 Hz."""
    basis = skfem.Basis(skfem.MeshTri.init_tensor(np.linspace(0, 2, 15), np.linspace(0, 1, 8)),
                        skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0})


@pytest.mark.parametrize("rigid_measured", [True, False])
def test_free_free_plate_rigid_modes_measured_or_not(rigid_measured):
    """A free-free test rarely measures the rigid-body modes. The model's three 0 Hz modes are then
    no mechanism: no mechanism warning, and the status is never ``model_cannot_fit`` (it was, with
    the patch found and the frequency error 2.03 % -> 0.063 %); with or without them the same fit."""
    import warnings

    from skfem_update.data.modal import free_rigid_modes
    model = free_plate()
    assert free_rigid_modes(model) == 3
    patch = nearest(model, np.array([0.95, 0.55]), 6)
    E = model.parameters["E"].copy()
    E[patch] *= 0.412
    rng = np.random.default_rng(4)
    labels = model.dof_labels()
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 24, replace=False))]
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(0 if rigid_measured else 3, 9), dofs=dofs)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        res = su.update(model, data, parameters=["E"])
    s = res.summary()
    assert res.status != "model_cannot_fit" and "mechanism" not in res.status_reason, res.status_reason
    assert share_inside(model, res.changes["E"], patch, rings=1) > 0.7
    assert s["max_frequency_error_after"] < 0.05 * s["max_frequency_error_before"]


def edge_on_springs(model, k):
    """Truth: the clamped boundary x = 0 released onto distributed springs of k per unit length
    (area) in every direction, consistent with the element's own shape functions (scikit-fem's
    facet assembly)."""
    import scipy.sparse as sp
    from skfem import BilinearForm
    from skfem.helpers import dot

    from skfem_update.model.parametric import Term, TermGroup
    basis = model.groups[0].basis
    fb = skfem.FacetBasis(basis.mesh, basis.elem, facets=basis.mesh.facets_satisfying(lambda x: np.isclose(x[0], 0)))
    Ks = sp.csr_matrix(BilinearForm(lambda u, v, w: dot(u, v)).assemble(fb))
    d = np.unique(Ks.nonzero()[0])
    where = {int(model.dof_table[n, c]): (int(n), model.dof_names[c]) for n, c in np.argwhere(model.dof_table >= 0)}
    group = TermGroup(name="edge", dofs=d[None, :], params={"k_edge": k},
                      K_terms=(Term(coef=lambda p: p["k_edge"], dcoef={"k_edge": lambda p: np.ones_like(p["k_edge"])},
                                    base=Ks[d][:, d].toarray()[None]),))
    return model.with_released([where[int(i)] for i in d]).with_group(group)


@pytest.mark.parametrize("kind", ["tri P2", "hex"])
def test_elastic_edge_of_higher_order_and_hexahedral_meshes_named(kind):
    """P2 triangles and hexahedra: the boundary sets held the vertices of simplex facets only, so on
    P2 releasing the clamped edge left its mid-side nodes fixed and on hexahedra there was no set at
    all; no candidate could fit an elastic support (soft regions plus a mass or a ground spring
    were named, ``max_iter``). With every DOF node of the facets and the element's own consistent
    matrix the support is named, k to 0.1 %."""
    if kind == "hex":
        mesh = skfem.MeshHex.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 0.4, 3), np.linspace(0, 0.3, 3))
        elem, forms, n_s = skfem.ElementHex1(), solid_forms(nu=0.3), 18
    else:
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 0.5, 3))
        elem, forms, n_s = skfem.ElementTriP2(), su.plane_stress_forms(nu=0.3), 14
    basis = skfem.Basis(mesh, skfem.ElementVector(elem))
    model = su.ParametricModel.from_forms(basis, stiffness=forms[0], mass=forms[1], parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    data = su.ModalData.from_model(edge_on_springs(model, 8.0), modes=range(6),
                                   dofs=su.place_sensors(model, n_s, modes=range(6)))
    rep = su.discover(model, data)
    e = rep.effect
    dirs = "+".join(model.dof_names)
    assert e is not None and (e.kind, e.location) == ("elastic_support", ("x = 0", dirs, "consistent")), rep.message
    assert abs(e.magnitude / 8.0 - 1) < 1e-3 and len(rep.effects) == 1 and rep.status == "converged"


def test_one_direction_sensors_close_pair_found_from_the_frequency_pairing():
    """8 sensors measuring ux only on a cantilever plate whose modes 2-3 are 0.6 % apart: the soft
    patch mixes the pair, and MAC at the sensors paired the measured third mode with the model's
    seventh (3.8 x its frequency). The region search from that start ended ``model_cannot_fit``
    (a measured mode unpaired, frequency error 284 % -> 1,220 %); repeated from the frequency
    pairing it finds the patch."""
    basis = skfem.Basis(skfem.MeshTri.init_tensor(np.linspace(0, 2.5, 26), np.linspace(0, 1, 9)),
                        skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    patch = np.array([107, 114, 115, 122, 123, 307, 314, 315, 316, 323])
    E = model.parameters["E"].copy()
    E[patch] *= 0.44
    dofs = [(78, "ux"), (92, "ux"), (104, "ux"), (125, "ux"), (135, "ux"), (150, "ux"), (167, "ux"), (195, "ux")]
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(6), dofs=dofs)
    res = su.update(model, data, parameters=["E"])
    s = res.summary()
    assert res.status != "model_cannot_fit", res.status_reason
    assert share_inside(model, res.changes["E"], patch, rings=1) > 0.8
    assert s["max_frequency_error_after"] < 0.01


if __name__ == "__main__":
    pytest.main([__file__, "-q"])
