"""Noisy region searches that finish as far as the data allow (issue #20 items 1, 3 and 5).

* A softer and a stiffer patch at once: the boundary moves of the first region found used to spend
  the search's budget before the second was screened (one patch found, the largest frequency error
  grown: ``worse_than_start``); a further region that the data still demand is now searched on the
  relaxation's budget (``regions._more_regions``).
* Inside a region found from noisy data the status says what the data do not determine: the rank
  over its elements and, where it holds, that the region one facet ring larger (or its inner part)
  at the factor reproducing its effect fits alike (``identifiability._inside_regions``).
* A search that ends above its start's misfit returns the start (``regions._start_kept``).

The measured data come from a separate truth model; the updater sees the analytical model only."""
import warnings

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.methods import regions
from skfem_update.methods.regions import grow
from skfem_update.model.geometry import element_centroids, element_measures


def _plate(nx=20, ny=10):
    """P1 plane-stress plate 2 x 1 clamped at x = 0, E = rho = 1."""
    from skfem_update.model.forms import plane_stress_forms

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms(nu=0.3)
    fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=fixed)


def _nearest(model, centre, n):
    return np.sort(np.argsort(np.linalg.norm(element_centroids(model) - centre, axis=1))[:n])


def _sensors(model, n, rng):
    labels = model.dof_labels()
    return [labels[i] for i in sorted(rng.choice(len(labels), n, replace=False))]


def _two_patch_case(seed, noise):
    """E x 0.6 in one 12-triangle patch and x 1.6 in another (places and 30 sensors drawn from ``seed``)."""
    model = _plate()
    rng = np.random.default_rng(seed)
    a = _nearest(model, [rng.uniform(0.3, 0.9), rng.uniform(0.25, 0.75)], 12)
    b = _nearest(model, [rng.uniform(1.2, 1.8), rng.uniform(0.25, 0.75)], 12)
    dofs = _sensors(model, 30, rng)
    E = model.parameters["E"].copy()
    E[a] *= 0.6
    E[b] *= 1.6
    kw = dict(noise=0.01, frequency_noise=0.001, seed=seed) if noise else {}
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(8), dofs=dofs, **kw)
    return model, data, [a, b], [-0.4, 0.6]


def _update(model, data, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return su.update(model, data, parameters=["E"], **kw)


def _scores(model, res, patches):
    ch, w = res.changes["E"], element_measures(model)
    near = np.unique(np.concatenate([grow(model, p, 1) for p in patches]))
    share = float(np.sum(np.abs(ch[near])) / np.sum(np.abs(ch)))
    return share, [float(np.sum(ch[p] * w[p]) / np.sum(w[p])) for p in patches]


def test_a_softer_and_a_stiffer_patch_in_noise_are_both_found():
    model, data, patches, truth = _two_patch_case(1, noise=True)
    res = _update(model, data)
    share, means = _scores(model, res, patches)
    assert res.method == "regions"
    assert res.status == "converged", res.status_reason        # was worse_than_start, share 0.49
    assert res.cost["fit_after"] <= res.cost["fit_threshold"]
    assert share >= 0.8
    for mu, t in zip(means, truth):
        assert 0.5 <= mu / t <= 1.5, (means, truth)
    assert "beyond the search's budget" in res.message


def test_a_softer_and_a_stiffer_patch_noise_free_reach_the_floor():
    model, data, patches, truth = _two_patch_case(2, noise=False)
    res = _update(model, data)
    share, means = _scores(model, res, patches)
    assert res.status == "converged", res.status_reason        # was worse_than_start, the soft patch unfound
    assert share > 0.999
    np.testing.assert_allclose(means, truth, atol=1e-3)


def _one_patch_case(seed, noise=0.01):
    """E x 0.6 in a 30-triangle patch of a 900-triangle plate, 6 modes at 30 sensors."""
    model = _plate(30, 15)
    rng = np.random.default_rng(seed)
    patch = _nearest(model, [rng.uniform(0.6, 1.4), rng.uniform(0.3, 0.7)], 30)
    E = model.parameters["E"].copy()
    E[patch] *= 0.6
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(6), dofs=_sensors(model, 30, rng),
                                   noise=noise, frequency_noise=noise / 10, seed=seed)
    return model, data, patch


def test_a_noisy_region_says_what_the_data_cannot_tell_apart_inside_it():
    model, data, patch = _one_patch_case(0)
    res = _update(model, data)
    assert res.method == "regions" and res.regions
    ident = res.identifiability
    inside = ident["inside_regions"]
    first = inside[0]
    assert first["n_elements"] == len(res.regions[0]["elements"])
    # a 1 % noise fixes fewer combinations than the region has elements, and the words say so
    assert first["rank"] < first["n_elements"]
    assert "cannot" in ident["words"] and "told apart" in res.status_reason
    # the alternatives are fitted, not asserted: the one reported alike is within the threshold
    from skfem_update.identifiability import TRADE_CHI2
    alike = [it[k] for it in inside for k in ("larger", "inner") if k in it and it[k]["dchi2"] < TRADE_CHI2
             and it[k]["change"] > -1]
    assert ("size and its strength are not told apart" in ident["words"]) == bool(alike)
    for it in inside:
        for alt in (it[k] for k in ("larger", "inner") if k in it):
            # the same overall effect: a larger region takes a milder change, a smaller a stronger one
            assert alt["change"] * it["mean_change"] > 0
            assert (alt["n_elements"] - it["n_elements"]) * (abs(alt["change"]) - abs(it["mean_change"])) < 0
    # the claim checked on the model itself: a region one facet ring larger at the reported change
    # (the rest of the answer kept) fits the data within the critical chi2 as well
    from skfem_update.model.geometry import MeshAdjacency
    from skfem_update.objective import WhitenedModalMisfit

    G = MeshAdjacency(model.cells, cell_type=model.cell_type).facet_graph()
    checked = 0
    for it in inside:
        alt = it.get("larger")
        if alt is None or alt["dchi2"] >= TRADE_CHI2:
            continue
        e = np.asarray(res.regions[it["region"] - 1]["elements"])
        ring = np.setdiff1d(np.unique(G[e].indices), e)
        x = res.changes["E"].copy()
        x[np.r_[e, ring]] = alt["change"]
        chi2 = WhitenedModalMisfit(data, 1e-3, 1e-2)(model.with_parameters(E=model.parameters["E"] * (1.0 + x)))
        assert chi2 <= res.cost["fit_threshold"], (chi2, res.cost["fit_after"])
        checked += 1
    assert checked


def test_noise_free_regions_carry_no_inside_analysis():
    model, data, _ = _one_patch_case(0, noise=0.0)
    res = _update(model, data)
    assert res.regions and "inside_regions" not in res.identifiability


def test_a_search_ending_above_its_start_returns_the_start(monkeypatch):
    model, data, _ = _one_patch_case(0)
    original = regions.localize_regions

    def worse(*a, **kw):                         # a stage that accepted a point above the start
        out = original(*a, **kw)
        out["cost"] = 2.0 * out["cost0"]
        return out

    monkeypatch.setattr(regions, "localize_regions", worse)
    res = _update(model, data, method="regions")
    assert not np.any(res.x)
    assert "the start model is returned" in res.message
    assert res.status != "converged"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 4, 5])
def test_softer_and_stiffer_patches_other_seeds(seed):
    for noise in (False, True):
        model, data, patches, truth = _two_patch_case(seed, noise)
        res = _update(model, data)
        share, means = _scores(model, res, patches)
        assert res.status == "converged", (seed, noise, res.status_reason)
        assert share >= (0.8 if noise else 0.99)
        for mu, t in zip(means, truth):
            assert 0.5 <= mu / t <= 1.5, (seed, noise, means)
