"""Any scikit-fem basis: DOF labels, exact matrices and sensitivities, degenerate elements, units,
the shared sparsity pattern, and update / discover / report on a Morley plate and a P2 tet block."""
import json

import numpy as np
import pytest
import scipy.sparse as sp
import skfem
from skfem.helpers import dd, ddot, dot, eye, grad, sym_grad, trace

import skfem_update as su
from skfem_update.model.bases import degenerate_elements, dof_sites

ELEMENTS = {
    "morley": (lambda: skfem.MeshTri().refined(2), skfem.ElementTriMorley),
    "argyris": (lambda: skfem.MeshTri().refined(1), skfem.ElementTriArgyris),
    "p2": (lambda: skfem.MeshTri().refined(2), skfem.ElementTriP2),
    "p3": (lambda: skfem.MeshTri().refined(1), skfem.ElementTriP3),
    "vector-p2-tri": (lambda: skfem.MeshTri().refined(2), lambda: skfem.ElementVector(skfem.ElementTriP2())),
    "vector-p2-tet": (lambda: skfem.MeshTet().refined(1), lambda: skfem.ElementVector(skfem.ElementTetP2())),
    "vector-q2": (lambda: skfem.MeshQuad().refined(2), lambda: skfem.ElementVector(skfem.ElementQuad2())),
    "vector-hex2": (skfem.MeshHex, lambda: skfem.ElementVector(skfem.ElementHex2())),
    "mini": (lambda: skfem.MeshTri().refined(2), skfem.ElementTriMini),
    "hermite": (lambda: skfem.MeshTri().refined(2), skfem.ElementTriHermite),
    "dg": (lambda: skfem.MeshTri().refined(2), lambda: skfem.ElementTriDG(skfem.ElementTriP1())),
    "wedge": (skfem.MeshWedge1, lambda: skfem.ElementVector(skfem.ElementWedge1())),
}
NAMES = {"morley": ("uz", "duz/dn"), "argyris": ("uz", "duz/dx", "duz/dy", "duz/dxx", "duz/dxy", "duz/dyy", "duz/dn"),
         "p2": ("ux",), "vector-p2-tet": ("ux", "uy", "uz"), "mini": ("ux", "bubble"),
         "hermite": ("uz", "duz/dx", "duz/dy")}


def _mass(u, v, w):
    return w.rho * (dot(u, v) if u.ndim > 2 else u * v)


def _forms(basis):
    """Stiffness (elasticity for vector bases, Laplace or plate bending for scalar ones) and mass."""
    vector = isinstance(basis.elem, skfem.ElementVector)
    d = basis.mesh.p.shape[0]
    plate = any(str(n).startswith("u_") for n in getattr(basis.elem, "dofnames", []))

    @skfem.BilinearForm
    def k(u, v, w):
        if vector:
            eps = sym_grad(u)
            return w.E * (ddot(eps, sym_grad(v)) + w.nu / (1 - 2 * w.nu) * trace(eps) * trace(sym_grad(v)))
        if plate:
            return w.E * (ddot(dd(u), dd(v)) + w.nu * trace(dd(u)) * trace(dd(v)))
        return w.E * (1 + w.nu) * dot(grad(u), grad(v))

    assert d in (2, 3)
    return k, skfem.BilinearForm(_mass)


def _model(key, cheap=False, **kw):
    """The model of ``ELEMENTS[key]`` with E, nu, rho per element (``cheap``: mass-like forms only)."""
    mesh_f, el_f = ELEMENTS[key]
    basis = skfem.Basis(mesh_f(), el_f())
    k, m = _forms(basis)
    if cheap:
        k = skfem.BilinearForm(lambda u, v, w: w.E * _mass(u, v, w) / w.rho)
    rng = np.random.default_rng(0)
    ne = basis.mesh.nelements
    P = {"E": rng.uniform(1, 2, ne), "nu": rng.uniform(0.1, 0.3, ne), "rho": rng.uniform(1, 2, ne)}
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters=P, **kw), basis, k, m, P


def _p0_fields(basis, P):
    n = basis.W.size
    return {k: np.repeat(v[:, None], n, axis=1) for k, v in P.items()}


# ------------------------------------------------------------------ labels
@pytest.mark.parametrize("key", list(ELEMENTS))
def test_every_dof_has_one_label_and_a_site_at_its_location(key):
    model, basis, *_ = _model(key, cheap=True)
    labels = model.dof_labels()
    assert len(labels) == model.ndofs == basis.N and len(set(labels)) == basis.N
    assert [model.dof(*lab) for lab in labels] == list(range(model.ndofs))
    assert all(model.dof_label(i) == labels[i] for i in range(0, model.ndofs, 7))
    if key in NAMES:
        assert model.dof_names == NAMES[key]
    nv = basis.mesh.nvertices
    np.testing.assert_array_equal(model.points[:nv], basis.mesh.p.T)       # vertices keep their numbers
    for node, name in labels:
        j = model.full_dof(node, name)
        loc = basis.doflocs[:, j]
        if np.all(np.isfinite(loc)):
            np.testing.assert_allclose(model.points[node], loc, atol=1e-12)
        kind, ent = model.dof_site(node)
        assert (kind == "vertex") == (node < nv) and (kind != "vertex" or ent == node)


def test_morley_labels_vertex_deflections_and_edge_slopes():
    basis = skfem.Basis(skfem.MeshTri().refined(1), skfem.ElementTriMorley())
    s = dof_sites(basis)
    nv, nf = basis.mesh.nvertices, basis.mesh.nfacets
    assert s.table.shape == (nv + nf, 2)
    np.testing.assert_array_equal(s.table[:nv, 0], basis.nodal_dofs[0])
    np.testing.assert_array_equal(s.table[nv:, 1], basis.facet_dofs[0])
    np.testing.assert_allclose(s.points[nv:], basis.mesh.p[:, basis.mesh.facets].mean(axis=1).T)
    assert s.describe(nv + 3) == "facet 3"
    assert dof_sites(basis, names={"u": "w"}).names == ("w", "dw/dn")


def test_p3_edges_get_two_sites_and_p2_vector_components_share_one():
    b3 = skfem.Basis(skfem.MeshTri(), skfem.ElementTriP3())
    s3 = dof_sites(b3)
    assert s3.table.shape[0] == b3.mesh.nvertices + 2 * b3.mesh.nfacets + b3.mesh.nelements
    b2 = skfem.Basis(skfem.MeshTet(), skfem.ElementVector(skfem.ElementTetP2()))
    s2 = dof_sites(b2)
    assert s2.table.shape == (b2.mesh.nvertices + b2.mesh.nedges, 3) and np.all(s2.table >= 0)


# ------------------------------------------------------------------ matrices and sensitivities
@pytest.mark.parametrize("key", ["morley", "argyris", "vector-p2-tet", "vector-q2", "mini", "wedge"])
def test_matrices_equal_asm_and_sensitivities_central_differences(key):
    model, basis, k, m, P = _model(key)
    g = model.groups[0]
    assert g.enters("E") == {"K"} and g.enters("nu") == {"K"} and g.enters("rho") == {"M"}
    assert ("K", "E") in g.linear and ("M", "rho") in g.linear and ("K", "nu") not in g.linear
    w = _p0_fields(basis, P)
    for X, form in ((model.K(), k), (model.M(), m)):
        ref = skfem.asm(form, basis, **w)
        assert abs(X - ref).max() <= 1e-13 * abs(ref).max()
    for name, which in (("E", "K"), ("nu", "K"), ("rho", "M")):
        D = model.sensitivities(name, which)
        e = np.arange(0, model.nelements, max(1, model.nelements // 5))
        h = 1e-6 * P[name][e]
        up = dict(P)
        dn = dict(P)
        up[name] = P[name].copy()
        dn[name] = P[name].copy()
        up[name][e] += h
        dn[name][e] -= h
        Lu = model.with_parameters(**{name: up[name]}).groups[0].local(which)[e]
        Ld = model.with_parameters(**{name: dn[name]}).groups[0].local(which)[e]
        fd = (Lu - Ld) / (2 * h[:, None, None])
        scale = np.abs(D[e]).max()
        assert np.abs(D[e] - fd).max() <= 1e-6 * scale, (name, np.abs(D[e] - fd).max() / scale)


def test_parameter_zero_on_some_elements_keeps_exact_derivatives():
    """A linear parameter at 0 (a missing element): dX/dp there is the form at p = 1, not 0/0."""
    model, _basis, _k, _m, P = _model("vector-p2-tet")
    E = P["E"].copy()
    E[[0, 5]] = 0.0
    m0 = model.with_parameters(E=E)
    D = m0.sensitivities("E", "K")
    ref = model.sensitivities("E", "K")                      # E enters K linearly: dK/dE is E-free
    np.testing.assert_allclose(D, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
    assert np.all(m0.groups[0].local("K")[[0, 5]] == 0)


def test_nonlinear_parameter_change_reevaluates_only_changed_elements():
    model, basis, k, m, P = _model("morley")
    model.K()
    nu = P["nu"].copy()
    nu[[2, 9]] = 0.25
    m2 = model.with_parameters(nu=nu)
    assert "K" in m2.groups[0]._cache                         # carried: only elements 2 and 9 evaluated again
    fresh = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters=dict(P, nu=nu))
    assert abs(m2.K() - fresh.K()).max() <= 1e-14 * abs(fresh.K()).max()
    assert abs(model.K() - m2.K()).max() > 0


def test_form_with_a_parameter_in_neither_matrix_and_one_in_both():
    basis = skfem.Basis(skfem.MeshTri().refined(2), skfem.ElementTriP2())
    k = skfem.BilinearForm(lambda u, v, w: w.t * w.E * dot(grad(u), grad(v)))
    m = skfem.BilinearForm(lambda u, v, w: w.t ** 2 * u * v)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2.0, "t": 0.5, "c": 1.0})
    g = model.groups[0]
    assert g.enters("c") == frozenset() and g.enters("t") == {"K", "M"}
    assert ("K", "t") in g.linear and ("M", "t") not in g.linear
    LM = g.local("M")
    np.testing.assert_allclose(model.sensitivities("t", "M"), 2 * 0.5 * LM / 0.25, rtol=1e-12,
                               atol=1e-12 * np.abs(LM).max())


# ------------------------------------------------------------------ degenerate elements
def test_zero_area_triangle_is_named():
    p = np.array([[0.0, 1.0, 0.0, 1.0, 2.0], [0.0, 0.0, 1.0, 1.0, 2.0]])
    t = np.array([[0, 1, 2], [1, 3, 2], [1, 3, 4]]).T             # element 2: (1,0), (1,1), (2,2) fine
    t[:, 2] = [0, 3, 4]                                           # (0,0), (1,1), (2,2): collinear
    with np.errstate(divide="ignore"):                            # scikit-fem inverts the Jacobians
        basis = skfem.Basis(skfem.MeshTri(p, t), skfem.ElementTriP1())
    k = skfem.BilinearForm(lambda u, v, w: w.E * dot(grad(u), grad(v)))
    with pytest.raises(ValueError, match=r"1 elements have zero measure .*elements \[2\]"):
        su.ParametricModel.from_forms(basis, stiffness=k, parameters={"E": 1.0})


def test_folded_quadrilateral_is_named_and_clockwise_triangles_are_fine():
    p = np.array([[0.0, 1.0, 0.3, 0.0, 2.0, 2.0], [0.0, 0.0, 0.3, 1.0, 0.0, 1.0]])
    t = np.array([[0, 1, 2, 3], [1, 4, 5, 2]]).T                 # element 0: vertex 2 pushed inside (re-entrant)
    mesh = skfem.MeshQuad(p, t)
    zero, folded = degenerate_elements(skfem.Basis(mesh, skfem.ElementQuad1()))
    assert zero.size == 0 and folded.tolist() == [0]
    k = skfem.BilinearForm(lambda u, v, w: w.E * dot(grad(u), grad(v)))
    with pytest.raises(ValueError, match=r"folded .*elements \[0\]"):
        su.ParametricModel.from_forms(skfem.Basis(mesh, skfem.ElementQuad1()), stiffness=k, parameters={"E": 1.0})
    mesh = skfem.MeshTri().refined(1)
    flipped = skfem.MeshTri(mesh.p, mesh.t[[0, 2, 1]])            # every triangle clockwise
    a = su.ParametricModel.from_forms(skfem.Basis(mesh, skfem.ElementTriP1()), stiffness=k, parameters={"E": 1.0})
    b = su.ParametricModel.from_forms(skfem.Basis(flipped, skfem.ElementTriP1()), stiffness=k, parameters={"E": 1.0})
    assert abs(a.K() - b.K()).max() < 1e-14


def test_form_giving_nan_names_the_elements():
    basis = skfem.Basis(skfem.MeshTri().refined(1), skfem.ElementTriP1())
    k = skfem.BilinearForm(lambda u, v, w: w.E / (1 - w.nu) * dot(grad(u), grad(v)))
    nu = np.full(basis.mesh.nelements, 0.3)
    nu[[3, 6]] = 1.0
    with np.errstate(divide="ignore", invalid="ignore"), \
            pytest.raises(ValueError, match=r"NaN or inf element matrices in 2 elements \[3, 6\]"):
        su.ParametricModel.from_forms(basis, stiffness=k, parameters={"E": 1.0, "nu": nu})   # seen by the probe
    basis = skfem.Basis(skfem.MeshTri().refined(4), skfem.ElementTriP1())
    nu = np.full(basis.mesh.nelements, 0.3)
    nu[[101, 200]] = 1.0                                            # not among the probe elements
    model = su.ParametricModel.from_forms(basis, stiffness=k, parameters={"E": 1.0, "nu": nu})
    with np.errstate(divide="ignore", invalid="ignore"), \
            pytest.raises(ValueError, match=r"NaN or inf element matrices in 2 elements \[101, 200\]"):
        model.K()


# ------------------------------------------------------------------ units
def test_units_given_are_shown_none_invented():
    basis = skfem.Basis(skfem.MeshTri().refined(1), skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    kw = {"stiffness": k, "mass": m, "parameters": {"E": 210e9, "rho": 7850.0}}
    plain = su.ParametricModel.from_forms(basis, **kw)
    assert plain.units is None and plain.summary()["units"] is None and "units" not in repr(plain)
    si = su.ParametricModel.from_forms(basis, units="SI", **kw)
    assert si.units == {"length": "m", "force": "N", "mass": "kg", "time": "s"}
    assert si.meta["units"] == ("N", "m") and "force N" in repr(si)
    json.dumps(si.summary())
    part = su.ParametricModel.from_forms(basis, units={"length": "mm"}, **kw)
    assert part.units == {"length": "mm"} and "units" not in part.meta
    derived = su.ParametricModel.from_forms(basis, units={"length": "m", "mass": "kg", "time": "s"}, **kw)
    assert derived.units["force"] == "kg m/s^2"
    assert su.ParametricModel.from_forms(basis, units="n-mm-s", **kw).units["mass"] == "t"
    assert su.truss2d([[0, 0], [1, 0]], [[0, 1]], E=1.0, A=1.0, rho=1.0).units is None
    for bad, match in (("furlongs", "unknown unit system"), ({"lenght": "m"}, "unknown unit quantities"),
                       ({"length": ""}, "non-empty string"), (3, "system name or a mapping")):
        with pytest.raises(ValueError, match=match):
            su.ParametricModel.from_forms(basis, units=bad, **kw)


# ------------------------------------------------------------------ one sparsity pattern
def test_k_m_and_impedance_share_one_read_only_pattern():
    model, _basis, _k, _m, P = _model("vector-p2-tri", fixed_dofs=None)
    K, M = model.K(), model.M()
    Z = model.impedance(2.5)
    for X in (K, M, Z):
        assert X.format == "csc" and X.has_canonical_format and not X.indices.flags.writeable
        assert np.shares_memory(X.indices, K.indices) and np.shares_memory(X.indptr, K.indptr)
    assert abs(Z - (K - 2.5 * M)).max() == 0
    m2 = model.with_parameters(E=2 * P["E"])
    assert np.shares_memory(m2.K().indices, K.indices)
    assert abs(m2.K() - 2 * K).max() <= 1e-14 * abs(K).max()


def test_groups_added_later_extend_the_pattern():
    model, basis, _k, _m, _P = _model("p2")
    model.K()
    spring = su.spring_group("s", [3], k=5.0)                    # a diagonal entry: already in the pattern
    a = model.with_group(spring)
    assert np.shares_memory(a.K().indices, model.K().indices)
    far = [0, basis.N - 1]                                        # two DOF no element couples
    new = su.TermGroup(name="link", dofs=np.array([far]), params={"c": np.ones(1)},
                       K_terms=(su.Term(lambda v: v["c"], {"c": lambda v: np.ones(1)},
                                        np.array([[[1.0, -1.0], [-1.0, 1.0]]])),))
    b = a.with_group(new)
    ref = sp.coo_matrix(model.K())
    Kb = b.K().toarray()
    Kref = ref.toarray()
    Kref[3, 3] += 5.0
    Kref[np.ix_(far, far)] += [[1.0, -1.0], [-1.0, 1.0]]
    np.testing.assert_allclose(Kb, Kref, rtol=0, atol=1e-14 * np.abs(Kref).max())
    assert b.K().nnz == model.K().nnz + 2


def test_released_support_rebuilds_the_pattern():
    model, basis, k, m, P = _model("morley", fixed_dofs=None)
    fixed = basis.get_dofs(lambda x: x[0] < 1e-12).all()
    clamped = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters=P, fixed_dofs=fixed)
    clamped.K()
    j = int(fixed[0])
    freed = clamped.with_released([j])
    free = np.flatnonzero(~freed.fixed)
    ref = model.K()[free][:, free]
    assert abs(freed.K() - ref).max() <= 1e-14 * abs(ref).max()


# ------------------------------------------------------------------ update, discover, report
def _morley_case():
    """A Kirchhoff plate as in scikit-fem's plate-bending example (Morley, d = 0.1, nu = 0.3), a
    cantilever clamped at x = 0, E -40 % in a disc; deflection sensors at random vertices."""
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 1, 5))
    basis = skfem.Basis(mesh, skfem.ElementTriMorley())
    d, nu = 0.1, 0.3

    @skfem.BilinearForm
    def k(u, v, w):
        def C(T):
            return w.E / (1 + nu) * (T + nu / (1 - nu) * eye(trace(T), 2))
        return d ** 3 / 12.0 * ddot(C(dd(u)), dd(v))

    @skfem.BilinearForm
    def m(u, v, w):
        return w.rho * d * u * v

    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all(),
                                          units="SI")
    c = model.points[model.cells].mean(axis=1)
    patch = np.flatnonzero(np.linalg.norm(c - [0.5, 0.5], axis=1) < 0.3)
    verts = np.flatnonzero(mesh.p[0] > 0)
    sensors = [(int(v), "uz") for v in np.random.default_rng(0).choice(verts, 14, replace=False)]
    return model, patch, sensors


def _p2_block_case():
    """A P2 tetrahedral cantilever block 4 x 1 x 0.6 (one cell across), E -40 % in 3 tets."""
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 4, 5), np.linspace(0, 1, 2), np.linspace(0, 0.6, 2))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP2()))

    @skfem.BilinearForm
    def k(u, v, w):
        eps = sym_grad(u)
        return w.E / 1.3 * (ddot(eps, sym_grad(v)) + 0.3 / 0.4 * trace(eps) * trace(sym_grad(v)))

    @skfem.BilinearForm
    def m(u, v, w):
        return w.rho * dot(u, v)

    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = model.points[model.cells].mean(axis=1)
    patch = np.argsort(np.linalg.norm(c - [1.0, 0.5, 0.3], axis=1))[:3]
    top = np.flatnonzero(np.isclose(mesh.p[2], 0.6) & (mesh.p[0] > 0))
    sensors = [(int(v), d) for v in top for d in ("ux", "uy", "uz")]
    return model, patch, sensors


CASES = {"morley": _morley_case, "p2-tet": _p2_block_case}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    model, patch, sensors = CASES[request.param]()
    E = model.parameters["E"].copy()
    E[patch] *= 0.6
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(5), dofs=sensors)
    return request.param, model, patch, data


@pytest.mark.slow
def test_update_discover_report_on_higher_order_and_non_nodal_bases(case, tmp_path):
    name, model, patch, data = case
    res = su.update(model, data, ["E"])
    s = res.summary()
    ch = res.changes["E"]
    assert s["units"] == (model.units if name == "morley" else None)         # SI for the plate, none invented
    assert s["max_frequency_error_after"] < 0.1 * s["max_frequency_error_before"]
    assert np.abs(ch[patch]).sum() > 0.5 * np.abs(ch).sum()          # the change is found in the patch
    rep = su.discover(model, data)
    assert rep.effect is not None and rep.effect.kind in ("regional_stiffness_change", "stiffness_change")
    assert set(patch) & set(rep.effect.location)
    for r, out in ((res, tmp_path / "update"), (rep, tmp_path / "discover")):
        su.report(r, out)
        summary = json.loads((out / "summary.json").read_text())
        assert (out / "index.html").is_file() and "frequency_error_after" in json.dumps(summary)


def test_model_without_the_basis_functions_gives_the_same_matrices(monkeypatch):
    """keep_basis=False: the model holds a BasisSpec; later evaluations (a nonlinear derivative,
    changed elements, a whole new evaluation) run on sub-bases in chunks and agree to round-off."""
    import skfem_update.model.parametric as model_mod
    from skfem_update.model.bases import BasisSpec

    monkeypatch.setattr(model_mod, "EVALUATION_CHUNK", 7)          # several chunks on this small mesh
    ref, basis, k, m, P = _model("morley")
    light = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters=P, keep_basis=False)
    g = light.groups[0]
    assert isinstance(g.basis, BasisSpec) and {"K", "M"} <= set(g._cache)
    for X, Y in ((light.K(), ref.K()), (light.M(), ref.M())):
        assert abs(X - Y).max() <= 1e-14 * abs(Y).max()
    np.testing.assert_allclose(light.sensitivities("nu", "K"), ref.sensitivities("nu", "K"), rtol=1e-12,
                               atol=1e-14 * np.abs(ref.sensitivities("nu", "K")).max())
    nu = P["nu"].copy()
    nu[:] = 0.2                                                   # every element changed: evaluated again
    a, b = light.with_parameters(nu=nu), ref.with_parameters(nu=nu)
    assert abs(a.K() - b.K()).max() <= 1e-14 * abs(b.K()).max()
    assert abs(g.basis.full().dx - basis.dx).max() == 0


def test_shifted_matrices_keep_the_pattern_and_equal_scipys():
    from skfem_update.linalg.pattern import combine

    model, *_ = _model("vector-p2-tri", fixed_dofs=None)
    K, M = model.K(), model.M()
    Z = combine(K, M, 1.0, -3.0)
    assert np.shares_memory(Z.indices, K.indices) and abs(Z - (K - 3.0 * M)).max() == 0
    other = sp.csc_matrix(M.toarray())                            # its own pattern: SciPy's sum
    assert abs(combine(K, other, 1.0, -3.0) - (K - 3.0 * M)).max() < 1e-14 * abs(K).max()
