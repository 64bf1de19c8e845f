"""Off-screen PyVista pictures (skfem_update.reporting.viz): real PNGs through VTK, checked for content."""
import itertools

import numpy as np
import pytest

from skfem_update.reporting import viz


def truss10():
    """The paper's Sec. V.A truss: 10 bays, 22 nodes, 51 members (member k = row k-1)."""
    nodes = np.array([[10.0 * i, 0.0] for i in range(11)] + [[10.0 * i, 10.0] for i in range(11)])
    m = []
    for k in range(1, 11):
        m += [(k - 1, k), (10 + k, 11 + k), (k - 1, 10 + k), (k - 1, 11 + k), (10 + k, k)]
    m.append((10, 21))
    return nodes, np.array(m)


def colour_fractions(rgb):
    """Fractions of strongly red, strongly blue, black and green pixels."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    n = r.size
    return {"red": float(((r > 150) & (g < 80) & (b < 80)).sum()) / n,
            "blue": float(((b > 150) & (r < 150) & (g < 180) & (b - r > 60)).sum()) / n,
            "black": float(((r < 40) & (g < 40) & (b < 40)).sum()) / n,
            "green": float(((g > 100) & (r < 80) & (b < 100) & (g - r > 50)).sum()) / n}


@pytest.fixture(scope="module")
def va_case():
    nodes, members = truss10()
    v = np.zeros(51)
    v[23], v[45] = -0.33, 1.0
    sensors = [(nodes[n], d) for n, d in [(3, (1, 0)), (8, (1, 0)), (15, (1, 0)), (2, (0, 1)),
                                           (6, (0, 1)), (13, (0, 1)), (19, (0, 1))]]
    return nodes, members, v, sensors


def test_truss_map_paper_va(tmp_path, png_check, va_case):
    nodes, members, v, sensors = va_case
    assert members.shape == (51, 2) and tuple(members[23]) == (4, 16) and tuple(members[45]) == (9, 10)
    out = viz.render_parameter_map(nodes, members, "line", v, tmp_path / "A.png", title="A", truth=v,
                                   sensors=sensors)
    assert out == tmp_path / "A.png"
    rgb = png_check(out, size=(1400, 800))
    f = colour_fractions(rgb)
    assert f["red"] > 1e-4, f           # member 46 at +100 % is saturated red
    assert f["black"] > 1e-3, f         # dashed truth marks, text
    assert f["green"] > 5e-4, f         # sensor arrows


def test_colour_scale_is_symmetric_and_signed(tmp_path, png_check, va_case):
    nodes, members, _, _ = va_case
    v = np.zeros(51)
    v[0] = -0.5                          # only a decrease: blue, no red (the scale stays centred on 0)
    rgb = png_check(viz.render_parameter_map(nodes, members, "line", v, tmp_path / "neg.png",
                                             window_size=(700, 400)), size=(700, 400))
    f = colour_fractions(rgb[: int(0.8 * 400)])            # above the colour bar
    assert f["blue"] > 1e-4 and f["red"] < 1e-5, f


def test_all_zero_values_render(tmp_path, png_check, va_case):
    nodes, members, _, _ = va_case
    png_check(viz.render_parameter_map(nodes, members, "line", np.zeros(51), tmp_path / "z.png",
                                       window_size=(500, 300)), size=(500, 300))


@pytest.mark.parametrize("kind", ["triangle", "quad", "tetra", "hexahedron"])
def test_continuum_maps(tmp_path, png_check, kind):
    import skfem

    lin = np.linspace
    mesh = {"triangle": lambda: skfem.MeshTri.init_tensor(lin(0, 4, 9), lin(0, 1, 4)),
            "quad": lambda: skfem.MeshQuad.init_tensor(lin(0, 4, 9), lin(0, 1, 4)),
            "tetra": lambda: skfem.MeshTet.init_tensor(lin(0, 2, 4), lin(0, 1, 3), lin(0, 1, 3)),
            "hexahedron": lambda: skfem.MeshHex.init_tensor(lin(0, 2, 5), lin(0, 1, 3), lin(0, 1, 3))}[kind]()
    P, C = mesh.p.T, mesh.t.T
    c = P[C].mean(axis=1)
    v = 0.3 * np.exp(-((c[:, 0] - 1.0) ** 2) / 0.1) - 0.05
    truth = np.where(np.abs(c[:, 0] - 1.0) < 0.3, 0.3, 0.0)
    rgb = png_check(viz.render_parameter_map(P, C, kind, v, tmp_path / f"{kind}.png", truth=truth,
                                             sensors=[(P[0], (0, 1, 0))], window_size=(700, 400)),
                    size=(700, 400))
    assert colour_fractions(rgb)["red"] > 1e-4


def test_hex_order_from_skfem_is_fixed():
    import skfem

    m = skfem.MeshHex.init_tensor(np.linspace(0, 1, 3), np.linspace(0, 1, 2), np.linspace(0, 2, 2))
    P = viz._points3(m.p.T)
    C_vtk = viz._check_cells(m.t.T, "hexahedron", P.shape[0], "auto", P)
    assert viz._looks_like_vtk_hex(P[C_vtk[0]]) and not viz._looks_like_vtk_hex(P[m.t.T[0]])
    pv = viz._pyvista()
    vol = viz._grid(pv, P, C_vtk, "hexahedron").compute_cell_sizes()["Volume"]
    np.testing.assert_allclose(vol, 1.0)


def test_3d_frame_and_mode_shape(tmp_path, png_check):
    x = np.linspace(0, 10, 6)
    P = np.vstack([np.c_[x, 0 * x, 0 * x], np.c_[x, 0 * x + 2, 0 * x], np.c_[x, 0 * x + 1, 0 * x + 2]])
    n = x.size
    chords = [np.c_[np.arange(n - 1) + k * n, np.arange(1, n) + k * n] for k in range(3)]
    posts = [np.c_[np.arange(n) + a * n, np.arange(n) + b * n] for a, b in [(0, 1), (1, 2), (2, 0)]]
    C = np.vstack(chords + posts)
    v = np.zeros(len(C))
    v[2] = -0.7
    rgb = png_check(viz.render_parameter_map(P, C, "line", v, tmp_path / "f.png", truth=v,
                                             sensors=[(P[3], (0, 0, 1))], window_size=(700, 450)),
                    size=(700, 450))
    assert colour_fractions(rgb)["blue"] > 1e-4
    U = np.c_[0 * P[:, 0], 0 * P[:, 0], np.sin(np.pi * P[:, 0] / 10)]
    png_check(viz.render_mode_shape(P, C, "line", U, tmp_path / "m.png", title="mode 1",
                                    window_size=(600, 400)), size=(600, 400))


def test_mode_shape_2d_continuum(tmp_path, png_check):
    import skfem

    m = skfem.MeshTri.init_tensor(np.linspace(0, 4, 9), np.linspace(0, 1, 3))
    U = np.c_[0 * m.p[0], np.sin(np.pi * m.p[0] / 4)]
    png_check(viz.render_mode_shape(m.p.T, m.t.T, "triangle", U, tmp_path / "m.png", window_size=(500, 300)),
              size=(500, 300))


def test_bad_input_messages(tmp_path, va_case):
    nodes, members, v, _ = va_case
    with pytest.raises(ValueError, match="one entry per element"):
        viz.render_parameter_map(nodes, members, "line", v[:10], tmp_path / "x.png")
    with pytest.raises(ValueError, match="cell_type"):
        viz.render_parameter_map(nodes, members, "polygon", v, tmp_path / "x.png")
    with pytest.raises(ValueError, match="outside"):
        viz.render_parameter_map(nodes, members + 100, "line", v, tmp_path / "x.png")
    with pytest.raises(ValueError, match="zero direction"):
        viz.render_parameter_map(nodes, members, "line", v, tmp_path / "x.png", sensors=[(nodes[0], (0, 0))])


def test_callout_layout_does_not_overlap():
    rng = np.random.default_rng(1)
    for _ in range(50):
        n = int(rng.integers(1, 12))
        xs = list(rng.uniform(0, 1400, n))
        halfs = list(rng.uniform(40, 120, n))
        place = viz._layout_callouts(xs, halfs, 1400, 2)
        assert place[0] is not None                        # the most important label is always kept
        for r in (0, 1):
            row = sorted((place[i][0], halfs[i]) for i in range(n) if place[i] is not None and place[i][1] == r)
            for (x1, h1), (x2, h2) in itertools.pairwise(row):
                assert x2 - h2 >= x1 + h1 - 1e-9
            for x, hw in row:
                assert x - hw >= 0 and x + hw <= 1400


def test_element_label_positions_split_crossing_diagonals(va_case):
    nodes, members, _, _ = va_case
    pos = viz._label_positions(viz._points3(nodes), members, "line")
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    assert d[np.triu_indices(51, 1)].min() > 1.0            # no two numbers on top of each other


def test_effect_map_symbols(tmp_path, png_check, va_case):
    """Springs (zig-zag, spiral), a mass, a changed and a missing member on one truss picture."""
    nodes, members, _, sensors = va_case
    effects = [{"kind": "spring", "node": 21, "direction": (1, 0), "label": "node 21 ux: k = 300"},
               {"kind": "spring", "node": 5, "direction": (0, 0, 1), "rotational": True, "label": "node 5 rz"},
               {"kind": "mass", "node": 16, "mass_fraction": 0.1, "label": "node 16: m = 0.1"},
               {"kind": "element", "element": 45, "value": 0.4, "label": "46: E +40 %"},
               {"kind": "missing", "element": 23, "label": "24: missing"}]
    rgb = png_check(viz.render_effect_map(nodes, members, "line", tmp_path / "e.png", effects, sensors=sensors,
                                          title="a title " * 30, window_size=(900, 500)), size=(900, 500))
    f = colour_fractions(rgb)
    orange = float(((rgb[..., 0] > 200) & (rgb[..., 1] > 70) & (rgb[..., 1] < 150) & (rgb[..., 2] < 60)).mean())
    assert orange > 1e-3 and f["red"] > 1e-4 and f["green"] > 1e-4, (orange, f)


def test_effect_map_bad_input(tmp_path, va_case):
    nodes, members, _, _ = va_case
    for eff, msg in [({"kind": "gremlin"}, "kind"), ({"kind": "mass", "node": 99}, "node"),
                     ({"kind": "spring", "node": 1}, "direction"), ({"kind": "missing", "element": 51}, "element"),
                     ({"kind": "mass", "node": 1, "colour": "red"}, "unknown effect keys"), ([], "empty")]:
        with pytest.raises(ValueError, match=msg):
            viz.render_effect_map(nodes, members, "line", tmp_path / "x.png", eff)


def test_member_labels_move_clear_of_sensor_arrows(va_case):
    """V.A: the arrow of the ux sensor at node 1 points left over the middle of member 1 and hid its number."""
    nodes, members, _, _ = va_case
    P = viz._points3(nodes)
    sensors = [(nodes[1], (1, 0))]
    view = viz._view(P, (1400, 800), True, extra=4.5)
    pos = viz._label_positions(P, members, "line")
    arrow = 0.45 * 10.0
    seg = viz._to_px(view, np.array([P[1], P[1] - [arrow, 0, 0]]))

    def gap(X):                                                  # pixels from the label to the arrow
        q = viz._to_px(view, X)[0]
        a, b = seg
        t = np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        return float(np.linalg.norm(a + t * (b - a) - q))
    assert gap(pos[0]) < 18                                      # the number touches the arrow
    moved = viz._clear_of_arrows(pos, P, members, sensors, arrow, view)
    assert gap(moved[0]) > gap(pos[0]) + 10 and moved[0][1] == 0  # moved along member 1, away from it
    np.testing.assert_allclose(moved[1:], pos[1:])               # the others stay


def test_continuum_region_callouts_give_the_mean(tmp_path, monkeypatch):
    import skfem

    texts = []
    real = viz._add_callouts
    monkeypatch.setattr(viz, "_add_callouts", lambda *a, **k: texts.append(list(a[4])) or real(*a, **k))
    m = skfem.MeshQuad.init_tensor(np.linspace(0, 4, 9), np.linspace(0, 1, 3))
    P, C = m.p.T, m.t.T
    v = np.zeros(len(C))
    v[[0, 1]] = [-0.2, -0.4]
    viz.render_parameter_map(P, C, "quad", v, tmp_path / "q.png", regions=[[0, 1]], window_size=(600, 360))
    assert texts == [["R1: mean -30.0 % (2 elements)"]]
