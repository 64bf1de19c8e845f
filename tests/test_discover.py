"""su.discover: find, name and add a missing effect hidden from the workflow.

Every case builds a *truth* model (analytical + one effect), traces its modes at sensors chosen on
the **analytical** model by effective independence (cantilever: 8 transverse DOF, 5 lowest modes;
truss: 8 translational DOF, 6 lowest flexible modes), and gives ``discover`` only the analytical
model and the ModalData. The truth is used only in the assertions.
"""
import json

import numpy as np
import pytest

import skfem_update as su
from skfem_update import EFFECT_KINDS as KINDS
from skfem_update.model.skeletal import mass_group, spring_group

NOISE = dict(noise=0.01, frequency_noise=0.002)
UNITS = ("lbf", "in")          # the paper's units, passed explicitly (discover names none by default)


@pytest.fixture(scope="module")
def cant():
    return su.paper_cantilever2d()


@pytest.fixture(scope="module")
def truss():
    return su.paper_truss()


def cant_data(analytical, truth, **noise):
    sensors = su.place_sensors(analytical, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])
    return su.ModalData.from_model(truth, modes=range(5), dofs=sensors, **noise)


def truss_data(analytical, truth, **noise):
    sensors = su.place_sensors(analytical, 8, modes=range(3, 9))
    return su.ModalData.from_model(truth, modes=range(3, 9), dofs=sensors, **noise)


def root_spring_truth(model, k):
    j = model.full_dof(0, "rz")
    return model.with_released([(0, "rz")]).with_group(spring_group("root", [j], k=k, param="k_root"))


def gap(rep):
    s = rep.summary()
    return s["max_frequency_error_before"], s["max_frequency_error_after"], s


def check_gap_shrinks(rep, factor):
    before, after, s = gap(rep)
    assert after <= before / factor, (before, after)
    assert min(s["mac_after"]) >= min(s["mac_before"])
    assert rep.chi2_after < rep.chi2_before / factor


K_ROOT = 5.0e4      # lbf in/rad: first frequency -1.9 % against the clamp


@pytest.fixture(scope="module")
def spring_rep(cant):
    truth = root_spring_truth(cant, K_ROOT)
    f_t, _ = truth.modes(1)
    f_a, _ = cant.modes(1)
    assert -0.03 < f_t[0] / f_a[0] - 1 < -0.01          # "a few %" as intended
    return su.discover(cant, cant_data(cant, truth), units=UNITS)


def test_root_spring_named_and_added(spring_rep, cant):
    e = spring_rep.effect
    assert e.kind == "support_spring" and e.location == (0, "rz")
    assert abs(e.magnitude / K_ROOT - 1) < 1e-3
    assert "rotational spring at support node 0" in e.description and "lbf in/rad" in e.description
    assert e.score > 0.999 and e.runner_up and e.runner_up[0]["kind"] != "support_spring"
    # the effect is in the updated model as a new parameter, on the released DOF
    m = spring_rep.updated_model
    assert m.ndofs == cant.ndofs + 1 and abs(m.parameters[e.parameter][0] / K_ROOT - 1) < 1e-3
    check_gap_shrinks(spring_rep, 1e3)


def test_root_spring_with_noise(cant):
    data = cant_data(cant, root_spring_truth(cant, K_ROOT), seed=1, **NOISE)
    rep = su.discover(cant, data)
    e = rep.effect
    assert e.kind == "support_spring" and e.location == (0, "rz")
    assert abs(e.magnitude / K_ROOT - 1) < 0.1           # measured: within 4 % over 4 seeds
    check_gap_shrinks(rep, 3)
    assert rep.chi2_after <= rep.chi2_critical          # what is left is consistent with the noise


def test_same_input_same_output_skeletal(cant):
    """Two runs on the same noisy data give the same report (words, candidates, strengths, status)."""
    data = cant_data(cant, root_spring_truth(cant, K_ROOT), seed=4, **NOISE)
    a, b = su.discover(cant, data), su.discover(cant, data)
    assert a.message == b.message and a.status == b.status and a.verdict == b.verdict
    assert [(c["kind"], c["location"], c["chi2"]) for c in a.candidates] == \
        [(c["kind"], c["location"], c["chi2"]) for c in b.candidates]
    assert [e.magnitude for e in a.effects] == [e.magnitude for e in b.effects]


def test_added_mass(cant):
    m = 0.005                                             # 7.7 % of the beam's mass
    truth = cant.with_group(mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], m,
                                       param="m_pm"))
    rep = su.discover(cant, cant_data(cant, truth))
    e = rep.effect
    assert e.kind == "added_mass" and e.location == (14,)
    assert abs(e.magnitude / m - 1) < 1e-3 and "lumped mass at node 14" in e.description
    check_gap_shrinks(rep, 1e3)


def test_stiffness_loss_in_one_element(cant):
    E = cant.parameters["E"].copy()
    E[6] *= 0.7
    rep = su.discover(cant, cant_data(cant, cant.with_parameters(E=E)))
    e = rep.effect
    assert e.kind == "stiffness_change" and e.location == (6,)
    assert abs(e.magnitude - (-0.3)) < 1e-3 and "E -30.0 %" in e.description
    assert rep.update_result.changes["E"][6] == pytest.approx(-0.3, abs=1e-3)
    assert np.all(np.delete(rep.update_result.changes["E"], 6) == 0)
    check_gap_shrinks(rep, 1e3)


def test_missing_truss_member(truss):
    A = truss.parameters["A"].copy()
    A[23] = 0.0                                           # paper member 24
    rep = su.discover(truss, truss_data(truss, truss.with_parameters(A=A)))
    e = rep.effect
    assert e.kind == "missing_member" and e.location == (23,)
    assert e.magnitude == pytest.approx(-1.0, abs=1e-6)
    # the zero-parameter hypothesis wins over "stiffness change" at the same element by the penalty
    top = [(c["kind"], c["location"]) for c in rep.candidates[:2]]
    assert top[0] == ("missing_member", (23,))
    check_gap_shrinks(rep, 1e3)


def test_missing_truss_member_with_noise(truss):
    A = truss.parameters["A"].copy()
    A[23] = 0.0
    rep = su.discover(truss, truss_data(truss, truss.with_parameters(A=A), seed=3, **NOISE))
    assert (rep.effect.kind, rep.effect.location) == ("missing_member", (23,))
    check_gap_shrinks(rep, 5)


def test_no_effect_with_noise(cant):
    data = cant_data(cant, cant, noise=0.01, frequency_noise=0.005, seed=3)
    rep = su.discover(cant, data)
    assert rep.effect is None and rep.candidates == ()
    assert rep.updated_model is cant
    s = rep.summary()
    assert s["effect"] == "no missing effect" and "no missing effect" in rep.message
    assert rep.chi2_before <= rep.chi2_critical


def test_report_of_discovery(spring_rep, tmp_path):
    out = su.report(spring_rep, tmp_path / "d")
    s = json.loads((out / "summary.json").read_text())
    assert s["effect"].startswith("rotational spring at support node 0")
    assert s["effect_details"]["kind"] == "support_spring"
    assert s["candidates"][0]["kind"] == "support_spring"
    for k in ("frequency_error_before", "frequency_error_after", "mac_before", "mac_after"):
        assert k in s
    # the "before" of the report is the original analytical model (the whole gap)
    assert s["max_frequency_error_before"] > 0.01 and s["max_frequency_error_after"] < 1e-8
    page = (out / "index.html").read_text()
    assert "Discovered effect" in page and "frequency_errors.png" in s["files"]


def test_report_of_no_effect(cant, tmp_path):
    rep = su.discover(cant, cant_data(cant, cant, noise=0.01, frequency_noise=0.005, seed=4))
    assert rep.effect is None
    s = json.loads((su.report(rep, tmp_path / "n") / "summary.json").read_text())
    assert s["effect"] == "no missing effect" and "frequency_errors.png" in s["files"]


def test_bad_input(cant):
    data = cant_data(cant, cant)
    with pytest.raises(ValueError, match="unknown effect kinds"):
        su.discover(cant, data, kinds=["gremlin"])
    with pytest.raises(ValueError, match="ParametricModel"):
        su.discover(None, data)
    with pytest.raises(ValueError, match="ModalData"):
        su.discover(cant, None)
    with pytest.raises(ValueError, match="flexible"):
        su.discover(su.paper_truss(), su.ModalData.from_model(su.paper_truss(), modes=[0, 1], dofs=[(0, "ux"),
                                                                                                  (5, "uy")]))
    assert set(KINDS) >= {"support_spring", "added_mass", "missing_member", "stiffness_change", "mass_change",
                          "ground_spring"}


def test_restricted_library_names_best_available(cant):
    """Without support springs in the library, the root spring is explained by the root element."""
    rep = su.discover(cant, cant_data(cant, root_spring_truth(cant, K_ROOT)),
                      kinds=["stiffness_change", "added_mass"])
    assert rep.effect is None or rep.effect.kind != "support_spring"
    assert all(c["kind"] in ("stiffness_change", "added_mass") for c in rep.candidates)


@pytest.mark.slow
def test_truss_stiffness_loss_noisy(truss):
    E = truss.parameters["E"].copy()
    E[30] *= 0.6
    rep = su.discover(truss, truss_data(truss, truss.with_parameters(E=E), seed=3, **NOISE))
    assert (rep.effect.kind, rep.effect.location) == ("stiffness_change", (30,))
    assert abs(rep.effect.magnitude + 0.4) < 0.03
    check_gap_shrinks(rep, 5)


@pytest.mark.slow
def test_no_false_alarms_over_seeds(cant, truss):
    """Data from the analytical models with noise: no effect is invented (10 seeds each)."""
    for seed in range(10):
        assert su.discover(cant, cant_data(cant, cant, seed=seed, **NOISE)).effect is None
        assert su.discover(truss, truss_data(truss, truss, seed=seed, **NOISE)).effect is None


def test_weak_truss_stiffness_loss_named_right(truss):
    """Element 13 (row 12) at -40 % moves the frequencies by <= 0.55 %: it lies outside the first
    ring of candidate nodes; the confirming ring screens it, and the held-out modes check of the
    near-ties (leave one flexible mode out, refit, predict it) is reported per mode."""
    E = truss.parameters["E"].copy()
    E[12] *= 0.6
    rep = su.discover(truss, truss_data(truss, truss.with_parameters(E=E)))
    e = rep.effect
    assert (e.kind, e.location) == ("stiffness_change", (12,)) and abs(e.magnitude + 0.4) < 1e-3
    top = rep.candidates[0]
    assert len(top["heldout_chi2_per_mode"]) == len(top["heldout_frequency_error"]) == 6
    assert top["heldout"] < 1e-3
    # noise-free data carry no standard deviations: candidates are compared with the noise variance
    # estimated from the residual, on which the exact fit (chi2 at round-off) has no near-tie; the
    # ones tested, if any, predict the left-out modes worse
    tested = [c for c in rep.candidates if c["heldout"] is not None]
    assert tested[0] is top and all(c["heldout"] > 1.0 for c in tested[1:])
    assert rep.candidates[1]["bic"] > top["bic"] + 5 and rep.status == "converged"
    s = rep.summary()
    assert s["candidates"][0]["heldout"] == pytest.approx(top["heldout"]) and "held-out modes" in s["discovery_message"]
    json.dumps(s)
    check_gap_shrinks(rep, 1e3)


def test_sensor_on_fixed_dof_is_support_motion(cant):
    """The truth's root moves vertically on a spring; a sensor sits on that DOF, which the model fixes."""
    kv = 2.0e3
    truth = cant.with_released([(0, "uy")]).with_group(spring_group("v", [cant.full_dof(0, "uy")], k=kv, param="kv"))
    sensors = su.place_sensors(cant, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])
    data = su.ModalData.from_model(truth, modes=range(5), dofs=[(0, "uy")] + list(sensors))
    rep = su.discover(cant, data)
    e = rep.effect
    assert (e.kind, e.location) == ("support_spring", (0, "uy")) and abs(e.magnitude / kv - 1) < 1e-3
    assert "translational spring at support node 0" in e.description
    (f,) = rep.fixed_dof_sensors
    assert f["dof"] == [0, "uy"] and f["moving"] and f["max_relative_motion"] > 0.05
    assert "(0, 'uy')" in rep.message and "support motion" in rep.message
    assert rep.summary()["fixed_dof_sensors"][0]["moving"]
    check_gap_shrinks(rep, 1e3)
    # a stiff support: the sensor's motion is within the assumed noise (reported, not "moving"); the
    # data carry no std and are noise-free, so the spring that fits them to the floor is still named
    stiff = cant.with_released([(0, "uy")]).with_group(spring_group("v", [cant.full_dof(0, "uy")], k=1e4, param="kv"))
    rep = su.discover(cant, su.ModalData.from_model(stiff, modes=range(5), dofs=[(0, "uy")] + list(sensors)))
    assert not rep.fixed_dof_sensors[0]["moving"] and "(0, 'uy')" in rep.message
    assert rep.chi2_before <= rep.chi2_critical and rep.status == "converged"
    assert (rep.effect.kind, rep.effect.location) == ("support_spring", (0, "uy"))
    assert abs(rep.effect.magnitude / 1e4 - 1) < 1e-3


@pytest.mark.slow
def test_two_effects_root_spring_and_added_mass(cant):
    """Root rotational spring and a lumped mass at once: the mass is named first (fitted alone it
    absorbs part of the spring: m = 7.3e-3), the spring is found on the updated model after the
    strengths are refitted together, and both end at the truth."""
    m = 0.005
    truth = root_spring_truth(cant, K_ROOT).with_group(
        mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], m, param="m_pm"))
    rep = su.discover(cant, cant_data(cant, truth))
    got = {(e.kind, e.location): e.magnitude for e in rep.effects}
    assert set(got) == {("added_mass", (14,)), ("support_spring", (0, "rz"))}
    assert abs(got[("added_mass", (14,))] / m - 1) < 1e-3
    assert abs(got[("support_spring", (0, "rz"))] / K_ROOT - 1) < 1e-3
    assert rep.effect == rep.effects[0]
    assert len(rep.summary()["effects"]) == 2 and " + " in rep.message
    m2 = rep.updated_model
    assert abs(m2.parameters["m_discovered"][0] / m - 1) < 1e-3
    assert abs(m2.parameters["k_discovered_2"][0] / K_ROOT - 1) < 1e-3
    check_gap_shrinks(rep, 1e3)
    # one effect only when asked
    assert len(su.discover(cant, cant_data(cant, truth), max_effects=1).effects) == 1


# ------------------------------------------------------------------ issue #10 / #11 / #12 items
def test_integer_dofs_give_the_same_answer_as_labels(cant, truss):
    """Integer sensor DOF (free-DOF indices of the analytical model) are resolved to labels once:
    releasing a support renumbers the free DOF, the integers would read other sensors."""
    truth = root_spring_truth(cant, K_ROOT)
    labels = cant_data(cant, truth)
    ints = su.ModalData(frequencies_hz=labels.frequencies_hz, shapes=labels.shapes,
                        dofs=[cant.dof(*d) for d in labels.dofs])
    A = truss.parameters["A"].copy()
    A[23] = 0.0
    tl = truss_data(truss, truss.with_parameters(A=A))
    ti = su.ModalData(frequencies_hz=tl.frequencies_hz, shapes=tl.shapes, dofs=[truss.dof(*d) for d in tl.dofs])
    for model, a, b in ((cant, labels, ints), (truss, tl, ti)):
        ra, rb = su.discover(model, a), su.discover(model, b)
        assert (ra.effect.kind, ra.effect.location) == (rb.effect.kind, rb.effect.location)
        assert ra.effect.magnitude == pytest.approx(rb.effect.magnitude, rel=1e-9)
        assert ra.chi2_after == pytest.approx(rb.chi2_after, abs=1e-9)
    assert ra.effect.kind == "missing_member"


def test_screening_jacobian_matches_finite_differences(cant):
    """The one-linearization screening: each candidate's residual derivative (eigenvalue and
    sensor-shape derivatives, sensors on fixed DOF included) equals a finite difference."""
    from skfem_update.discovery.library import library
    from skfem_update.objective import WhitenedModalMisfit as Misfit
    from skfem_update.discovery.screening import jacobians
    E = cant.parameters["E"].copy()
    E[6] *= 0.7
    truth = cant.with_parameters(E=E).with_released([(0, "uy")]).with_group(
        spring_group("v", [cant.full_dof(0, "uy")], k=2e3, param="kv"))
    sensors = su.place_sensors(cant, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])
    data = su.ModalData.from_model(truth, modes=range(5), dofs=[(0, "uy")] + list(sensors))
    m = Misfit(data, 1e-3, 1e-2)
    cands = {c.key: c for c in library(cant, KINDS)}
    keys = [("stiffness_change", (6,)), ("added_mass", (10,)), ("ground_spring", (5, "uy")),
            ("support_spring", (0, "uy")), ("support_spring", (0, "rz")), ("mass_change", (3,)),
            ("global_stiffness_change", ()), ("joint_flexibility", (5, 4))]
    ev = m.evaluate(cant)
    J = jacobians(cant, m, ev, [cands[k] for k in keys])
    for i, k in enumerate(keys):
        c = cands[k]
        if c.compliance:
            # (a joint spring couples two DOF: at 1e6 x its reference the built model's eigen-solution
            # is round-off limited, so its finite difference is taken at 1e4 x)
            t = (1e-4 if k[0] == "joint_flexibility" else 1e-6) / c.log_ref
            v = 1.0 / t
        else:
            t = 1e-6 * (c.log_ref or 1.0)
            v = t
        fd = (m.evaluate(c.build(v))["res"] - ev["res"]) / t
        assert np.linalg.norm(fd - J[:, i]) < 2e-3 * np.linalg.norm(fd), k


def test_narrow_minimum_of_a_roller_spring_is_found():
    """A soft roller of a continuous beam: chi2 is zero at the truth and steep on either side (a
    fraction of a decade in k); the Gauss-Newton fit from the linear prediction finds it, and no
    zero-strength candidate is named."""
    x = np.linspace(0.0, 300.0, 31)
    beam = su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(30), np.arange(1, 31)], E=3.0e7, A=4.0, I=2.0, rho=7.3e-4,
                      fixed=[(0, "ux"), (0, "uy"), (10, "uy"), (20, "uy"), (30, "uy")])
    k = 5.0e3
    truth = beam.with_released([(10, "uy")]).with_group(spring_group("r", [beam.full_dof(10, "uy")], k=k,
                                                                     param="kr"))
    sensors = su.place_sensors(beam, 8, modes=range(5), candidates=[(i, "uy") for i in range(31) if i % 10])
    rep = su.discover(beam, su.ModalData.from_model(truth, modes=range(5), dofs=sensors))
    e = rep.effect
    assert (e.kind, e.location) == ("support_spring", (10, "uy")) and abs(e.magnitude / k - 1) < 1e-3
    assert rep.explained > 0.999 and not any(c["null"] for c in rep.candidates[:1])
    assert "+0.0 %" not in rep.message


def test_units_default_and_kinds_reachable(cant):
    """No unit names unless given (or stated by the model); the effect kinds are reachable."""
    rep = su.discover(cant, cant_data(cant, root_spring_truth(cant, K_ROOT)))
    assert "lbf" not in rep.effect.description and rep.effect.units == ""
    assert "k = 5e+04" in rep.effect.description
    assert su.EFFECT_KINDS == KINDS and not hasattr(su, "KINDS")
    assert {"regional_stiffness_change", "regional_mass_change", "elastic_support", "global_stiffness_change",
            "global_mass_change"} <= set(KINDS)
    s = rep.summary()
    assert s["explained"] == pytest.approx(rep.explained) and rep.explained > 0.999


def test_from_matrices_model():
    """A from_matrices model (a spring chain, one stiffness part per spring): the part is named."""
    import scipy.sparse as sp
    n = 10
    parts = []
    for k in range(n):
        K = sp.lil_matrix((n, n))
        if k == 0:
            K[0, 0] = 1.0
        else:
            K[k - 1, k - 1] += 1
            K[k, k] += 1
            K[k - 1, k] -= 1
            K[k, k - 1] -= 1
        parts.append(K.tocsr() * 1000.0)
    model = su.ParametricModel.from_matrices(parts, mass=sp.identity(n), names=[f"k{i}" for i in range(n)])
    data = su.ModalData.from_model(model.with_parameters(k3=0.6), modes=range(4), dofs=[1, 3, 5, 7, 9])
    rep = su.discover(model, data)
    e = rep.effect
    assert (e.kind, e.location) == ("stiffness_change", (3,)) and e.magnitude == pytest.approx(-0.4, abs=1e-6)
    assert "'k3'" in e.description and rep.chi2_after < rep.chi2_critical


@pytest.fixture(scope="module")
def plate_model():
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2.0, 21), np.linspace(0, 0.5, 6))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 7e10, "rho": 2700.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


@pytest.fixture(scope="module")
def plate_edge_rep(plate_model):
    from skfem_update.discovery.library import library
    cand = [c for c in library(plate_model, ["elastic_support"], with_directions=False)
            if c.key == ("elastic_support", ("x = 0", "ux+uy"))][0]
    truth = cand.build(2e11)
    sensors = su.place_sensors(plate_model, 10, modes=range(6))
    return su.discover(plate_model, su.ModalData.from_model(truth, modes=range(6), dofs=sensors))


def test_integer_dofs_on_a_released_plate_edge(plate_edge_rep, plate_model):
    """Issue 10 item 2 on a continuum: the named effect releases a whole clamped edge (the free DOF
    are renumbered); integer sensor DOF of the analytical model give the same answer as labels."""
    from skfem_update.discovery.library import library
    cand = [c for c in library(plate_model, ["elastic_support"], with_directions=False)
            if c.key == ("elastic_support", ("x = 0", "ux+uy"))][0]
    sensors = su.place_sensors(plate_model, 10, modes=range(6))
    lab = su.ModalData.from_model(cand.build(2e11), modes=range(6), dofs=sensors)
    ints = su.ModalData(frequencies_hz=lab.frequencies_hz, shapes=lab.shapes,
                        dofs=[plate_model.dof(*x) for x in lab.dofs])
    rb = su.discover(plate_model, ints)
    ra = plate_edge_rep
    assert all(isinstance(x, int) for x in ints.dofs) and ra.effect.kind == "elastic_support"
    assert (ra.effect.kind, ra.effect.location) == (rb.effect.kind, rb.effect.location)
    assert rb.effect.magnitude == pytest.approx(ra.effect.magnitude, rel=1e-9)
    assert rb.chi2_after == pytest.approx(ra.chi2_after, abs=1e-9)


def test_plate_elastic_edge_support(plate_edge_rep):
    """A plate whose clamped edge is really elastic (distributed spring in ux and uy): named as an
    elastic support along that boundary, k per unit length to 0.1 %."""
    rep = plate_edge_rep
    e = rep.effect
    assert e.kind == "elastic_support" and e.location == ("x = 0", "ux+uy") and abs(e.magnitude / 2e11 - 1) < 1e-3
    assert "elastic support along the boundary x = 0" in e.description
    check_gap_shrinks(rep, 1e3)


def test_restricted_continuum_library_says_not_explained(plate_model):
    """Issue 12 item 3: a restricted library that cannot explain a continuum's gap must not be
    summarized as "no missing effect"."""
    from skfem_update.discovery.library import library
    cand = [c for c in library(plate_model, ["elastic_support"], with_directions=False)
            if c.key == ("elastic_support", ("x = 0", "ux+uy"))][0]
    sensors = su.place_sensors(plate_model, 10, modes=range(6))
    data = su.ModalData.from_model(cand.build(2e9), modes=range(6), dofs=sensors)
    rep = su.discover(plate_model, data, kinds=["added_mass"])
    s = rep.summary()
    assert rep.chi2_after > rep.chi2_critical
    assert s["effect"] != "no missing effect" and "no missing effect" not in rep.message
    assert "not explained" in (s["effect"] + rep.message) and "residual" in rep.message


# ------------------------------------------------------------------ issue #10: joints, global, words
def continuous_beam():
    x = np.linspace(0.0, 300.0, 31)
    return su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(30), np.arange(1, 31)], E=3.0e7, A=4.0, I=2.0, rho=7.3e-4,
                      fixed=[(0, "ux"), (0, "uy"), (10, "uy"), (20, "uy"), (30, "uy")])


def test_semi_rigid_joint_named():
    """A semi-rigid joint in a continuous beam (element 15's end rotation at node 15 held by a
    rotational spring of 0.3 x the member's 4EI/L): named as a flexible joint, k to 0.1 %."""
    from skfem_update.model.skeletal import with_joint_release
    beam = continuous_beam()
    k = 0.3 * 4 * 3.0e7 * 2.0 / 10.0
    truth = with_joint_release(beam, 15, 14, k=k)
    sensors = su.place_sensors(beam, 8, modes=range(5), candidates=[(i, "uy") for i in range(31) if i % 10])
    rep = su.discover(beam, su.ModalData.from_model(truth, modes=range(5), dofs=sensors))
    e = rep.effect
    assert (e.kind, e.location) == ("joint_flexibility", (15, 14)) and abs(e.magnitude / k - 1) < 1e-3
    assert "flexible joint at node 15" in e.description and rep.explained > 0.999
    check_gap_shrinks(rep, 1e3)


def test_global_stiffness_change_named(cant):
    """All E -5 %: a global change (or its modal twin, all rho), named with the equivalence in words."""
    rep = su.discover(cant, cant_data(cant, cant.with_parameters(E=0.95 * cant.parameters["E"])))
    e = rep.effect
    assert e.kind in ("global_stiffness_change", "global_mass_change") and e.location == ()
    true = -0.05 if e.kind == "global_stiffness_change" else 1 / 0.95 - 1
    assert e.magnitude == pytest.approx(true, abs=1e-6)
    assert "cannot tell it from all" in e.description and rep.explained > 0.999


def test_words_when_one_effect_does_not_explain_the_data(cant):
    """Two hidden effects (root spring + point mass), one allowed: the verdict says that one effect of
    the library does not explain the data, where the residual still concentrates, the next-best
    candidates, and the share of the gap explained (rep.explained, in the summary)."""
    j = cant.full_dof(0, "rz")
    truth = root_spring_truth(cant, K_ROOT).with_group(
        mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], 0.005, param="m_pm"))
    rep = su.discover(cant, cant_data(cant, truth), max_effects=1)
    assert j >= 0 and rep.effect is not None and rep.chi2_after > rep.chi2_critical
    s = rep.summary()
    assert 0.5 < s["explained"] < 0.999 and s["explained"] == pytest.approx(rep.explained)
    v = rep.verdict
    assert f"explains {100 * rep.explained:.0f} % of the gap" in v
    # the words agree with the numbers: what is left is beyond the noise, one effect alone does not explain it
    assert "is beyond the noise" in v and "not explained by one effect of the library alone" in v
    assert "within the noise" not in v
    assert "the residual still concentrates at node" in v and "next-best candidates:" in v
    assert v in rep.message


def _orange(rgb):
    return float(((rgb[..., 0] > 200) & (rgb[..., 1] > 70) & (rgb[..., 1] < 150) & (rgb[..., 2] < 60)).mean())


def _blue(rgb):
    return float(((rgb[..., 2] > 150) & (rgb[..., 0] < 100) & (rgb[..., 2] - rgb[..., 0] > 80)).mean())


def test_report_effect_map_of_continuum_kinds(plate_edge_rep, plate_model, cant, tmp_path, png_check):
    """The report's effect map draws the continuum kinds: an elastic edge support (orange boundary and
    springs, end to end through su.report), a regional patch (blue cells with a black outline), a
    joint (orange spiral and member) and a global change (every element tinted)."""
    import types
    from skfem_update.reporting import viz
    from skfem_update.reporting.report import _effect_drawing
    out = su.report(plate_edge_rep, tmp_path / "edge")
    s = json.loads((out / "summary.json").read_text())
    assert s["files"][0] == "effect.png" and "effect" not in s["skipped"]
    assert _orange(png_check(out / "effect.png")) > 5e-4
    E = types.SimpleNamespace
    m = plate_model
    c = np.asarray(m.points)[np.asarray(m.cells)].mean(axis=1)
    els = np.flatnonzero((np.abs(c[:, 0] - 1.0) < 0.2) & (c[:, 1] < 0.2))
    d = _effect_drawing(E(kind="regional_stiffness_change", location=tuple(els), magnitude=-0.4), m)
    assert d["kind"] == "region" and d["elements"] == list(els) and "-40.0 %" in d["label"]
    rgb = png_check(viz.render_effect_map(m.points, m.cells, m.cell_type, tmp_path / "r.png", d))
    black = float((rgb.max(axis=2) < 40).mean())
    assert _blue(rgb) > 2e-3 and black > 2e-4 and _orange(rgb) == 0, (_blue(rgb), black)
    beam = continuous_beam()
    d = _effect_drawing(E(kind="joint_flexibility", location=(15, 14), magnitude=7.2e6), beam)
    assert d["kind"] == "joint" and d["node"] == 15 and d["element"] == 14
    assert _orange(png_check(viz.render_effect_map(beam.points, beam.cells, "line", tmp_path / "j.png", d))) > 5e-4
    d = _effect_drawing(E(kind="global_stiffness_change", location=(), magnitude=-0.05), cant)
    rgb = png_check(viz.render_effect_map(cant.points, cant.cells, "line", tmp_path / "g.png", d))
    assert d["kind"] == "global" and _blue(rgb) > 2e-3 and _orange(rgb) == 0
