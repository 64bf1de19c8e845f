"""Real measured data from SMU (shared/data/smu): the steel pedestrian bridge and the four-story frame.

Numbers asserted are the ones the examples actually reach (examples/real_bridge.py,
examples/real_shear_frames.py). Tests skip when the data folder is absent.
"""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su

ROOT = Path(__file__).resolve().parent.parent
SMU = next((d / "shared" / "data" / "smu" for d in ROOT.parents if (d / "shared" / "data" / "smu").is_dir()),
           ROOT.parent / "shared" / "data" / "smu")          # next to the checkout or a parent (worktrees)


def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _need(*files):
    for f in files:
        if not (SMU / f).is_file():
            pytest.skip(f"measured data not available: {SMU / f} is absent (see shared/data/README.md)")


# ------------------------------------------------------------------ four-story shear frame
@pytest.fixture(scope="module")
def frame_runs():
    _need("FourStoryStructure.mat")
    rsf = _example("real_shear_frames")
    runs = {w: rsf.run(w)[1] for w in ("none", "relative")}
    runs["modal"] = rsf.run(None, method="modal")[1]
    return runs


def test_frame_modal_fits_modes_1_2_and_predicts_3_4_better(frame_runs):
    """method="modal" on modes 1-2: trained frequencies to 0.14 %; predicted modes 3 and 4 both
    closer to the measurement than the nominal model in frequency (1.47 -> -0.55 %, -3.21 -> -2.08 %)
    and in MAC (0.736/0.703 -> 0.987/0.956)."""
    s = frame_runs["modal"]
    e0 = np.abs(s["frequency_error_before"])
    e1 = np.abs(s["frequency_error_after"])
    assert e1[0] < 0.002 and e1[1] < 0.002
    assert e1[2] < e0[2] and e1[3] < e0[3]
    assert s["mac_after"][2] > s["mac_before"][2] and s["mac_after"][3] > s["mac_before"][3]
    assert s["predicted_modes_3_4_mean_mac_after"] > 0.97


def test_eighteen_story_fit():
    """18-story frame, six story-group factors: the three measured frequencies are fitted to 0.2 %
    (nominal: +5.1, -7.5, -16.1 %), MAC of each mode >= 0.95, all factors inside [-0.5, 1]."""
    _need("ExpModalInfo_18DOF.mat")
    rsf = _example("real_shear_frames")
    res, s = rsf.run_eighteen()
    assert np.max(np.abs(s["frequency_error_before"])) > 0.15
    assert np.max(np.abs(s["frequency_error_after"])) < 0.002
    assert min(s["mac_after"]) >= 0.95
    assert all(-0.5 - 1e-12 <= v <= 1.0 + 1e-12 for v in s["changes"].values())


def test_frame_nominal(frame_runs):
    s = frame_runs["none"]
    np.testing.assert_allclose(s["frequencies_before_hz"], [0.98899, 2.84767, 4.36288, 5.35187], atol=1e-4)
    np.testing.assert_allclose(s["mac_before"], [0.9979, 0.9523, 0.7360, 0.7031], atol=1e-3)


def test_frame_weights_none_fits_modes_1_2_and_improves_3_4(frame_runs):
    s = frame_runs["none"]
    e = np.abs(s["frequency_error_after"])
    assert e[0] < 0.002 and e[1] < 0.004                     # trained modes: 0.07 %, -0.29 %
    np.testing.assert_allclose(s["frequency_error_after"][2:], [-0.0170, -0.0308], atol=1e-3)
    # predicted modes: the largest frequency error barely improves (3.21 % -> 3.08 %; mode 3 gets
    # worse, 1.47 % -> -1.70 %), the shapes improve a lot (MAC 0.736/0.703 -> 0.990/0.964)
    assert s["predicted_modes_3_4_max_abs_error_after"] < s["predicted_modes_3_4_max_abs_error_before"]
    assert s["predicted_modes_3_4_mean_mac_after"] > 0.97 > 0.72 > s["predicted_modes_3_4_mean_mac_before"]
    np.testing.assert_allclose([s["changes"][k] for k in ("k1", "k2", "k3", "k4")],
                               [-0.281, -0.196, -0.061, 0.280], atol=2e-3)


def test_frame_weights_relative_is_worse_in_frequency(frame_runs):
    """The default 'relative' weighting does not fit the trained frequencies (-4.8 %, -6.6 %) and
    predicts modes 3-4 worse in frequency than the nominal model (5.9-6.0 % vs 1.5-3.2 %), though
    with better MAC. Recorded as reached, not as desired."""
    s = frame_runs["relative"]
    np.testing.assert_allclose(s["frequency_error_after"], [-0.0477, -0.0662, -0.0587, -0.0595], atol=1e-3)
    assert s["predicted_modes_3_4_max_abs_error_after"] > s["predicted_modes_3_4_max_abs_error_before"]
    assert s["predicted_modes_3_4_mean_mac_after"] > 0.98


# ------------------------------------------------------------------ steel pedestrian bridge
@pytest.fixture(scope="module")
def bridge():
    _need("SteelPedestrianBridgeExp.mat", "ExpModeInfo_FEM.mat")
    rb = _example("real_bridge")
    return rb, rb.load()


def test_bridge_data_and_nominal_pairing(bridge):
    """The nominal model's first two modes are swapped relative to the measured ones (MAC pairing)."""
    rb, (model, data) = bridge
    assert model.ndofs == 946 and data.n_measured == 58 and data.n_modes == 5
    np.testing.assert_allclose(data.frequencies_hz, [4.063, 4.550, 6.823, 8.653, 11.498], atol=1e-3)
    f, V = model.modes(8)
    rows = data.resolve(model)
    p = su.pair_modes(f, V[rows], data.frequencies_hz, data.shapes, mac_min=0.3)
    pairs = dict(p.pairs)
    assert pairs[0] == 1 and pairs[1] == 0 and pairs[2] == 2 and pairs[3] == 3 and pairs[4] == 4


@pytest.fixture(scope="module")
def bridge_run(bridge):
    rb, _ = bridge
    res, seconds, bnd = rb.run("relative", method="sbebe")
    return rb.digest(res, seconds, bnd, "relative")


@pytest.fixture(scope="module")
def bridge_modal(bridge):
    rb, _ = bridge
    res, seconds, bnd = rb.run(method="modal")
    return rb.digest(res, seconds, bnd, "modal"), res


def test_bridge_issue_target_modal(bridge_modal):
    """method="modal" (frequencies + shapes, shape_weight 0.05): every paired frequency error < 1 %,
    mean MAC >= 0.92, all 17 parameters inside SMU's bounds, modes 1-2 swap handled by MAC pairing."""
    s, res = bridge_modal
    assert s["pairs_before"] == [[0, 1], [1, 0], [2, 2], [3, 3], [4, 4]]
    e = np.asarray(s["frequency_error_after"], dtype=float)
    assert np.all(np.isfinite(e)) and np.all(np.abs(e) < 0.01), e
    assert s["mean_mac_after"] >= 0.92
    assert s["inside_bounds"]
    sd = res.parameter_std
    assert set(sd) == set(res.parameters) and all(np.all(np.isfinite(v)) and np.all(v >= 0) for v in sd.values())


def test_bridge_default_call_frequencies_first(bridge):
    """The default call with SMU's bounds (auto -> "modal", frequencies first): measured max paired
    frequency error 0.262 % (nominal 20.0 %; the least-squares limit of a frequencies-only fit in
    these bounds), mean MAC 0.931 (nominal 0.956), every factor inside its bounds. Issue #8's
    0.25 % / 0.935 is not reached (see weights.default_modal_weighting for the measured front)."""
    rb, _ = bridge
    res, seconds, bnd = rb.run(method="auto")
    s = rb.digest(res, seconds, bnd, "default")
    assert res.method == "modal"
    assert s["pairs_before"] == [[0, 1], [1, 0], [2, 2], [3, 3], [4, 4]]
    e = np.asarray(s["frequency_error_after"], dtype=float)
    assert np.all(np.isfinite(e)) and np.max(np.abs(e)) < 0.003, e
    assert s["mean_mac_after"] >= 0.93
    assert s["inside_bounds"]


@pytest.mark.slow
def test_bridge_update_reached(bridge_run):
    """What sbebe (no zoom, 17 parts, SMU bounds) reaches (~100 s): it collapses. Frame, truss and
    all concrete parts go to their lower bounds and K_z1, K_y2, K_z2 to -1 (support springs
    removed): the model gets mechanisms, measured modes pair with 0 Hz modes."""
    s = bridge_run
    assert s["pairs_before"] == [[0, 1], [1, 0], [2, 2], [3, 3], [4, 4]]
    assert s["inside_bounds"]
    ch = s["changes"]
    assert ch["K_Frame"] == pytest.approx(-0.1) and ch["K_Truss"] == pytest.approx(-0.1)
    assert all(ch[f"K_Conc{i}"] == pytest.approx(-0.2) for i in range(1, 12))
    assert all(ch[k] == pytest.approx(-1.0) for k in ("K_z1", "K_y2", "K_z2"))
    assert s["mean_mac_after"] < 0.5
    assert not s["target_met"]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="SB-EBE's modal-force objective collapses the supports on these data; "
                                       "method='modal' reaches the target (test above)")
def test_bridge_issue_target_sbebe(bridge_run):
    s = bridge_run
    e = np.asarray(s["frequency_error_after"], dtype=float)
    assert np.all(np.isfinite(e)) and np.all(np.abs(e) < 0.01)
    assert s["mean_mac_after"] >= 0.92 and s["inside_bounds"]
