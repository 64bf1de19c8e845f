"""report() of continua with many elements: summaries instead of one bar per element, words of the
continuum, captions that name the located region (never a single-element artefact)."""
import importlib
import json
import types

import numpy as np
import pytest

import skfem_update as su
from skfem_update.model.geometry import cell_measures
from skfem_update.reporting import plots, viz
from skfem_update.reporting.report import report

R = importlib.import_module("skfem_update.reporting.report")


@pytest.fixture(scope="module")
def plate():
    """A 4 x 1 P1 plate clamped at x = 0: 288 triangles (more than the bar-chart limit)."""
    import skfem

    from skfem_update.model.forms import plane_stress_forms

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 4, 25), np.linspace(0, 1, 7))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())


def plate_result(plate):
    """A located soft region (E -30 %) and an 8-element +66.7 % artefact at the clamp corner (the largest change)."""
    ne = plate.nelements
    c = np.asarray(plate.points)[np.asarray(plate.cells)].mean(axis=1)
    patch = np.flatnonzero(np.linalg.norm(c - [2.5, 0.5], axis=1) < 0.3)
    corner = np.argsort(np.linalg.norm(c, axis=1))[:8]
    dE = np.zeros(ne)
    dE[patch], dE[corner] = -0.3, 0.667
    rng = np.random.default_rng(1)
    S = rng.random((ne, 3))
    data = types.SimpleNamespace(frequencies_hz=np.array([10.0, 27.0, 41.0]), names=None, n_modes=3)
    return types.SimpleNamespace(
        model=plate, initial_model=plate, parameters=["E"], changes={"E": dE}, data=data,
        regions=[{"elements": patch.tolist(), "mean_change": -0.3, "size": 0.28, "centroid": [2.5, 0.5]}],
        frequency_error_before=np.array([0.01, -0.02, 0.015]), frequency_error_after=np.array([1e-4, 2e-4, -1e-4]),
        mac_before=np.eye(3) * 0.99, mac_after=np.eye(3), strain_energy_share=lambda: S / S.sum(0),
        summary=lambda: {"iterations": 3}), patch, corner


def test_bars_become_a_summary_on_a_continuum(tmp_path, plate, monkeypatch, png_check):
    res, _patch, _corner = plate_result(plate)
    called = {}
    real_summary, real_se = plots.plot_change_summary, plots.plot_strain_energy_summary
    monkeypatch.setattr(plots, "plot_parameter_changes", lambda *a, **k: called.setdefault("bars", 1) and 1 / 0)
    monkeypatch.setattr(plots, "plot_strain_energy", lambda *a, **k: called.setdefault("se_bars", 1) and 1 / 0)

    def spy_summary(changes, path, **kw):
        called["summary"] = kw
        return real_summary(changes, path, **kw)

    def spy_se(share, path, groups, **kw):
        called["se"] = groups
        return real_se(share, path, groups, **kw)
    monkeypatch.setattr(plots, "plot_change_summary", spy_summary)
    monkeypatch.setattr(plots, "plot_strain_energy_summary", spy_se)
    out = report(res, tmp_path)
    assert "bars" not in called and "se_bars" not in called
    kw = called["summary"]
    assert kw["word"] == "element" and kw["measure"] == "area" and len(kw["regions"]) == 1
    assert np.sum(kw["sizes"]) == pytest.approx(4.0)                          # element areas
    assert set(called["se"]) == {"R1"}
    png_check(out / "changes.png")
    png_check(out / "strain_energy.png")
    s = json.loads((out / "summary.json").read_text())
    assert {"changes.png", "strain_energy.png"} <= set(s["files"]), s["skipped"]
    page = (out / "index.html").read_text()
    assert "paper member" not in page
    cap = page.split('src="changes.png" alt="')[1].split('"')[0]
    assert cap.startswith("Relative change over the 288 elements, summarized") and "located region R1" in cap


def test_captions_name_the_region_not_the_artefact(tmp_path, plate, monkeypatch):
    res, patch, _corner = plate_result(plate)
    legend = {}
    real = viz._finish

    def spy(pl, view, path, **kw):
        legend["lines"] = kw["lines_txt"]
        return real(pl, view, path, **kw)
    monkeypatch.setattr(viz, "_finish", spy)
    out = report(res, tmp_path)
    first = " ".join(legend["lines"][:2])
    assert first.startswith(f"located region R1: {patch.size} elements, mean -30.0 %")
    assert "largest single change +66.7 %" in first and "outside the regions" in first
    assert "largest change: element" not in " ".join(legend["lines"])
    page = (out / "index.html").read_text()
    cap = page.split('src="map_E.png" alt="')[1].split('"')[0]
    assert f"located region R1: {patch.size} elements, mean -30 %" in cap
    row = page.split("largest single E changes (element: change)</th><td>")[1].split("</td>")[0]
    assert row.count("(outside the regions)") == 5 and "+66.7 %" in row         # the artefact, named as such
    assert f"R1: mean -30 % over {patch.size} elements" in page


def test_truth_on_a_continuum_is_counted_not_listed(tmp_path, plate, monkeypatch):
    res, patch, _corner = plate_result(plate)
    monkeypatch.setattr(viz, "render_parameter_map", lambda *a, **k: 1 / 0)           # not about the map
    E = plate.parameters["E"].copy()
    E[patch] *= 0.7
    out = report(res, tmp_path, truth=plate.with_parameters(E=E))
    page = (out / "index.html").read_text()
    row = page.split("true E changes</th><td>")[1].split("</td>")[0]
    assert row == f"-30 % over {patch.size} elements (outlined in black on the maps)"


def test_element_ticks_stay_few():
    assert plots._element_ticks(20) == list(range(1, 21))
    assert plots._element_ticks(51)[:3] == [1, 5, 10]
    for ne in (201, 1000, 20160, 99484):
        t = plots._element_ticks(ne)
        assert len(t) <= 12 and t[0] == 1 and t[-1] <= ne


def test_parameter_sets_of_regions_are_not_elements(tmp_path):
    """The region search records "region 12231" (a dictionary entry), which is no element number."""
    sets = [[f"region {k}" for k in range(50 * i, 50 * i + 45)] for i in range(3)]
    assert plots.plot_parameter_sets(sets, tmp_path / "p.png", highlight=[12230]).exists()


def test_element_sizes():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert cell_measures(P, np.array([[0, 1, 2, 3]]), "tetra")[0] == pytest.approx(1 / 6)
    assert cell_measures(P[:, :2], np.array([[0, 1, 2]]), "triangle")[0] == pytest.approx(0.5)
    Q = np.array([[0.0, 0], [2, 0], [2, 1], [0, 1]])
    assert cell_measures(Q, np.array([[0, 1, 2, 3]]), "quad")[0] == pytest.approx(2.0)
    assert cell_measures(Q, np.array([[0, 1]]), "line")[0] == pytest.approx(2.0)
    cube = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=float)
    assert cell_measures(cube, np.arange(8)[None], "hexahedron")[0] == pytest.approx(1.0)
    assert cell_measures(cube[:6], np.arange(6)[None], "wedge") is None


def test_small_regions_get_an_enlarged_map(tmp_path, plate, monkeypatch, png_check):
    """A region spanning a few percent of the model is a dot on the whole map: it gets a zoom, whose
    element numbers are the whole mesh's."""
    res, patch, _corner = plate_result(plate)
    c = np.asarray(plate.points)[np.asarray(plate.cells)].mean(axis=1)
    small = np.flatnonzero(np.linalg.norm(c - [2.5, 0.5], axis=1) < 0.2)
    res.regions = [{"elements": small.tolist(), "mean_change": -0.3, "size": 0.1, "centroid": [2.5, 0.5]}]
    calls = {}
    real = viz.render_parameter_map

    def spy(points, cells, ct, values, path, **kw):
        calls[path.name] = (np.asarray(cells).shape[0], kw)
        return real(points, cells, ct, values, path, **kw)
    monkeypatch.setattr(viz, "render_parameter_map", spy)
    out = report(res, tmp_path)
    n, kw = calls["map_E_zoom.png"]
    assert small.size < n < plate.nelements
    assert sorted(kw["element_numbers"][kw["regions"][0]] - 1) == sorted(small.tolist())
    png_check(out / "map_E_zoom.png", size=(1400, 800))
    s = json.loads((out / "summary.json").read_text())
    assert s["files"].index("map_E_zoom.png") == s["files"].index("map_E.png") + 1
    cap = (out / "index.html").read_text().split('src="map_E_zoom.png" alt="')[1].split('"')[0]
    assert cap.startswith("E around the located region, enlarged") and "same element numbers" in cap
    res.regions = [{"elements": patch.tolist(), "mean_change": -0.3, "size": 0.28, "centroid": [2.5, 0.5]}]
    res.regions[0]["elements"] = np.flatnonzero(c[:, 0] > 1.0).tolist()          # a large region: no zoom
    calls.clear()
    report(res, tmp_path)
    assert "map_E_zoom.png" not in calls and not (tmp_path / "map_E_zoom.png").exists()
