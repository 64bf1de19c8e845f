"""Pairing where a few sensors cannot tell a structure's close modes apart.

A 3-bay, 3-storey portal frame (21 members, 45 DOF) has modes 3-6 within 55 % of each other; at 8
sensors their MACs are 0.8-0.93 among themselves. The assignment of largest total MAC then paired a
measured mode with a model mode at twice its frequency, and the modal-property fit of noisy data
never recovered from that start (0 of 10 random cases located). Frequencies now break near-ties
(:data:`skfem_update.correlation.FREQUENCY_TIEBREAK`) and the fit retries from a frequency pairing.
"""
import numpy as np
import pytest

import skfem_update as su
from skfem_update.correlation import FREQUENCY_TIEBREAK, pair_by_frequency


def test_near_tie_in_mac_goes_to_the_closer_frequency():
    # two analytical modes the sensors see alike (MAC 1 and 0.99 with the measured one), 10 Hz and 50 Hz
    v = np.array([1.0, 0.5, 0.2])
    w = v + np.array([0.0, 0.0, 0.08])
    p = su.pair_modes([10.0, 50.0], np.c_[w, v], [11.0], v[:, None])
    assert p.pairs == [(0, 0)]
    # where the shapes differ clearly, the MAC decides alone (a swapped pair is still found by shape)
    u = np.array([0.2, -1.0, 0.6])
    p = su.pair_modes([10.0, 12.0], np.c_[u, v], [10.1, 11.9], np.c_[v, u])
    assert p.pairs == [(0, 1), (1, 0)] and p.swapped == [(0, 1), (1, 0)]
    assert 0 < FREQUENCY_TIEBREAK <= 0.1


def test_pair_by_frequency_preserves_order_and_skips_modes():
    assert pair_by_frequency([5.0, 9.0, 10.5, 20.0], [9.5, 19.0]) == [(0, 1), (1, 3)]
    assert pair_by_frequency([0.0, 3.0, 6.0], [0.0, 6.1]) == [(1, 2)]


def portal():
    x, y = np.meshgrid(np.arange(4) * 4.0, np.arange(4) * 3.0)
    nodes = np.c_[x.ravel(), y.ravel()]
    idx = np.arange(16).reshape(4, 4)
    members = []
    for j in range(1, 4):                                   # per storey: 4 columns, then 3 beams
        members += [[idx[j - 1, i], idx[j, i]] for i in range(4)] + [[idx[j, i], idx[j, i + 1]] for i in range(3)]
    return nodes, np.array(members), list(idx[0])


@pytest.fixture(scope="module")
def frame_case():
    nodes, members, fixed = portal()
    E0 = np.full(len(members), 2.1e11)
    E = E0.copy()
    E[[9, 10]] *= [1 - 0.457, 1 - 0.215]
    make = lambda E: su.frame2d(nodes, members, E=E, A=0.01, I=8e-5, rho=7850.0, fixed=fixed)  # noqa: E731
    dofs = [(13, "uy"), (5, "uy"), (6, "uy"), (14, "ux"), (8, "ux"), (15, "uy"), (7, "ux"), (10, "ux")]
    data = su.ModalData.from_model(make(E), modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.001, seed=1)
    return make(E0), data, E / E0 - 1


def test_the_start_pairing_by_mac_alone_is_far_off_in_frequency(frame_case):
    model, data, _ = frame_case
    f, V = model.modes(12)
    rows = data.resolve(model)
    mac = su.mac(V[rows], data.shapes)
    assert mac[8, 2] > 0.9 and mac[2, 3] > 0.85        # measured mode 3 looks like model modes 3 and 9
    assert f[8] > 1.8 * data.frequencies_hz[2]


def test_noisy_frame_with_few_sensors_is_located(frame_case):
    model, data, truth = frame_case
    res = su.update(model, data, parameters=["E"])
    assert res.method == "modal (greedy)" and res.status == "converged"
    dE = res.changes["E"]
    assert set(np.argsort(-np.abs(dE))[:2]) == {9, 10}
    assert np.allclose(dE[[9, 10]], truth[[9, 10]], atol=0.05)
    assert np.max(np.abs(np.delete(dE, [9, 10]))) < 0.02


def test_noise_free_stiffness_and_mass_change_after_a_selection_that_lost_a_mode():
    """Noise-free data, E -49 % in one member and rho +31 % in another, 10 sensors: the sparse SB-EBE
    selection picks a wrong member first and ends with a measured mode paired with nothing
    (``worse_than_start``: the mode paired at the start); "auto" then runs the modal-property fit,
    which reaches the floor with the two truth parameters. (Before, "auto" stopped at the greedy
    result: max error 44 % -> n/a.)"""
    X, m, fixed = portal()
    rng = np.random.default_rng(0)
    ne = len(m)
    mk = lambda E, rho: su.frame2d(X, m, E=E, A=0.01, I=8e-5, rho=rho, fixed=fixed)   # noqa: E731
    E0, r0 = np.full(ne, 2.1e11), np.full(ne, 7850.0)
    bad = rng.choice(ne, 2, replace=False)
    Et, rt = E0.copy(), r0.copy()
    Et[bad[0]] *= rng.uniform(0.5, 0.8)
    rt[bad[1]] *= rng.uniform(1.3, 2.0)
    free = [i for i in range(len(X)) if i not in fixed]
    nodes = rng.choice(free, 10, replace=False)
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in nodes]
    data = su.ModalData.from_model(mk(Et, rt), modes=range(8), dofs=dofs)
    model = mk(E0, r0)
    res = su.update(model, data, parameters=["E", "rho"], mass=True)
    assert res.status == "converged"
    assert "other_run_factorizations" in res.cost and "greedy ended 'worse_than_start'" in res.method_reason
    assert res.changes["E"][bad[0]] == pytest.approx(Et[bad[0]] / E0[bad[0]] - 1, abs=1e-6)
    assert res.changes["rho"][bad[1]] == pytest.approx(rt[bad[1]] / r0[bad[1]] - 1, abs=1e-6)
    assert np.count_nonzero(np.abs(res.changes["E"]) > 1e-6) == 1
    assert np.count_nonzero(np.abs(res.changes["rho"]) > 1e-6) == 1
