"""report(): the output folder (manifest, foreign files, stale figures, checks before drawing) and
pages that never mislead (truth per quantity, rigid modes, repeated pairs, history jumps, numbering,
discovery wording, regions on continuum maps)."""
import importlib
import json
import types

import numpy as np
import pytest
from test_report import fake_result

import skfem_update as su
from skfem_update.reporting import plots, viz
from skfem_update.reporting.report import report

R = importlib.import_module("skfem_update.reporting.report")   # the module (su.report is the function)


# ------------------------------------------------------------------ output folder (issue 11 item 8)
def test_report_of_none_is_an_error(tmp_path):
    with pytest.raises(TypeError, match="None"):
        report(None, tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_manifest_and_stale_figures_are_removed(tmp_path):
    out = tmp_path / "o"
    res = fake_result(with_optional=False)
    report(res, out)
    man = json.loads((out / R.MANIFEST).read_text())
    assert "map_A.png" in man["files"] and "index.html" in man["files"]
    assert set(man["files"]) == set(json.loads((out / "summary.json").read_text())["files"])
    # a second run that draws fewer figures: the earlier run's extra figures go, the user's file stays
    (out / "notes.txt").write_text("mine")
    res2 = fake_result(with_optional=False)
    del res2.effective_changes
    report(res2, out)
    assert not (out / "map_effective_EA.png").exists()
    assert (out / "map_A.png").exists() and (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("name", ["index.html", "summary.json", "mac.png"])
def test_foreign_files_are_refused_before_drawing(tmp_path, monkeypatch, name):
    out = tmp_path / "o"
    out.mkdir()
    (out / name).write_text("the user's")
    drawn = []
    monkeypatch.setattr(viz, "render_parameter_map", lambda *a, **k: drawn.append(1))
    with pytest.raises(FileExistsError, match=name):
        report(fake_result(with_optional=False), out)
    assert not drawn and (out / name).read_text() == "the user's"
    monkeypatch.undo()
    report(fake_result(with_optional=False), out, overwrite=True)
    assert (out / name).read_bytes() != b"the user's"


def test_unwritable_or_file_folder_found_before_drawing(tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(viz, "render_parameter_map", lambda *a, **k: drawn.append(1))
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError):
        report(fake_result(with_optional=False), f)
    from skfem_update.reporting import outdir

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(outdir, "_acquire", denied)
    with pytest.raises(PermissionError, match="writable folder"):
        report(fake_result(with_optional=False), tmp_path / "ro")
    assert not drawn and not (tmp_path / "ro").exists()


# ------------------------------------------------------------------ truth per quantity (issue 12 item 2)
def va_truth_and_result():
    """V.A: analytical E24 = 6e7, E46 = 2e7; the truth is the nominal truss. The fake result fixed
    A24 and E46 (EA is what the data see)."""
    truth = su.paper_truss()
    E = truth.parameters["E"].copy()
    E[23], E[45] = 6.0e7, 2.0e7
    analytical = truth.with_parameters(E=E)
    res = fake_result(with_optional=False)
    res.initial_model = analytical
    dA, dE = np.zeros(51), np.zeros(51)
    dA[23], dE[45] = -1 / 3, 1.0
    res.changes = {"A": dA, "E": dE}
    res.effective_changes = {"EA": (1 + dA) * (1 + dE) - 1}
    return truth, analytical, res


def test_truth_model_gives_each_quantity_its_own_truth():
    truth, analytical, _res = va_truth_and_result()
    t = R._truth_table(truth, analytical, ["A", "E", "EA"], 51)
    assert not np.any(t["A"])                                    # A was not perturbed
    np.testing.assert_allclose(t["E"][[23, 45]], [-1 / 3, 1.0])
    np.testing.assert_allclose(t["EA"], t["E"])
    # a dict is literal: no truth is borrowed from another parameter
    d = R._truth_table({"E": t["E"]}, analytical, ["A", "E", "EA", "rhoA"], 51)
    assert set(d) == {"E"}


def test_report_draws_truth_only_where_it_belongs(tmp_path, monkeypatch):
    truth, _analytical, res = va_truth_and_result()
    calls = {}
    real = viz.render_parameter_map

    def spy(points, cells, ct, values, path, **kw):
        calls[path.name] = (kw.get("truth"), kw.get("truth_label"))
        return real(points, cells, ct, values, path, **kw)
    monkeypatch.setattr(viz, "render_parameter_map", spy)
    out = report(res, tmp_path, truth=truth)
    tA, _ = calls["map_A.png"]
    assert tA is None or not np.any(tA)                          # the old page: "46: +0.00 % (true change +100 %)"
    tE, lab = calls["map_E.png"]
    assert lab == "true E change" and tE[45] == pytest.approx(1.0)
    assert calls["map_effective_EA.png"][1] == "true EA change"
    page = (out / "index.html").read_text()
    assert "true A changes</th><td>none" in page and "true E changes</th><td><b>24</b>" in page
    s = json.loads((out / "summary.json").read_text())
    assert s["element_numbering"].startswith("1-based in figures and tables")
    assert not any(s["truth_changes"]["A"])


def test_rho_a_map_and_repeated_pair_mac_of_vc(tmp_path):
    """V.C -70 %: the mass-per-length map is drawn, rho gets no truth, mode 5 (half of a repeated pair)
    has a pair MAC of 1 (its plain MAC with one vector of the pair is ~0.83)."""
    truth = su.paper_cantilever3d()
    A = truth.parameters["A"].copy()
    A[6] = 0.75
    analytical = truth.with_parameters(A=A)
    dofs = su.place_sensors(analytical, 12, modes=range(5),
                            candidates=[(i, d) for i in range(1, 21) for d in ("uy", "uz")])
    data = su.ModalData.from_model(truth, modes=range(5), dofs=dofs)
    res = su.update(analytical, data, parameters=["A", "E", "rho", "Iy"], mass=True, method="greedy")
    out = report(res, tmp_path, truth=truth, title="V.C")
    s = json.loads((out / "summary.json").read_text())
    assert "map_effective_rhoA.png" in s["files"]
    assert s["effective_changes"]["rhoA"][6] == pytest.approx(2.5 / 0.75 - 1, rel=1e-4)
    assert not any(s["truth_changes"]["rho"]) and s["truth_changes"]["rhoA"][6] == pytest.approx(2.5 / 0.75 - 1)
    # the pairing itself compares a repeated pair by subspace, so the reported MAC after is ~1 too
    # (it was the plain MAC ~0.83, below the MAC before, for an exact fit)
    assert s["mac_subspace_after"]["5"] > 0.999 and s["mac_after"][4] > 0.999
    assert np.mean(s["mac_after"]) >= np.mean(s["mac_before"]) - 1e-9
    page = (out / "index.html").read_text()
    assert "repeated pairs compared as subspaces" in page and "share one frequency" in page


# ------------------------------------------------------------------ rigid modes, history (items 4, 5)
def test_strain_energy_leaves_out_rigid_modes(tmp_path, monkeypatch):
    res = fake_result()
    seen = {}
    real = plots.plot_strain_energy

    def spy(S, path, **kw):
        seen["labels"] = kw["mode_labels"]
        return real(S, path, **kw)
    monkeypatch.setattr(plots, "plot_strain_energy", spy)
    # round-off strain energy in the rigid modes (the old figure showed "mode 1 (rigid) D: -5.9 %")
    S = np.abs(np.random.default_rng(0).random((51, 8)))
    res.strain_energy_share = lambda: S / S.sum(0)
    report(res, tmp_path)
    assert len(seen["labels"]) == 5 and not any("rigid" in lab for lab in seen["labels"])


def test_history_events_explain_jumps():
    h = [{"iteration": 0, "residual": 1.0, "corrected": []}]
    sets = [["E24"]] * 3 + [["E24", "E46"]] * 3 + [["E46"]] + [["E46", "A24"]] * 3
    for i, s in enumerate(sets, 1):
        h.append({"iteration": i, "residual": 0.1, "corrected": s})
    ev = R._history_events(h)
    assert ev == [(4, "+E46"), (7, "-E24"), (8, "+A24")]
    # zooming: a new set every iteration -> no events (they would explain nothing)
    z = [{"iteration": i, "residual": 1.0, "corrected": [f"A{i}", f"A{i + 1}"]} for i in range(10)]
    assert R._history_events(z) == []


def test_history_figure_marks_events(tmp_path):
    h = [{"iteration": i, "residual": 10.0 ** -i} for i in range(6)]
    p = plots.plot_history(h, tmp_path / "h.png", events=[(3, "swap A24 -> E24")])
    assert p.exists()


# ------------------------------------------------------------------ readability (item 6)
def test_html_fits_1200px_and_lists_no_zero_changes(tmp_path):
    out = report(fake_result(with_optional=False), tmp_path)
    page = (out / "index.html").read_text()
    assert "max-width: 1200px" in page and "box-sizing: border-box" in page
    assert "+0 %" not in page
    assert "Element numbering: 1-based in figures and tables" in page


def test_uniform_change_gets_one_callout(tmp_path, monkeypatch):
    texts = []
    real = viz._add_callouts

    def spy(pl, pv, view, targets, t, **kw):
        texts.append(list(t))
        return real(pl, pv, view, targets, t, **kw)
    monkeypatch.setattr(viz, "_add_callouts", spy)
    P = np.c_[np.linspace(0, 100, 21), np.zeros(21)]
    C = np.c_[np.arange(20), np.arange(1, 21)]
    v = np.full(20, 0.010101) + 1e-9 * np.arange(20)
    viz.render_parameter_map(P, C, "line", v, tmp_path / "u.png", truth=np.full(20, 0.010101),
                             window_size=(700, 400))
    assert len(texts[0]) == 1 and texts[0][0].startswith("all 20 elements: +1.01 %")


@pytest.mark.parametrize("clim, fmt", [((-1.0101, 1.0101), "%.2f %%"), ((-1.0, 1.0), "%.1f %%"),
                                       ((-233.3, 233.3), "%.0f %%"), ((-0.02, 0.02), "%.2f %%")])
def test_colour_bar_ticks_differ(clim, fmt):
    assert viz._tick_format(clim) == fmt
    ticks = [fmt % x for x in np.linspace(*clim, 5)]
    assert len(set(ticks)) == 5 and not any(t.startswith("-0") and float(t.split()[0]) == 0 for t in ticks)


def test_parameter_sets_with_many_columns_by_element(tmp_path, monkeypatch, png_check):
    called = []
    real = plots._parameter_sets_by_element
    monkeypatch.setattr(plots, "_parameter_sets_by_element", lambda *a: called.append(1) or real(*a))
    sets = [[f"{p}{e}" for e in range(1, 52) for p in "AE"]] * 4
    png_check(plots.plot_parameter_sets(sets, tmp_path / "s.png", highlight=[23, 45]))
    assert called
    png_check(plots.plot_parameter_sets([["A24", "E24"], ["A46"]], tmp_path / "t.png"))
    assert len(called) == 1


def test_long_titles_are_wrapped(tmp_path, monkeypatch):
    got = {}
    real = viz._finish

    def spy(pl, view, path, **kw):
        got["title"] = kw["title"]
        return real(pl, view, path, **kw)
    monkeypatch.setattr(viz, "_finish", spy)
    P = np.c_[np.linspace(0, 10, 4), np.zeros(4)]
    C = np.c_[np.arange(3), np.arange(1, 4)]
    viz.render_parameter_map(P, C, "line", [0.1, 0, 0], tmp_path / "t.png", window_size=(600, 300),
                             title="V.A sbebe (no zoom): Effective E*A (axial stiffness): relative change per element")
    assert "\n" in got["title"] and max(map(len, got["title"].split("\n"))) <= 600 / 12


# ------------------------------------------------------------------ discovery wording (issue 12 item 3)
def test_discovery_not_explained_is_never_no_missing_effect(tmp_path):
    res = fake_result(with_optional=False)
    rep = types.SimpleNamespace(effect=None, update_result=res, message="no candidate explains the gap",
                                chi2_before=950.0, chi2_after=950.0, chi2_critical=40.0,
                                summary=lambda: {"effect": "no missing effect", "chi2_after": 950.0,
                                                 "chi2_critical": 40.0})
    out = report(rep, tmp_path)
    page = (out / "index.html").read_text()
    assert "not explained" in page and "no missing effect" not in page
    s = json.loads((out / "summary.json").read_text())
    assert s["explained"] is False and s["effect"].startswith("not explained")


def test_discovery_effect_that_leaves_a_gap_says_so(tmp_path):
    res = fake_result(with_optional=False)
    rep = types.SimpleNamespace(effect=types.SimpleNamespace(description="a spring at node 3"), update_result=res,
                                chi2_before=950.0, chi2_after=120.0, chi2_critical=40.0)
    page = (report(rep, tmp_path) / "index.html").read_text()
    assert "still not explained" in page and "120" in page


# ------------------------------------------------------------------ continuum maps with regions
@pytest.fixture(scope="module")
def plate():
    import skfem

    from skfem_update.model.forms import plane_stress_forms

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 4, 13), np.linspace(0, 1, 5))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())


def test_continuum_report_outlines_regions(tmp_path, plate, png_check):
    ne = plate.nelements
    c = np.asarray(plate.points)[np.asarray(plate.cells)].mean(axis=1)
    patch = np.flatnonzero((np.abs(c[:, 0] - 2.0) < 0.5) & (c[:, 1] < 0.5))
    dE = np.zeros(ne)
    dE[patch] = -0.3
    res = types.SimpleNamespace(model=plate, initial_model=plate, parameters=["E"], changes={"E": dE},
                                regions=[{"elements": patch.tolist(), "mean_change": -0.3, "size": 0.5,
                                          "centroid": c[patch].mean(axis=0).tolist()}],
                                summary=lambda: {"iterations": 3})
    out = report(res, tmp_path / "with")
    rgb = png_check(out / "map_E.png", size=(1400, 800))
    res.regions = []
    rgb0 = png_check(report(res, tmp_path / "without") / "map_E.png")
    black = lambda a: float(((a[..., 0] < 40) & (a[..., 1] < 40) & (a[..., 2] < 40)).mean())
    assert black(rgb) > black(rgb0) + 5e-4, (black(rgb), black(rgb0))
    page = (out / "index.html").read_text()
    assert "region 1 (outlined on the maps)" in page and f"{patch.size} elements" in page
    s = json.loads((out / "summary.json").read_text())
    assert s["regions"][0]["mean_change"] == -0.3


@pytest.mark.parametrize("kind", ["triangle", "quad", "tetra"])
def test_region_outline_on_each_cell_type(tmp_path, png_check, kind):
    import skfem

    lin = np.linspace
    mesh = {"triangle": lambda: skfem.MeshTri.init_tensor(lin(0, 4, 9), lin(0, 1, 4)),
            "quad": lambda: skfem.MeshQuad.init_tensor(lin(0, 4, 9), lin(0, 1, 4)),
            "tetra": lambda: skfem.MeshTet.init_tensor(lin(0, 2, 5), lin(0, 1, 3), lin(0, 1, 3))}[kind]()
    P, C = mesh.p.T, mesh.t.T
    c = P[C].mean(axis=1)
    reg = np.flatnonzero(np.abs(c[:, 0] - 1.0) < 0.4)
    v = np.where(np.isin(np.arange(len(C)), reg), 0.2, 0.0)
    png_check(viz.render_parameter_map(P, C, kind, v, tmp_path / f"{kind}.png", regions=[reg],
                                       window_size=(600, 360)), size=(600, 360))
    with pytest.raises(ValueError, match="region 1"):
        viz.render_parameter_map(P, C, kind, v, tmp_path / "x.png", regions=[[len(C)]])


def test_truly_changed_tag_belongs_to_the_quantity(tmp_path):
    truth, _analytical, res = va_truth_and_result()
    page = (report(res, tmp_path, truth=truth) / "index.html").read_text()
    a_row = page.split("largest A changes")[1].split("</tr>")[0]
    e_row = page.split("largest E changes")[1].split("</tr>")[0]
    assert "<b>24</b>: -33.3 %" in a_row and "truly changed" not in a_row      # A24 was not perturbed
    assert "<b>46</b>: +100 % (truly changed)" in e_row


def test_truth_dict_copied_across_factors_is_untangled():
    """What the paper examples passed: V.A the EA truth as "E", "A" and "EA"; V.C the rho*A truth as
    "A" and "rho". Such a dict is self-contradictory; only the product keeps a truth."""
    t = np.zeros(51)
    t[23], t[45] = -1 / 3, 1.0
    va = R._truth_table({"EA": t, "A": t, "E": t}, None, ["A", "E", "EA"], 51)
    assert set(va) == {"EA"}
    t7 = np.zeros(20)
    t7[6] = 2.5 / 0.75 - 1
    vc = R._truth_table({"A": t7, "rho": t7}, None, ["A", "E", "rho", "Iy", "EA", "rhoA"], 20)
    assert set(vc) == {"rhoA"}
    ok = R._truth_table({"E": t, "A": 0 * t}, None, ["A", "E", "EA"], 51)   # consistent: kept
    assert set(ok) == {"A", "E", "EA"}
