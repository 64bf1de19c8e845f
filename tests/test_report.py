"""report(): figures, summary.json and index.html from a (fake) update result; matplotlib plots."""
import json
import types

import numpy as np
import pytest

import skfem_update as su
from skfem_update.reporting import plots
from skfem_update.reporting.report import report


def truss10_model():
    nodes = np.array([[10.0 * i, 0.0] for i in range(11)] + [[10.0 * i, 10.0] for i in range(11)])
    m = []
    for k in range(1, 11):
        m += [(k - 1, k), (10 + k, 11 + k), (k - 1, 10 + k), (k - 1, 11 + k), (10 + k, k)]
    m.append((10, 21))
    return su.truss2d(nodes, m, E=4.0e7, A=1.0, rho=0.1)


def fake_result(with_optional=True):
    """An object with the UpdateResult interface, built from the paper's V.A truss (no updater)."""
    model = truss10_model()
    ne = model.nelements
    dA = np.zeros(ne)
    dA[23], dA[45] = -0.33, 0.99
    r = 8
    f, V = model.modes(r)
    data = su.ModalData(frequencies_hz=f, shapes=V[:7], dofs=list(range(7)))
    rng = np.random.default_rng(0)
    before = np.r_[np.full(3, np.nan), rng.uniform(-0.07, 0.07, r - 3)]
    after = before / 50
    hist = [{"iteration": 0, "residual": 1.0, "corrected": [], "seconds": {"expansion": 0.01}}]
    for i in range(1, 6):
        hist.append({"iteration": i, "residual": 10.0 ** -i, "frequencies_hz": f, "frequency_error": after * (6 - i),
                         "corrected": ["A24", "E24", "A25"] if i % 2 else ["A46"],
                         "seconds": {"expansion": 0.01, "correction": 0.01}})
    res = types.SimpleNamespace(
        model=model, initial_model=model, parameters=["A", "E"], changes={"A": dA, "E": np.zeros(ne)},
        effective_changes={"EA": dA.copy()}, data=data, sensor_dofs=np.array([5, 8, 17, 20, 31, 34, 40]),
        history=hist, frequency_error_before=before, frequency_error_after=after,
        mac_before=np.clip(np.eye(r) * 0.95 + 0.02, 0, 1), mac_after=np.eye(r), converged=True, iterations=5,
        seconds=1.5)
    res.summary = lambda: {"iterations": 5, "converged": True, "frequency_error_after": list(after),
                           "seconds": 1.5}
    if with_optional:
        M = model.M()
        res.orthogonality = lambda: V.T @ (M @ V)
        E = model.element_energies(V, "K")
        res.strain_energy_share = lambda: np.where(E.sum(0) > 0, E / np.where(E.sum(0) > 0, E.sum(0), 1), 0)
    return res


def test_report_writes_everything(tmp_path, png_check):
    res = fake_result()
    truth = {"E": np.where(np.isin(np.arange(51), [23, 45]), [-1 / 3 if e == 23 else 1.0 for e in range(51)], 0)}
    out = report(res, tmp_path / "run", truth=truth, title="Sec. V.A")
    assert out == tmp_path / "run"
    s = json.loads((out / "summary.json").read_text())
    assert s["iterations"] == 5 and s["converged"] is True
    assert s["frequency_error_after"][0] is None                    # NaN -> null: valid JSON
    expected = {"map_A.png", "map_E.png", "map_effective_EA.png", "changes.png", "frequency_errors.png",
                "mac.png", "history.png", "parameter_sets.png", "orthogonality.png", "strain_energy.png"}
    assert expected <= set(s["files"]), s["skipped"]
    assert {"summary.json", "index.html"} <= set(s["files"])
    assert set(s["skipped"]) == {"expansion_errors"}
    for f in expected:
        png_check(out / f)
    png_check(out / "map_A.png", size=(1400, 800))
    page = (out / "index.html").read_text()
    for f in expected:
        assert f'src="{f}"' in page
    assert "Sec. V.A" in page and "<table>" in page and "24</b>: -33 %" in page


def test_report_skips_missing_optional_parts(tmp_path):
    res = fake_result(with_optional=False)
    del res.mac_before, res.effective_changes
    res.history = []
    out = report(res, tmp_path)
    s = json.loads((out / "summary.json").read_text())
    for k in ("orthogonality", "strain_energy", "mac", "history", "parameter_sets"):
        assert k in s["skipped"]
    assert "map_A.png" in s["files"] and "frequency_errors.png" in s["files"]
    assert "map_effective_EA.png" not in s["files"]


def test_report_of_a_discovery_report(tmp_path):
    res = fake_result(with_optional=False)
    effect = types.SimpleNamespace(description="a rotational spring at node 0 (k = 3.2e5)")
    disc = types.SimpleNamespace(effect=effect, update_result=res)
    out = report(disc, tmp_path)
    page = (out / "index.html").read_text()
    assert "Discovered effect" in page and "rotational spring at node 0" in page
    assert page.index("Discovered effect") < page.index("<table>")
    s = json.loads((out / "summary.json").read_text())
    assert s["effect"].startswith("a rotational spring") and "map_A.png" in s["files"]


def test_report_without_geometry(tmp_path):
    res = fake_result(with_optional=False)
    res.model = types.SimpleNamespace(points=None, cells=None, cell_type="line", nelements=51)
    res.initial_model = res.model
    s = json.loads((report(res, tmp_path) / "summary.json").read_text())
    assert "geometry" in s["skipped"]["map_A"] and "changes.png" in s["files"]


def test_plots_each(tmp_path, png_check):
    rng = np.random.default_rng(2)
    png_check(plots.plot_frequency_errors([np.nan, 0.07, -0.03], [np.nan, 0.001, 0.0005], tmp_path / "f.png",
                                          labels=["rigid", "b1", "b2"]))
    png_check(plots.plot_mac(rng.random((4, 4)), np.eye(4), tmp_path / "m.png"))
    png_check(plots.plot_history([{"residual": 10.0 ** -i} for i in range(5)], tmp_path / "h.png"))
    png_check(plots.plot_parameter_sets([["A24", "E24"], [], ["A46", "K1"]], tmp_path / "s.png", highlight=[23]))
    png_check(plots.plot_orthogonality(np.eye(5) + 1e-6, tmp_path / "o.png"))
    png_check(plots.plot_strain_energy(rng.random((51, 3)), tmp_path / "e.png", highlight=[43, 44]))
    png_check(plots.plot_expansion_errors([0.01, 0.002], tmp_path / "x.png"))
    png_check(plots.plot_parameter_changes({"A": rng.normal(size=20)}, tmp_path / "c.png", truth=np.ones(20)))


def test_plot_input_errors(tmp_path):
    with pytest.raises(ValueError, match="modes"):
        plots.plot_frequency_errors([0.1, 0.2], [0.1], tmp_path / "f.png")
    with pytest.raises(ValueError, match="labels"):
        plots.plot_frequency_errors([0.1], [0.1], tmp_path / "f.png", labels=["a", "b"])
    with pytest.raises(ValueError, match="square"):
        plots.plot_orthogonality(np.ones((2, 3)), tmp_path / "o.png")
    with pytest.raises(ValueError, match="empty"):
        plots.plot_history([], tmp_path / "h.png")


# ------------------------------------------------------------------ effect maps of su.discover reports
@pytest.fixture(scope="module")
def discovered():
    """One su.discover run per drawn kind, on the paper cantilever (8 uy sensors, 5 modes)."""
    from skfem_update.model.skeletal import mass_group, spring_group

    cant = su.paper_cantilever2d()
    sensors = su.place_sensors(cant, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])

    def run(truth):
        return su.discover(cant, su.ModalData.from_model(truth, modes=range(5), dofs=sensors))

    E = cant.parameters["E"].copy()
    E[6] *= 0.7
    j = cant.full_dof(0, "rz")
    return {"spring": run(cant.with_released([(0, "rz")]).with_group(spring_group("root", [j], k=5e4,
                                                                                  param="k_root"))),
            "mass": run(cant.with_group(mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]],
                                                   0.005, param="m_pm"))),
            "element": run(cant.with_parameters(E=E))}


@pytest.mark.parametrize("kind, expected", [("spring", ("support_spring", (0, "rz"))),
                                            ("mass", ("added_mass", (14,))),
                                            ("element", ("stiffness_change", (6,)))])
def test_report_effect_map(discovered, tmp_path, png_check, kind, expected):
    rep = discovered[kind]
    assert (rep.effect.kind, rep.effect.location) == expected
    out = report(rep, tmp_path / kind)
    rgb = png_check(out / "effect.png", size=(1400, 800))
    # the effect symbol is drawn: orange (spring, mass) or blue (a softer element) pixels
    orange = float(((rgb[..., 0] > 200) & (rgb[..., 1] > 70) & (rgb[..., 1] < 150) & (rgb[..., 2] < 60)).mean())
    blue = float(((rgb[..., 2] > 150) & (rgb[..., 0] < 100) & (rgb[..., 2] - rgb[..., 0] > 80)).mean())
    # (one of 20 beam elements, thickened: ~450 blue pixels; nothing else on the picture is blue)
    assert (blue > 2e-4 and orange == 0) if kind == "element" else (orange > 5e-4 and blue < 1e-5), (orange, blue)
    s = json.loads((out / "summary.json").read_text())
    assert s["files"][0] == "effect.png" and "effect" not in s["skipped"]
    page = (out / "index.html").read_text()
    # first figure on the page, right under the effect's description
    assert 'src="effect.png"' in page
    assert page.index("Discovered effect") < page.index('src="effect.png"') < page.index("<table>")
    assert page.index('src="effect.png"') < min(page.index(f'src="{f}"') for f in s["files"][1:]
                                                 if f.endswith(".png"))


def test_report_effect_drawing_kinds():
    from skfem_update.reporting.report import _effect_drawing

    model = su.paper_truss()
    E = types.SimpleNamespace
    d = _effect_drawing(E(kind="ground_spring", location=(3, "ux"), magnitude=2e3, units="lbf/in"), model)
    assert d["kind"] == "spring" and d["direction"] == (1.0, 0.0, 0.0) and not d["rotational"]
    assert "k = 2e+03 lbf/in" in d["label"]
    d = _effect_drawing(E(kind="missing_member", location=(23,), magnitude=-1.0), model)
    assert d == {**d, "kind": "missing", "element": 23, "label": "24: missing"}
    d = _effect_drawing(E(kind="mass_change", location=(5,), magnitude=0.5, parameter="rho"), model)
    assert d["kind"] == "element" and d["label"] == "6: rho +50.0 %" and "heavier" in d["legend"]
    with pytest.raises(ValueError, match="kind/location"):
        _effect_drawing(E(description="words only"), model)


def test_report_of_no_effect_says_so(tmp_path):
    model = su.paper_cantilever2d()
    data = su.ModalData.from_model(model, modes=range(3), dofs=[(5, "uy"), (12, "uy"), (20, "uy")])
    rep = su.discover(model, data)
    assert rep.effect is None
    out = report(rep, tmp_path)
    assert not (out / "effect.png").exists()
    page = (out / "index.html").read_text()
    assert "Discovered effect:</b> none: no missing effect" in page and "effect.png" not in page
    s = json.loads((out / "summary.json").read_text())
    assert s["effect"] == "no missing effect" and "effect.png" not in s["files"] and "effect" not in s["skipped"]
