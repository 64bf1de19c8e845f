"""Region localization pieces: the multi-resolution dictionary, connected regions, the auto choice."""
import numpy as np
import skfem

import skfem_update as su
from skfem_update.methods.regions import connected_regions, region_dictionary
from skfem_update.updating import ParameterSpace, choose_method


def _plate(nx=24, ny=12):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0)).all())


def test_dictionary_covers_every_element_at_every_scale():
    model = _plate()
    c = model.points[model.cells].mean(axis=1)
    d = region_dictionary(c)
    B = d.B.tocsc()
    for r in np.unique(d.radii):
        cols = np.flatnonzero(d.radii == r)
        covered = np.asarray(B[:, cols].sum(axis=1)).ravel() > 0
        assert covered.all(), f"radius {r}: {np.sum(~covered)} elements in no region"
    sizes = np.diff(B.indptr)
    assert sizes.min() >= 1 and sizes.max() <= 0.3 * model.nelements
    assert d.size <= 2 * model.nelements


def test_connected_regions_split_and_measure():
    model = _plate()
    change = np.zeros(model.nelements)
    c = model.points[model.cells].mean(axis=1)
    a = np.linalg.norm(c - [0.5, 0.5], axis=1) < 0.15
    b = np.linalg.norm(c - [1.5, 0.5], axis=1) < 0.1
    change[a] = -0.4
    change[b] = 0.2
    regs = connected_regions(model, change)
    assert len(regs) == 2
    assert set(regs[0]["elements"].tolist()) == set(np.flatnonzero(a).tolist())
    np.testing.assert_allclose(regs[0]["mean_change"], -0.4)
    np.testing.assert_allclose(regs[0]["centroid"], [0.5, 0.5], atol=0.05)
    cell_area = 2.0 / model.nelements
    np.testing.assert_allclose(regs[0]["size"], a.sum() * cell_area)


def test_auto_picks_regions_for_element_fields_and_modal_for_few_parameters():
    model = _plate(40, 20)
    data = su.ModalData.from_model(model, modes=range(3), dofs=[(30, "uy"), (60, "uy"), (90, "ux")])
    m, why = choose_method(model, data, ParameterSpace(model, ["E"]))
    assert m == "regions" and "element parameters" in why
    truss = su.paper_truss()
    d2 = su.ModalData.from_model(truss, modes=range(5), dofs=[(3, "ux"), (8, "uy"), (15, "uy")])
    assert choose_method(truss, d2, ParameterSpace(truss, ["E", "A"]))[0] == "greedy"
    noisy = su.ModalData.from_model(truss, modes=range(5), dofs=[(3, "ux"), (8, "uy"), (15, "uy")], noise=0.01,
                                    frequency_noise=0.001, seed=0)
    assert choose_method(truss, noisy, ParameterSpace(truss, ["E", "A"]))[0] == "modal-greedy"
    parts = su.ParametricModel.from_matrices([truss.K()], mass=truss.M(), names=["k"])
    dp = su.ModalData.from_model(parts, modes=range(4, 7), dofs=[0, 5, 9])
    assert choose_method(parts, dp, ParameterSpace(parts, ["k"]))[0] == "modal"


def test_default_update_localizes_a_patch_in_a_small_plate():
    """~2,000-DOF plate, E -40 % in a 60-element disk; the updater sees the analytical model only."""
    import importlib.util
    import pathlib
    spec = importlib.util.spec_from_file_location(
        "localize_plate", pathlib.Path(__file__).resolve().parents[1] / "examples" / "localize_plate.py")
    lp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lp)
    case = lp.build_case(2000, patch_elements=60, seed=1)
    res = lp.run(case)
    s = res.summary()
    assert res.method == "regions"
    assert lp.patch_share(case.model, res.changes["E"], case.patch) >= 0.9          # measured 0.99
    assert s["max_frequency_error_after"] <= 0.02 * s["max_frequency_error_before"]  # measured 63x
    # exact data: "converged" only with the residual at its floor (1e-6 of the start)
    assert (res.status == "converged") == (res.cost["residual_ratio"] <= 1e-6)
    assert res.regions, "no region reported"
    truth_c = case.model.points[case.model.cells[case.patch]].mean(axis=(0, 1))
    r_patch = np.sqrt(case.patch.size / case.model.nelements * 2.0 / np.pi)
    assert np.linalg.norm(res.regions[0]["centroid"] - truth_c) < 2 * r_patch
    # a budget of Jacobians, no re-solve per region: the search's 5 and the boundary relaxation's 16
    # (docs/notes/regfin.md), one factorization per mode each
    assert s["cost"]["factorizations"] <= 21 * case.data.n_modes
