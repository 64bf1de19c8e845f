"""The steel pedestrian bridge of SMU (946 DOF, 17 stiffness parts, singular mass) through from_matrices."""
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import skfem_update as su

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "smu" / "SteelPedestrianBridgeExp.mat"
NAMES = ["K_Frame", "K_Truss"] + [f"K_Conc{i}" for i in range(1, 12)] + ["K_y1", "K_z1", "K_y2", "K_z2"]
NOMINAL_HZ = [4.66, 4.88, 6.65, 9.90, 11.38]      # SMU's nominal FE model, to the 2 decimals given


def display_round(f, decimals=2):
    """Round as a value shown with 4 decimals (MATLAB ``format short``) and then rounded by hand.

    Mode 2 of these matrices is 4.874976 Hz (verified by residuals and by two solvers): it displays
    as 4.8750, which the reference list rounds half-up to 4.88, while rounding it once gives 4.87.
    """
    shown = np.round(np.asarray(f), 4)
    return np.floor(shown * 10 ** decimals + 0.5 + 1e-9) / 10 ** decimals


@pytest.fixture(scope="module")
def bridge():
    if not DATA.is_file():
        pytest.skip(f"measured data not available: {DATA} is absent (see shared/data/README.md)")
    from scipy.io import loadmat
    return loadmat(str(DATA))


@pytest.fixture(scope="module")
def model(bridge):
    return su.ParametricModel.from_matrices(stiffness_parts=[bridge[n] for n in NAMES], mass=bridge["M0"],
                                            names=NAMES)


def test_parts_add_up_to_K_whole(bridge, model):
    assert all(n in bridge for n in NAMES) and len(NAMES) == 17
    total = sum(sp.csr_matrix(bridge[n]) for n in NAMES)
    Kw = sp.csr_matrix(bridge["K_whole"])
    assert abs(total - Kw).max() <= 1e-12 * abs(Kw).max()
    assert abs(model.K() - Kw).max() <= 1e-12 * abs(Kw).max()
    assert model.ndofs == 946 and list(model.parameters) == NAMES


def test_mass_is_singular(model):
    M = model.M()
    massless = np.flatnonzero(np.abs(M).sum(axis=1).A1 == 0)
    assert massless.size == 474


def test_nominal_frequencies_dense_path(model):
    f, V = model.modes(5, dense_limit=1500)    # dense shift-invert
    np.testing.assert_allclose(display_round(f), NOMINAL_HZ, rtol=0, atol=1e-12)
    M, K = model.M(), model.K()
    np.testing.assert_allclose(V.T @ (M @ V), np.eye(5), atol=1e-10)
    lam = (2 * np.pi * f) ** 2
    res = np.linalg.norm(K @ V - (M @ V) * lam, axis=0) / np.linalg.norm(K @ V, axis=0)
    assert np.all(res < 1e-8), res


def test_sparse_path_agrees(model, bridge):
    fd, Vd = model.modes(5, dense_limit=1500)
    fresh = su.ParametricModel.from_matrices(stiffness_parts=[bridge[n] for n in NAMES], mass=bridge["M0"],
                                             names=NAMES)
    fs, Vs = fresh.modes(5, dense_limit=0)     # sparse eigsh, shift-invert
    np.testing.assert_allclose(fs, fd, rtol=1e-9)
    # same shapes up to sign (the nominal modes are well separated)
    mac = (Vd.T @ (fresh.M() @ Vs)) ** 2
    np.testing.assert_allclose(np.diag(mac), 1.0, atol=1e-8)


def test_changing_a_part_changes_K(model, bridge):
    m2 = model.with_parameters(K_y1=1.5)
    dK = m2.K() - model.K()
    assert abs(dK - 0.5 * sp.csr_matrix(bridge["K_y1"])).max() <= 1e-12 * abs(model.K()).max()
    f2, _ = m2.modes(5)
    f, _ = model.modes(5)
    assert np.all(f2 >= f - 1e-9) and np.any(f2 > f * (1 + 1e-6))   # stiffer supports, higher frequencies
