"""The paper's examples (Sec. V), imported and checked (scikit-fem's test_examples style)."""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def va():
    return load("paper_va")


@pytest.fixture(scope="module")
def va_runs(va):
    return {"greedy": va.run("greedy"), "zoom": va.run("sbebe", zoom=True, max_iter=100),
            "nozoom": va.run("sbebe", zoom=False, max_iter=100)}


def test_va_finds_members_24_46(va, va_runs):
    res = va_runs["greedy"]
    ea = res.effective_changes["EA"]
    top = np.argsort(-np.abs(ea))[:2]
    assert set(top.tolist()) == {23, 45}
    assert ea[23] < 0 < ea[45]
    assert abs(ea[23] + 1 / 3) < 0.05 / 3 and abs(ea[45] - 1) < 0.05
    s = res.summary()
    assert s["max_frequency_error_after"] <= s["max_frequency_error_before"] / 10


def test_va_zooming_parameter_counts_and_timing(va_runs):
    zoom, nozoom, greedy = va_runs["zoom"], va_runs["nozoom"], va_runs["greedy"]
    # our zooming (greedy selection): at most 10 parameters per iteration (paper: 102 -> 10)
    assert max(len(h["corrected"]) for h in greedy.history[1:]) <= 10
    # the paper's Appendix B zooming (shrink 0.5): a small fraction of the 102 parameters
    per_it = [len(h["corrected"]) for h in zoom.history[1:]]
    assert np.mean(per_it) < 0.2 * 102
    assert all(len(h["corrected"]) == 102 for h in nozoom.history[1:])
    # the correction system solved per iteration (the cost driver of paper Eq. 33/34) is smaller
    # with zooming; its time is measured side by side in benchmarks/bench_zoom.py (Table 2),
    # not asserted here (44 DOF: per-call overhead, not FLOPs, decides milliseconds)
    assert max(len(h["corrected"]) for h in zoom.history[1:]) < 102


def test_va_orthogonality_of_expanded_shapes(va_runs):
    O = va_runs["greedy"].orthogonality()
    assert np.max(np.abs(O - np.eye(O.shape[0]))) < 1e-6


def test_va_sensor_draw_study(va):
    ok = va.sensor_study(seeds=range(10))
    assert sum(ok) >= 8, ok                     # measured: 10/10


@pytest.mark.slow
def test_va_sensor_draw_study_with_noise(va):
    """1 % shape and 0.1 % frequency noise, modal-greedy: both members located with the right signs
    and the estimates within 3 std of the truth (measured: 10/10; |z| <= 2.4)."""
    ok = va.sensor_study(seeds=range(10), noise=0.01)
    assert sum(ok) >= 9, ok


def test_vb_global_E_error():
    vb = load("paper_vb")
    res = vb.run()
    dE = res.changes["E"]
    assert np.max(np.abs(dE - vb.TRUE_E)) < 0.003
    assert abs(dE.mean() - vb.TRUE_E) < 0.001
    assert np.max(np.abs(res.changes["A"])) < 0.001
    # near the root the correction is at least as good as anywhere
    err = np.abs(dE - vb.TRUE_E)
    assert err[:6].max() <= err.max() + 1e-15


@pytest.mark.parametrize("case", ["minus1", "minus70"])
def test_vc_local_area_error(case):
    vc = load("paper_vc")
    A7 = vc.CASES[case]
    res = vc.run(A7)
    rA = vc.mass_per_length_change(res)
    assert int(np.argmax(np.abs(rA))) == 6
    true = 2.5 / A7 - 1.0
    if case == "minus70":
        assert abs(rA[6] - true) <= 0.05 * abs(true)
        assert res.iterations <= 15
    else:
        assert abs(rA[6] - true) <= 0.05 * abs(true)


@pytest.fixture(scope="module")
def vd():
    return load("paper_vd")


@pytest.mark.parametrize("moved", [False, True])
def test_vd_missing_members(vd, moved):
    res = vd.run(moved=moved)
    A = 1 + res.changes["A"]
    assert A[43] < 0.1 and A[44] < 0.1
    assert np.delete(A, [43, 44]).min() > 0.8
    # the reported gap comes from a pairing with enough modes: the updated truss has 4 zero modes
    # (3 rigid + the bay-9 mechanism); an exact recovery must read as one (was 65 % -> 63.7 %)
    s = res.summary()
    assert not s["unpaired_measured_after"], s["unpaired_measured_after"]
    assert s["max_frequency_error_after"] <= max(1e-6, 10 * float(np.max(A[[43, 44]]))), s["frequency_error_after"]
    assert np.mean(s["mac_after"]) >= np.mean(s["mac_before"]) - 1e-9
    if moved:
        bad = set(vd.damaged_nodes(res.initial_model))
        assert not any(n in bad for n, _ in res.data.dofs)


def test_vd_modes_1_4_variant_runs(vd):
    res = vd.run(flexible=(1, 2, 3, 4), moved=True)
    assert res.data.n_modes == 7 and len(res.history) > 1


def test_vd_no_zoom_mass_and_stiffness_does_not_collapse(vd):
    res = vd.run(method="sbebe", zoom=False, max_iter=30, weights="none")
    A = 1 + res.changes["A"]
    assert np.median(A) > 0.9
    assert np.mean(A < 0.1) < 0.2
    assert np.all(np.isfinite(res.frequencies_after[3:]))


def test_expansion_exact_on_error_free_model():
    vb = load("paper_vb")
    truth, _ = vb.models()
    data = su.ModalData.from_model(truth, modes=range(5), dofs=vb.sensors(truth))
    res = su.update(truth, data, parameters=["E"], max_iter=1)
    _, Vt = truth.modes(5)
    assert np.max(res.expansion_error(Vt)) < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_vd_random_draw_study(vd, noise):
    """The default call ``su.update(analytical, data, parameters=["A"], mass=True)`` on 10 random
    6-DOF draws: both missing members (A44, A45 < 0.1) and no other below 0.8."""
    ok = vd.study(noise=noise)
    print(f"V.D random draws noise={noise}: {sum(ok)}/10")
    assert sum(ok) >= 9  # measured: 10/10 noise-free and with 1 % noise (was 7/10, 6/10 before the probes)


@pytest.mark.slow
def test_va_default_call_random_draws(va):
    """V.A, the default call ``su.update(analytical, data, parameters=["A", "E"])`` (no method, no
    weights) on the paper's 10 random 7-node sensor draws: both members found (measured 10/10)."""
    truth, analytical = va.models()
    ok = [va.found(su.update(analytical, va.data_for(truth, s), parameters=["A", "E"])) for s in range(10)]
    print(f"V.A default call, random draws: {sum(ok)}/10")
    assert sum(ok) >= 9


@pytest.mark.slow
def test_vc_default_call_random_draws():
    """V.C, A7 -70 %, the default call (parameters A, E, rho, Iy; mass=True) on 10 random draws of
    12 transverse DOF: rho*A of element 7 is the largest change and within 5 % of the truth."""
    vc = load("paper_vc")
    truth, analytical = vc.models(vc.CASES["minus70"])
    cands = [(i, c) for i in range(1, 21) for c in ("uy", "uz")]
    ok = []
    for seed in range(10):
        pick = np.random.default_rng(seed).choice(len(cands), 12, replace=False)
        data = su.ModalData.from_model(truth, modes=range(5), dofs=[cands[k] for k in sorted(pick)])
        res = su.update(analytical, data, parameters=["A", "E", "rho", "Iy"], mass=True)
        rA = vc.mass_per_length_change(res)
        true = 2.5 / 0.75 - 1.0
        ok.append(int(np.argmax(np.abs(rA))) == 6 and abs(rA[6] - true) <= 0.05 * true)
    print(f"V.C default call, random draws: {sum(ok)}/10 (method {res.method})")
    assert sum(ok) >= 9


@pytest.mark.slow
@pytest.mark.parametrize("noise", [0.01, 0.03, 0.05])
def test_va_default_call_noise_study(va, noise):
    """V.A with shape noise (and 0.1 % frequency noise, both with their std in the data), the default
    call: success rate printed; ``converged`` is never True when the fit got worse."""
    truth, analytical = va.models()
    ok = []
    for seed in range(10):
        data = va.data_for(truth, seed, noise, 0.001)
        res = su.update(analytical, data, parameters=["A", "E"])
        s = res.summary()
        if res.converged:
            assert s["max_frequency_error_after"] <= 1.1 * s["max_frequency_error_before"] + 1e-4
            assert len(s["unpaired_measured_after"]) <= len(s["unpaired_measured_before"])
        ok.append(bool(va.located(res)))
    print(f"V.A default call, {noise:.0%} shape noise: members 24 and 46 located in {sum(ok)}/10 "
          f"(method {res.method})")
    if noise == 0.01:
        assert sum(ok) >= 9
