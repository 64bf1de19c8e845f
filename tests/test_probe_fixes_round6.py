"""Fixes found by the round-6 held-out probes (``benchmarks/heldout_round6.py``, docs/notes/probe10.md).

Every truth model is built here, apart from the analytical model the update or discovery receives.
"""
import dataclasses
import warnings

import numpy as np
import pytest

import skfem_update as su
from skfem_update.correlation import REPEATED_RTOL
from skfem_update.objective import WhitenedModalMisfit

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def _portal(E):
    x, y = np.meshgrid(np.arange(4) * 4.0, np.arange(4) * 3.0)
    X = np.c_[x.ravel(), y.ravel()]
    idx = np.arange(16).reshape(4, 4)
    m = []
    for j in range(1, 4):
        m += [[idx[j - 1, i], idx[j, i]] for i in range(4)] + [[idx[j, i], idx[j, i + 1]] for i in range(3)]
    m = np.array(m)
    E = np.full(len(m), E0) if np.isscalar(E) else E
    return su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=[0, 1, 2, 3]), len(m)


def _portal_data(seed=0, noise=False):
    model, ne = _portal(E0)
    rng = np.random.default_rng(seed)
    E = np.full(ne, E0)
    E[rng.choice(ne, 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    truth, _ = _portal(E)
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(range(4, 16), 10, replace=False)]
    kw = dict(noise=0.01, frequency_noise=0.001, seed=seed) if noise else {}
    return model, su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **kw)


def test_a_units_finding_is_repeated_in_the_status_words():
    """Frequencies in rad/s given as Hz: the up-front finding (a warning and ``method_reason``) is said
    again by the status, so a user reading ``summary()["status_reason"]`` sees it."""
    model, data = _portal_data()
    bad = dataclasses.replace(data, frequencies_hz=data.frequencies_hz * 2 * np.pi)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, bad, parameters=["E"])
    words = res.summary()["status_reason"]
    assert "units" in words and "2 pi" in words
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plain = su.update(model, data, parameters=["E"])
    assert "units" not in plain.status_reason and "need a look" not in plain.status_reason


def test_shape_rows_in_mixed_units_are_repeated_in_the_status_words():
    """Rotation rows in degrees beside translations in m: the status words say so too."""
    model, ne = _portal(E0)
    rng = np.random.default_rng(0)
    E = np.full(ne, E0)
    E[rng.choice(ne, 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    truth, _ = _portal(E)
    dofs = [(int(n), str(rng.choice(["ux", "uy", "rz"]))) for n in rng.choice(range(4, 16), 10, replace=False)]
    d = su.ModalData.from_model(truth, modes=range(6), dofs=dofs)
    rot = np.array([lab[1] == "rz" for lab in d.dofs])
    assert rot.any()
    d = dataclasses.replace(d, shapes=d.shapes * np.where(rot, 180 / np.pi, 1.0)[:, None])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, d, parameters=["E"])
    assert "degrees" in res.status_reason and "rotation rows" in res.status_reason


def test_a_sensor_dof_listed_twice_says_which_rows_and_what_to_do():
    """Two rows for one DOF (two sensors on it, a roving reference): refused, naming the DOF, its rows
    and the way out."""
    _, data = _portal_data()
    with pytest.raises(ValueError) as exc:
        su.ModalData(frequencies_hz=data.frequencies_hz, shapes=np.vstack([data.shapes, data.shapes[:1]]),
                     dofs=tuple(data.dofs) + (data.dofs[0],))
    msg = str(exc.value)
    assert "duplicate measured DOF" in msg and str(data.dofs[0]) in msg
    assert f"rows [0, {len(data.dofs)}]" in msg and "average" in msg


def _tower(E, iz=8.05e-5):
    """A 1 x 1 bay, 4-storey square-plan 3D frame whose bending pairs lie 0.13-0.16 % apart (Iz 0.6 %
    above Iy): close modes with distinct shapes."""
    idx, X = {}, []
    for k in range(5):
        for j in range(2):
            for i in range(2):
                idx[i, j, k] = len(X)
                X.append([4.0 * i, 4.0 * j, 3.0 * k])
    m = []
    for k in range(1, 5):
        for j in range(2):
            for i in range(2):
                m.append([idx[i, j, k - 1], idx[i, j, k]])
                if i < 1:
                    m.append([idx[i, j, k], idx[i + 1, j, k]])
                if j < 1:
                    m.append([idx[i, j, k], idx[i, j + 1, k]])
    X, m = np.array(X, float), np.array(m)
    E = np.full(len(m), E0) if np.isscalar(E) else E
    return su.frame3d(X, m, E=E, A=A0, Iy=I0, Iz=iz, nu=0.3, rho=RHO, fixed=[0, 1, 2, 3]), X, m


def test_discovery_compares_close_modes_with_the_update_residual_rule():
    """Discovery's misfit clusters close modes at the update residual's threshold (REPEATED_RTOL), not
    at 2 %: on the near-symmetric tower (pairs 0.13-0.16 % apart) a column 12 % softer, 1 % noise, was
    named a mass change of another member with "converged" under the 2 % rule; now the column."""
    import inspect
    assert inspect.signature(WhitenedModalMisfit).parameters["cluster_tol"].default == REPEATED_RTOL
    model, X, m = _tower(E0)
    rng = np.random.default_rng(0)
    col = [k for k, (a, b) in enumerate(m) if np.allclose(X[a, :2], X[b, :2])]
    E = np.full(len(m), E0)
    j = int(rng.choice(col[:8]))
    E[j] *= rng.uniform(0.85, 0.95)
    truth, _, _ = _tower(E)
    dofs = [(int(n), str(d)) for n in range(4, len(X)) for d in ("ux", "uy")]
    dofs = [dofs[i] for i in sorted(rng.choice(len(dofs), 10, replace=False))]
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.002, seed=0)
    loose = WhitenedModalMisfit(data, 1e-3, 1e-2, cluster_tol=0.02)
    tight = WhitenedModalMisfit(data, 1e-3, 1e-2)
    assert tight(model) > 3 * loose(model)            # the pairs' in-plane angle is information
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = su.discover(model, data)
    assert [(e.kind, tuple(e.location)) for e in rep.effects] == [("stiffness_change", (j,))]


def test_shape_std_zero_in_some_entries_is_said():
    """Shape std 0 at one entry per mode (the rest 1 %): the entries are floored and weigh as nearly exact,
    which is said up front (a warning and ``method_reason``) instead of silently."""
    model, data = _portal_data(noise=True)
    z = data.shape_std.copy()
    z[3, :] = 0.0
    with pytest.warns(UserWarning, match="shape_std is 0 at 6 entries"):
        res = su.update(model, dataclasses.replace(data, shape_std=z), parameters=["E"], max_iter=0)
    assert "shape_std is 0" in res.method_reason                   # said before any fit (max_iter=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        su.update(model, data, parameters=["E"], max_iter=0)       # no such words on ordinary std


def test_max_iter_that_regions_does_not_read_is_said():
    """``max_iter=1`` to the region search (which counts regions and a budget, not iterations) is said,
    not dropped; the default says nothing."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 1, 5))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    E = np.ones(model.nelements)
    E[[40, 41, 48, 49]] = 0.6
    labels = model.dof_labels()
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(4), dofs=labels[::4])
    with pytest.warns(UserWarning, match="max_iter=1 is not read by method 'regions'"):
        res = su.update(model, data, parameters=["E"], method="regions", max_iter=1)
    assert "max_iter=1 is not read" in res.method_reason
    from skfem_update.updating import _max_iter_not_read
    assert _max_iter_not_read(50, "regions", True) == "" and _max_iter_not_read(1, "greedy", True) == ""


@pytest.mark.slow
def test_an_effect_made_unnecessary_by_the_exchange_is_dropped():
    """3D frame building (2 x 1 bays, 4 storeys), a 4 t mass at node 26, 18 floor sensors, 1 % noise:
    the first effect picked was another, a second was searched, and the exchange pass then replaced
    the first by the mass, which alone explains the data (chi2 92 against a critical 158); the flexible
    joint kept beside it (BIC 7.6 better, chi2 87) was noise. Backward elimination now drops an effect
    when the others explain the data without it."""
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import heldout_round6 as r6
    model = r6.building()
    X, _, fixed = r6.building_geometry()
    rng = np.random.default_rng(0)
    node = int(rng.choice([i for i in range(len(X)) if i not in fixed]))
    truth = model.with_group(su.mass_group("a", [[model.full_dof(node, d) for d in ("ux", "uy", "uz")]], [4000.0]))
    dofs = r6._floor_sensors(rng, 18)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.002, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = su.discover(model, data)
    assert [(e.kind, tuple(e.location)) for e in rep.effects] == [("added_mass", (node,))]
    assert rep.status == "converged" and rep.chi2_after <= rep.chi2_critical
