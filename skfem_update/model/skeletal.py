"""Skeletal structures: 2D trusses, 2D and 3D Euler-Bernoulli frames.

Local 1D member matrices come from scikit-fem forms (``ElementLineP1`` for axial and
torsion, ``ElementLineHermite`` for bending, DOF ``[w1, w1', w2, w2']``) assembled on
disjoint per-member segments of length L, then rotated to global axes by direction
cosines and scattered. Each element matrix is a sum of coefficient x base matrix
(paper, Appendix A): alpha = EA/L, beta = EI, gamma = E A^2 / (4 pi L (1 + nu)),
m_v = rho A L / 2, m_theta = rho A L^3 / 24, with exact derivatives of the
coefficients, so the torsion term (nonlinear in A) has exact sensitivities too.

Node i, DOF name d has full index ``i * ndpn + k(d)``.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .parametric import DOF_NAMES, ParametricModel, Term, TermGroup, _check_values

__all__ = ["truss2d", "frame2d", "frame3d", "unit_member_matrices", "spring_group", "mass_group",
           "with_joint_release"]


def unit_member_matrices(L: np.ndarray) -> dict:
    """Local 1D matrices of members of lengths ``L`` from scikit-fem, unit properties.

    Returns a dict of arrays: ``"p1_k"`` (ne, 2, 2) = int u' v' dx, ``"p1_m"`` = int u v dx,
    ``"h_k"`` (ne, 4, 4) = int w'' v'' dx, ``"h_m"`` = int w v dx (Hermite DOF w1, w1', w2, w2').

    Examples
    --------
    >>> import numpy as np
    >>> mats = unit_member_matrices(np.array([2.0]))
    >>> mats["p1_k"][0]
    array([[ 0.5, -0.5],
           [-0.5,  0.5]])
    >>> round(float(mats["h_k"][0, 0, 0]), 12)     # 12 EI / L^3
    1.5
    """
    from skfem import Basis, BilinearForm, ElementLineHermite, ElementLineP1, MeshLine1
    from skfem.helpers import dd, grad

    L = np.asarray(L, dtype=float)
    ne = L.size
    # one segment [0, L_e] per member with its own two nodes (coincident points are fine for
    # element-level integration), so that no two members share a node. All segments start at
    # the origin: Hermite matrices of segments placed far from it lose digits (~1e-8 relative
    # at x ~ 1e3, L ~ 10).
    starts = np.zeros(ne)
    p = np.empty(2 * ne)
    p[0::2] = starts
    p[1::2] = starts + L
    t = np.vstack([np.arange(0, 2 * ne, 2), np.arange(1, 2 * ne, 2)])
    mesh = MeshLine1(p[None, :], t)

    @BilinearForm
    def stiff1(u, v, w):
        return grad(u)[0] * grad(v)[0]

    @BilinearForm
    def mass1(u, v, w):
        return u * v

    @BilinearForm
    def stiffh(u, v, w):
        return dd(u)[0, 0] * dd(v)[0, 0]

    b1 = Basis(mesh, ElementLineP1(), intorder=4)
    bh = Basis(mesh, ElementLineHermite(), intorder=8)
    return {
        "p1_k": stiff1.elemental(b1).tolocal(),
        "p1_m": mass1.elemental(b1).tolocal(),
        "h_k": stiffh.elemental(bh).tolocal(),
        "h_m": mass1.elemental(bh).tolocal(),
    }


def _embed(ne, nloc, blocks):
    """Sum of 1D matrices placed at local index lists with signs: [(mat (ne,a,a), idx, sign)]."""
    out = np.zeros((ne, nloc, nloc))
    for mat, idx, sign in blocks:
        S = np.asarray(sign, dtype=float)
        out[:, np.ix_(idx, idx)[0], np.ix_(idx, idx)[1]] += mat * S[None, :, None] * S[None, None, :]
    return out


def _rotate(base, T):
    """T^T base T for per-element transformations T (ne, nloc, nloc)."""
    return np.einsum("eji,ejk,ekl->eil", T, base, T)


def _check_geometry(nodes, members, dim):
    X = np.asarray(nodes, dtype=float)
    if X.ndim != 2 or X.shape[1] != dim:
        raise ValueError(f"nodes must have shape (nnodes, {dim}), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("node coordinates contain NaN or inf")
    e = np.asarray(members)
    if e.ndim != 2 or e.shape[1] != 2 or e.shape[0] == 0:
        raise ValueError(f"members must have shape (nmembers, 2), got {e.shape}")
    if not (np.issubdtype(e.dtype, np.integer) or np.issubdtype(e.dtype, np.floating)):
        raise ValueError(f"members must hold integer node indices, got dtype {e.dtype}")
    if not np.issubdtype(e.dtype, np.integer):
        if not np.all(e == np.round(e)):
            raise ValueError("members must hold integer node indices")
        e = e.astype(np.int64)
    bad = np.flatnonzero((e < 0).any(axis=1) | (e >= X.shape[0]).any(axis=1))
    if bad.size:
        raise ValueError(f"members {bad.tolist()[:10]} refer to missing nodes (nodes are 0..{X.shape[0] - 1})")
    d = X[e[:, 1]] - X[e[:, 0]]
    L = np.linalg.norm(d, axis=1)
    zero = np.flatnonzero(L <= 1e-12 * max(1.0, float(np.max(np.abs(X)))))
    if zero.size:
        raise ValueError(f"members {zero.tolist()[:10]} have zero length")
    return X, e.astype(np.int64), d, L


def _node_index(v, what="fixed"):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer, float, np.floating)) \
            or float(v) != int(v):
        raise ValueError(f"{what} entries must be node indices or (node, dof_name) pairs, got {v!r}")
    return int(v)


def _fixed_mask(fixed, nnodes, names):
    ndpn = len(names)
    mask = np.zeros(nnodes * ndpn, dtype=bool)
    if fixed is not None and (isinstance(fixed, (str, int, float, np.number))
                              or (isinstance(fixed, np.ndarray) and fixed.ndim == 0)):
        raise ValueError(f"fixed must be a list of node indices or (node, dof_name) pairs, got {fixed!r}")
    for f in ([] if fixed is None else fixed):
        if isinstance(f, (tuple, list)):
            if len(f) != 2:
                raise ValueError(f"a fixed DOF must be (node, dof_name), got {f!r}")
            node, nm = _node_index(f[0]), f[1]
            if nm not in names:
                raise ValueError(f"unknown DOF name {nm!r} in fixed; this model has {list(names)}")
            ks = [names.index(nm)]
        else:
            node = _node_index(f)
            ks = range(ndpn)
        if not 0 <= node < nnodes:
            raise ValueError(f"fixed refers to unknown node {node} (nodes are 0..{nnodes - 1})")
        for k in ks:
            mask[node * ndpn + k] = True
    return mask


def _model(name, X, e, names, K_terms, M_terms, params, fixed, meta):
    nn = X.shape[0]
    ndpn = len(names)
    loc = np.arange(ndpn)
    dofs = np.hstack([e[:, [0]] * ndpn + loc, e[:, [1]] * ndpn + loc])
    g = TermGroup(name=name, dofs=dofs, params=params, K_terms=tuple(K_terms), M_terms=tuple(M_terms))
    table = np.arange(nn * ndpn, dtype=np.int64).reshape(nn, ndpn)
    return ParametricModel(groups=(g,), ndofs_full=nn * ndpn, fixed=_fixed_mask(fixed, nn, names),
                           dof_table=table, dof_names=names, points=X, cells=e, cell_type="line",
                           meta=meta)


def _props(ne, **kw):
    return {k: _check_values(k, v, ne) for k, v in kw.items()}


def _mass_kind(mass):
    if mass not in ("lumped", "consistent"):
        raise ValueError(f"mass must be 'lumped' or 'consistent', got {mass!r}")
    return mass


def truss2d(nodes: ArrayLike, members: ArrayLike, E: ArrayLike, A: ArrayLike, rho: ArrayLike, mass: str = "lumped",
            fixed: Iterable[int | tuple[int, str]] | None = None) -> ParametricModel:
    """A planar pin-jointed truss. Parameters ``"E"``, ``"A"`` (K and M), ``"rho"`` (M).

    Parameters
    ----------
    nodes : (nnodes, 2) coordinates
    members : (nmembers, 2) node indices; element e is row e
    E, A, rho : scalar or one value per member
    mass : "lumped" (Eq. A4: rho A L / 2 per translational DOF) or "consistent"
    fixed : node indices (all DOF) or (node, "ux"/"uy") pairs

    Examples
    --------
    >>> import skfem_update as su
    >>> m = su.truss2d([[0, 0], [1, 0], [0, 1]], [[0, 1], [1, 2], [2, 0]], E=1.0, A=1.0, rho=1.0)
    >>> f, V = m.modes(4)
    >>> int((f < 1e-6).sum())          # a free-free planar truss has 3 rigid-body modes
    3
    """
    X, e, d, L = _check_geometry(nodes, members, 2)
    ne = e.shape[0]
    params = _props(ne, E=E, A=A, rho=rho)
    mass = _mass_kind(mass)
    c, s = d[:, 0] / L, d[:, 1] / L
    u = unit_member_matrices(L)
    T = np.zeros((ne, 2, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 2], T[:, 1, 3] = c, s, c, s
    Kax = np.einsum("eji,ejk,ekl->eil", T, u["p1_k"], T)
    if mass == "lumped":
        Mb = (L / 2)[:, None, None] * np.eye(4)[None]
    else:
        Mb = np.einsum("eab,ij->eaibj", u["p1_m"], np.eye(2)).reshape(ne, 4, 4)
    K_terms = [Term(coef=lambda p: p["E"] * p["A"], dcoef={"E": lambda p: p["A"], "A": lambda p: p["E"]},
                    base=Kax)]
    M_terms = [Term(coef=lambda p: p["rho"] * p["A"], dcoef={"rho": lambda p: p["A"], "A": lambda p: p["rho"]},
                    base=Mb)]
    return _model("members", X, e, ("ux", "uy"), K_terms, M_terms, params, fixed,
                  {"kind": "truss2d", "mass": mass, "lengths": L})


def frame2d(nodes: ArrayLike, members: ArrayLike, E: ArrayLike, A: ArrayLike, I: ArrayLike,  # noqa: E741
            rho: ArrayLike, mass: str = "lumped",
            fixed: Iterable[int | tuple[int, str]] | None = None) -> ParametricModel:
    """A planar frame of Euler-Bernoulli beams; DOF ``ux, uy, rz``.

    Parameters ``"E"`` (K), ``"A"`` (K via EA, M via rho A), ``"I"`` (K), ``"rho"`` (M).
    Lumped mass per Eq. (A4) (rho A L / 2 translational, rho A L^3 / 24 rotational) or consistent
    (P1 axial, Hermite bending mass).

    Examples
    --------
    >>> import numpy as np, skfem_update as su
    >>> x = np.linspace(0, 1, 11)
    >>> nodes = np.c_[x, 0 * x]
    >>> members = np.c_[np.arange(10), np.arange(1, 11)]
    >>> m = su.frame2d(nodes, members, E=100.0, A=1.0, I=0.01, rho=1.0, mass="consistent", fixed=[0])
    >>> f, _ = m.modes(1)           # first bending mode (the axial one is at 2 pi f = 15.7)
    >>> round(float(2 * np.pi * f[0]), 3)      # 1.875^2 sqrt(EI / (rho A L^4))
    3.516
    """
    X, e, d, L = _check_geometry(nodes, members, 2)
    ne = e.shape[0]
    params = _props(ne, E=E, A=A, I=I, rho=rho)
    mass = _mass_kind(mass)
    c, s = d[:, 0] / L, d[:, 1] / L
    u = unit_member_matrices(L)
    T = np.zeros((ne, 6, 6))
    for o in (0, 3):
        T[:, o, o], T[:, o, o + 1] = c, s
        T[:, o + 1, o], T[:, o + 1, o + 1] = -s, c
        T[:, o + 2, o + 2] = 1.0
    ax, bd = [0, 3], [1, 2, 4, 5]
    Kax = _rotate(_embed(ne, 6, [(u["p1_k"], ax, [1, 1])]), T)
    Kb = _rotate(_embed(ne, 6, [(u["h_k"], bd, [1, 1, 1, 1])]), T)
    if mass == "lumped":
        dg = np.stack([L / 2, L / 2, L ** 3 / 24, L / 2, L / 2, L ** 3 / 24], axis=1)
        Mb = np.einsum("ea,ab->eab", dg, np.eye(6))
    else:
        Mb = _rotate(_embed(ne, 6, [(u["p1_m"], ax, [1, 1]), (u["h_m"], bd, [1, 1, 1, 1])]), T)
    K_terms = [
        Term(coef=lambda p: p["E"] * p["A"], dcoef={"E": lambda p: p["A"], "A": lambda p: p["E"]}, base=Kax),
        Term(coef=lambda p: p["E"] * p["I"], dcoef={"E": lambda p: p["I"], "I": lambda p: p["E"]}, base=Kb),
    ]
    M_terms = [Term(coef=lambda p: p["rho"] * p["A"], dcoef={"rho": lambda p: p["A"], "A": lambda p: p["rho"]},
                    base=Mb)]
    return _model("members", X, e, ("ux", "uy", "rz"), K_terms, M_terms, params, fixed,
                  {"kind": "frame2d", "mass": mass, "lengths": L})


def _frame3d_axes(d, L, orientation):
    x = d / L[:, None]
    ne = x.shape[0]
    if orientation is None:
        ref = np.tile([0.0, 0.0, 1.0], (ne, 1))
        vert = np.abs(x[:, 2]) > 0.99
        ref[vert] = [0.0, 1.0, 0.0]
    else:
        ref = np.asarray(orientation, dtype=float)
        if ref.shape not in ((3,), (ne, 3)):
            raise ValueError(f"orientation must be a 3-vector or one per member ({ne}, 3), got shape {ref.shape}")
        if not np.all(np.isfinite(ref)):
            raise ValueError("orientation contains NaN or inf")
        ref = np.broadcast_to(ref, (ne, 3)).copy()
    z = ref - np.einsum("ei,ei->e", ref, x)[:, None] * x
    nz = np.linalg.norm(z, axis=1)
    if np.any(nz < 1e-8):
        raise ValueError(f"orientation vector is parallel to members {np.flatnonzero(nz < 1e-8).tolist()[:10]}")
    z = z / nz[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)   # rows: local axes in global components


def frame3d(nodes: ArrayLike, members: ArrayLike, E: ArrayLike, A: ArrayLike, Iy: ArrayLike, Iz: ArrayLike,
            nu: ArrayLike, rho: ArrayLike, mass: str = "lumped", fixed: Iterable[int | tuple[int, str]] | None = None,
            orientation: ArrayLike | None = None) -> ParametricModel:
    """A space frame of Euler-Bernoulli beams; DOF ``ux, uy, uz, rx, ry, rz``.

    Torsion per Appendix A: ``gamma = E A^2 / (4 pi L (1 + nu))`` (GJ of a solid circular
    section), a nonlinear function of A whose derivative is exact. Parameters
    ``"E", "A", "Iy", "Iz", "nu", "rho"``. ``orientation``: a vector in the local x-z plane
    (default global z, or global y for members along z). Bending about local z uses Iz
    (deflection v, rotation rz = dv/dx); about local y uses Iy (deflection w, ry = -dw/dx).
    Consistent mass adds the torsional inertia rho (Iy + Iz) L / 3 (P1).
    ``model.meta["orientation"]`` holds each member's local z axis (a valid ``orientation``
    argument that rebuilds the same model).
    """
    X, e, d, L = _check_geometry(nodes, members, 3)
    ne = e.shape[0]
    params = _props(ne, E=E, A=A, Iy=Iy, Iz=Iz, nu=nu, rho=rho)
    mass = _mass_kind(mass)
    R = _frame3d_axes(d, L, orientation)
    T = np.zeros((ne, 12, 12))
    for o in (0, 3, 6, 9):
        T[:, o:o + 3, o:o + 3] = R
    u = unit_member_matrices(L)
    ax, tor = [0, 6], [3, 9]
    bz, by = [1, 5, 7, 11], [2, 4, 8, 10]
    sy = [1, -1, 1, -1]                          # theta_y = -dw/dx
    Kax = _rotate(_embed(ne, 12, [(u["p1_k"], ax, [1, 1])]), T)
    Kt = _rotate(_embed(ne, 12, [(u["p1_k"], tor, [1, 1])]), T)
    Kbz = _rotate(_embed(ne, 12, [(u["h_k"], bz, [1, 1, 1, 1])]), T)
    Kby = _rotate(_embed(ne, 12, [(u["h_k"], by, sy)]), T)
    fourpi = 4.0 * np.pi
    K_terms = [
        Term(coef=lambda p: p["E"] * p["A"], dcoef={"E": lambda p: p["A"], "A": lambda p: p["E"]}, base=Kax),
        Term(coef=lambda p: p["E"] * p["A"] ** 2 / (fourpi * (1 + p["nu"])),
             dcoef={"E": lambda p: p["A"] ** 2 / (fourpi * (1 + p["nu"])),
                    "A": lambda p: 2 * p["E"] * p["A"] / (fourpi * (1 + p["nu"])),
                    "nu": lambda p: -p["E"] * p["A"] ** 2 / (fourpi * (1 + p["nu"]) ** 2)}, base=Kt),
        Term(coef=lambda p: p["E"] * p["Iz"], dcoef={"E": lambda p: p["Iz"], "Iz": lambda p: p["E"]}, base=Kbz),
        Term(coef=lambda p: p["E"] * p["Iy"], dcoef={"E": lambda p: p["Iy"], "Iy": lambda p: p["E"]}, base=Kby),
    ]
    if mass == "lumped":
        dg = np.concatenate([np.repeat((L / 2)[:, None], 3, 1), np.repeat((L ** 3 / 24)[:, None], 3, 1)] * 2, 1)
        Mb = np.einsum("ea,ab->eab", dg, np.eye(12))
        M_terms = [Term(coef=lambda p: p["rho"] * p["A"],
                        dcoef={"rho": lambda p: p["A"], "A": lambda p: p["rho"]}, base=Mb)]
    else:
        Mb = _rotate(_embed(ne, 12, [(u["p1_m"], ax, [1, 1]), (u["h_m"], bz, [1, 1, 1, 1]),
                                     (u["h_m"], by, sy)]), T)
        Mt = _rotate(_embed(ne, 12, [(u["p1_m"], tor, [1, 1])]), T)
        M_terms = [Term(coef=lambda p: p["rho"] * p["A"],
                        dcoef={"rho": lambda p: p["A"], "A": lambda p: p["rho"]}, base=Mb),
                   Term(coef=lambda p: p["rho"] * (p["Iy"] + p["Iz"]),
                        dcoef={"rho": lambda p: p["Iy"] + p["Iz"], "Iy": lambda p: p["rho"],
                               "Iz": lambda p: p["rho"]}, base=Mt)]
    return _model("members", X, e, DOF_NAMES, K_terms, M_terms, params, fixed,
                  {"kind": "frame3d", "mass": mass, "lengths": L, "orientation": R[:, 2].copy()})


def spring_group(name: str, full_dofs: Sequence[int], k: ArrayLike, param: str | None = None,
                 pairs: Sequence[tuple] | None = None) -> TermGroup:
    """Grounded springs at full DOF (or two-DOF springs between ``pairs``), parameter ``param``.

    The parameter (default ``"k_" + name``) is the spring stiffness, entering K only.
    """
    param = param or f"k_{name}"
    if pairs is not None:
        dofs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        base = np.tile(np.array([[1.0, -1.0], [-1.0, 1.0]]), (dofs.shape[0], 1, 1))
    else:
        dofs = np.asarray(full_dofs, dtype=np.int64).reshape(-1, 1)
        base = np.ones((dofs.shape[0], 1, 1))
    return TermGroup(name=name, dofs=dofs, params={param: k},
                     K_terms=(Term(coef=lambda p: p[param], dcoef={param: lambda p: np.ones_like(p[param])},
                                   base=base),))


def mass_group(name: str, full_dofs: Sequence[Sequence[int]], m: ArrayLike, param: str | None = None) -> TermGroup:
    """Lumped point masses: each row of ``full_dofs`` lists the translational DOF of one mass."""
    param = param or f"m_{name}"
    dofs = np.atleast_2d(np.asarray(full_dofs, dtype=np.int64))
    base = np.tile(np.eye(dofs.shape[1]), (dofs.shape[0], 1, 1))
    return TermGroup(name=name, dofs=dofs, params={param: m},
                     M_terms=(Term(coef=lambda p: p[param], dcoef={param: lambda p: np.ones_like(p[param])},
                                   base=base),))


def with_joint_release(model: ParametricModel, node: int, element: int, k: float, param: str | None = None,
                       name: str = "joint") -> ParametricModel:
    """A new model in which member ``element`` is joined to ``node`` by rotational springs.

    The rotations of ``element``'s end at ``node`` become DOF of their own (a new node at the
    same place, with rotations only), connected to the node's rotations by springs of stiffness
    ``k`` (one parameter, default name ``"k_" + name``; ``k`` -> infinity gives the rigid joint,
    ``k`` = 0 a hinge). Translations stay continuous. The new DOF come after all existing ones,
    so every existing (node, dof) label keeps its full index.

    Parameters
    ----------
    model : ParametricModel
        A frame (:func:`frame2d` or :func:`frame3d`): main group of members with rotational DOF.
    node : int
        A node of ``element`` whose rotations are free in ``model``.
    element : int
        Row of the main group (0-based).
    k : float
        Rotational stiffness of each spring (moment per radian), > 0.
    param, name : str, optional

    Returns
    -------
    ParametricModel

    Examples
    --------
    >>> import numpy as np, skfem_update as su
    >>> x = np.linspace(0, 2, 3)
    >>> m = su.frame2d(np.c_[x, 0 * x], [[0, 1], [1, 2]], E=1.0, A=1.0, I=1.0, rho=1.0, fixed=[0])
    >>> h = with_joint_release(m, 1, 1, k=1e3)
    >>> h.ndofs - m.ndofs, h.nnodes - m.nnodes
    (1, 1)
    """
    rot = [i for i, d in enumerate(model.dof_names) if d.startswith("r")]
    if not rot:
        raise ValueError("a joint release needs rotational DOF (a frame model); this model has "
                         f"{list(model.dof_names)}")
    g = model.groups[0]
    if not 0 <= int(element) < g.nelements:
        raise ValueError(f"unknown element {element}: the main group has elements 0..{g.nelements - 1}")
    if not 0 <= int(node) < model.nnodes:
        raise ValueError(f"unknown node {node}: the model has nodes 0..{model.nnodes - 1}")
    old = model.dof_table[int(node), rot]
    if np.any(old < 0) or np.any(model.fixed[old]):
        raise ValueError(f"node {node} has fixed or missing rotations: nothing to release there")
    dofs = np.asarray(g.dofs).copy()
    where = [int(np.flatnonzero(dofs[int(element)] == j)[0]) if np.any(dofs[int(element)] == j) else -1
             for j in old]
    if min(where) < 0:
        raise ValueError(f"element {element} does not connect to node {node}")
    new = model.ndofs_full + np.arange(len(rot))
    dofs[int(element), where] = new
    table = np.vstack([model.dof_table, -np.ones((1, model.dof_table.shape[1]), dtype=np.int64)])
    table[-1, rot] = new
    pts = None if model.points is None else np.vstack([model.points, np.asarray(model.points)[int(node)]])
    meta = dict(model.meta or {})
    meta["joint_releases"] = tuple(meta.get("joint_releases", ())) + ((int(node), int(element), model.nnodes),)
    springs = spring_group(name, (), k=np.full(len(rot), float(k)) if np.ndim(k) == 0 else k,
                           param=param, pairs=list(zip(old.tolist(), new.tolist(), strict=False)))
    out = replace(model, groups=(replace(g, dofs=dofs),) + tuple(model.groups[1:]),
                  ndofs_full=model.ndofs_full + len(rot), fixed=np.r_[model.fixed, np.zeros(len(rot), bool)],
                  dof_table=table, points=pts, meta=meta)
    return out.with_group(springs)
