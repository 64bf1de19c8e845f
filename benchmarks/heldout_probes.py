"""Held-out probes: structures and effects the tests and examples do not build, through the default calls.

Each probe draws its cases from a seed, builds a separate truth model, and gives ``su.update`` or
``su.discover`` only the analytical model and the "measured" data. It prints one line per case
(status, right or not, CPU seconds) and a tally.

    python benchmarks/heldout_probes.py joints [seed]        semi-rigid joints on portal frames (discover)
    python benchmarks/heldout_probes.py frame-mass [seed]    E and rho of two portal members (update, mass=True)
    python benchmarks/heldout_probes.py truss-mass [seed]    E and rho of two truss members (update, mass=True)
    python benchmarks/heldout_probes.py space-frame [seed]   a 3D frame: E of two members (update) and four
                                                             effects (discover: mass, rotational and
                                                             translational base springs, a member's E)

Continua (scikit-fem meshes, <= 5e3 DOF; ``su.update(model, data, ["E"])`` or ``["rho"]``, scored by
the share of sum |change| inside the truth patch grown by one ring and the patch's mean change):

    python benchmarks/heldout_probes.py tri2 [seed]      P2 triangles clamped on two edges: stiffening,
                                                         a tiny patch, a corner patch, a mesh read by meshio
    python benchmarks/heldout_probes.py quad2 [seed]     Q2 quadrilaterals on rollers (uy fixed at y = 0, ux
                                                         at x = 0): soft patch, rho change, two patches
    python benchmarks/heldout_probes.py free [seed]      free-free P1 plate and Hex1 block: rigid-body modes
                                                         in the model, measured with and without them
    python benchmarks/heldout_probes.py square [seed]    D4-symmetric Q1 square clamped all round (repeated
                                                         pairs; the measured shapes any rotation in a pair)
    python benchmarks/heldout_probes.py tet2 [seed]      TetP2 block: a graded change, a patch along a whole
                                                         edge, a rho change
    python benchmarks/heldout_probes.py sensors [seed]   P1 plate: uy-only sensors, 4 sensors for 8 modes
    python benchmarks/heldout_probes.py discover-cont [seed]  su.discover on a P2 plate and a Hex1 block:
                                                         a lumped mass, an elastic edge, a soft patch, nothing

Every continuum case is scored right (located; any status but one contradicting the numbers),
honest (not located, status short of ``converged``) or WRONG (not located but ``converged``, a
crash other than a ValueError on bad input); a discovery is right when it names the true effect
alone (a patch: at least half of the named elements in the truth patch and half of the patch
named; nothing: "no missing effect"), WRONG when a wrong answer says ``converged`` or an effect is
named where there is none.

Noise: every case runs noise-free and with 1 % shape / 0.1-0.2 % frequency noise (standard
deviations given).
"""
import sys
import time
import warnings

import numpy as np

import skfem_update as su
from skfem_update.discovery.library import joint_sites
from skfem_update.model.skeletal import mass_group, spring_group, with_joint_release

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def portal(nb=3, ns=3, w=4.0, h=3.0):
    """An nb-bay, ns-storey plane frame, columns clamped at the ground."""
    x, y = np.meshgrid(np.arange(nb + 1) * w, np.arange(ns + 1) * h)
    nodes = np.c_[x.ravel(), y.ravel()]
    idx = np.arange((nb + 1) * (ns + 1)).reshape(ns + 1, nb + 1)
    members = []
    for j in range(1, ns + 1):
        members += [[idx[j - 1, i], idx[j, i]] for i in range(nb + 1)] + [[idx[j, i], idx[j, i + 1]] for i in range(nb)]
    return nodes, np.array(members), [int(i) for i in idx[0]]


def space_frame(nx=2, ny=2, nz=2, w=4.0, h=3.0):
    """A 3D frame of nx x ny bays and nz storeys, columns clamped at the ground."""
    idx, nodes = {}, []
    for k in range(nz + 1):
        for j in range(ny + 1):
            for i in range(nx + 1):
                idx[i, j, k] = len(nodes)
                nodes.append([i * w, j * w, k * h])
    members = []
    for k in range(1, nz + 1):
        for j in range(ny + 1):
            for i in range(nx + 1):
                members.append([idx[i, j, k - 1], idx[i, j, k]])
                if i < nx:
                    members.append([idx[i, j, k], idx[i + 1, j, k]])
                if j < ny:
                    members.append([idx[i, j, k], idx[i, j + 1, k]])
    return np.array(nodes, float), np.array(members), [idx[i, j, 0] for i in range(nx + 1) for j in range(ny + 1)]


def noisy(noise, seed, f=0.001):
    return dict(noise=0.01, frequency_noise=f, seed=seed) if noise else {}


def quiet(fn, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.process_time()
        out = fn(*a, **kw)
        return out, time.process_time() - t


def tally(rows):
    ok = sum(r[0] for r in rows)
    t = [r[1] for r in rows]
    print(f"right {ok}/{len(rows)}; CPU median {np.median(t):.2f} s, max {np.max(t):.1f} s", flush=True)


def first_effect(rep):
    return (rep.effects[0].kind, tuple(rep.effects[0].location)) if rep.effects else None


def joints(seed):
    rng, rows = np.random.default_rng(seed), []
    for nb, ns in [(2, 2), (3, 3), (4, 2), (2, 4)]:
        X, m, fixed = portal(nb, ns)
        model = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed)
        sites = list(joint_sites(model))
        dofs = su.place_sensors(model, 10, modes=range(6))
        for trial in range(3):
            node, e = (int(v) for v in sites[rng.integers(len(sites))])
            L = float(np.linalg.norm(np.diff(X[m[e]], axis=0)))
            k = 4 * E0 * I0 / L * 10 ** rng.uniform(-1.5, 0.5)
            truth = with_joint_release(model, node, e, k=k)
            for noise in (0, 1):
                data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **noisy(noise, trial, 0.002))
                rep, dt = quiet(su.discover, model, data)
                got = first_effect(rep)
                right = got == ("joint_flexibility", (node, e)) and len(rep.effects) == 1
                rows.append((right, dt))
                print(f"{nb}x{ns} portal, joint ({node}, {e}), k = {k * L / (4 * E0 * I0):.3f} x 4EI/L, noise {noise}: "
                      f"{rep.status:16s} right {right!s:5s} {got} {dt:.1f} s", flush=True)
    tally(rows)


def _two_member_update(kind, seed, noise):
    """E of one member x 0.5-0.8 and rho of another x 1.3-2.0; 10 sensors, 8 modes."""
    rng = np.random.default_rng(seed)
    if kind == "frame":
        X, m, fixed = portal()
        mk = lambda E, rho: su.frame2d(X, m, E=E, A=A0, I=I0, rho=rho, fixed=fixed)   # noqa: E731
    else:
        X = np.array([[i, 0.0] for i in range(7)] + [[i, 1.0] for i in range(7)])
        m = np.array([[i, i + 1] for i in range(6)] + [[7 + i, 8 + i] for i in range(6)]
                     + [[i, 7 + i] for i in range(7)] + [[i, 8 + i] for i in range(6)])
        fixed = [0, 7]
        mk = lambda E, rho: su.truss2d(X, m, E=E, A=1e-3, rho=rho, fixed=fixed)   # noqa: E731
    ne = len(m)
    Ea, ra = np.full(ne, E0), np.full(ne, RHO)
    bad = rng.choice(ne, 2, replace=False)
    Et, rt = Ea.copy(), ra.copy()
    Et[bad[0]] *= rng.uniform(0.5, 0.8)
    rt[bad[1]] *= rng.uniform(1.3, 2.0)
    free = [i for i in range(len(X)) if i not in fixed]
    nodes = rng.choice(free, 10, replace=False)
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in nodes]
    data = su.ModalData.from_model(mk(Et, rt), modes=range(8), dofs=dofs, **noisy(noise, seed))
    model = mk(Ea, ra)
    res, dt = quiet(su.update, model, data, parameters=["E", "rho"], mass=True)
    ce, cr = res.changes["E"], res.changes["rho"]
    te, tr = Et[bad[0]] / E0 - 1, rt[bad[1]] / RHO - 1
    # a member whose DOF are all fixed (the truss's vertical between its supports) is invisible: not scored
    seen = [k for k in range(ne) if np.any(model.full2free[model.groups[0].dofs[k]] >= 0)]
    other = max(np.max(np.abs(np.delete(ce, bad[0]))), np.max(np.abs(np.delete(cr, bad[1]))))
    tol = 1e-4 if not noise else 0.1
    e_right = abs(ce[bad[0]] - te) <= tol * abs(te) + 1e-6
    # a rho the data cannot place (e.g. two members whose only free end is one node) counts as right
    # when the status says so (not_identifiable, the tie named in res.status_reason)
    right = e_right and (res.status == "not_identifiable" or other <= 0.05 and (
        bad[1] not in seen or abs(cr[bad[1]] - tr) <= tol * abs(tr) + 1e-6))
    print(f"{kind} seed {seed:2d} noise {noise}: {res.method:15s} {res.status:16s} right {right!s:5s} "
          f"E{bad[0]} {ce[bad[0]]:+.3f} (truth {te:+.3f}), rho{bad[1]} {cr[bad[1]]:+.3f} (truth {tr:+.3f}), "
          f"largest other change {other:.3f}; {dt:.1f} s", flush=True)
    return right, dt


def two_member(kind, seed):
    rows = [_two_member_update(kind, s, noise) for noise in (0, 1) for s in range(seed, seed + 8)]
    tally(rows)


def space_frame_cases(seed):
    rng, rows = np.random.default_rng(seed), []
    X, m, fixed = space_frame()
    ne = len(m)
    mk = lambda E=E0: su.frame3d(X, m, E=E, A=A0, Iy=I0, Iz=6e-5, nu=0.3, rho=RHO, fixed=fixed)   # noqa: E731
    model = mk()
    free = [i for i in range(len(X)) if i not in fixed]
    for trial in range(3):                                     # update: E of two members
        bad = rng.choice(ne, 2, replace=False)
        E = np.full(ne, E0)
        E[bad] *= rng.uniform(0.5, 0.8, 2)
        nodes = rng.choice(free, 12, replace=False)
        dofs = [(int(n), str(rng.choice(["ux", "uy", "uz"]))) for n in nodes]
        for noise in (0, 1):
            data = su.ModalData.from_model(mk(E), modes=range(8), dofs=dofs, **noisy(noise, trial))
            res, dt = quiet(su.update, model, data, parameters=["E"])
            ch = res.changes["E"]
            right = set(np.argsort(-np.abs(ch))[:2]) == set(bad) and np.allclose(
                ch[bad], E[bad] / E0 - 1, rtol=1e-4 if not noise else 0.1)
            rows.append((right, dt))
            print(f"space frame update, E of {sorted(bad.tolist())}, noise {noise}: {res.method:15s} {res.status:16s} "
                  f"right {right!s:5s} {dt:.1f} s", flush=True)
    dofs = su.place_sensors(model, 14, modes=range(8))
    node, base = int(rng.choice(free)), int(rng.choice(fixed))
    e = int(rng.integers(ne))
    E = np.full(ne, E0)
    E[e] *= 0.5
    d = str(rng.choice(["rx", "ry"]))
    at_node = [[model.full_dof(node, c) for c in ("ux", "uy", "uz")]]
    cases = [("added_mass", (node,), model.with_group(mass_group("a", at_node, [500.0]))),
             ("support_spring", (base, d), model.with_released([(base, d)]).with_group(
                 spring_group("s", [model.full_dof(base, d)], k=2e6))),
             ("support_spring", (base, "uz"), model.with_released([(base, "uz")]).with_group(
                 spring_group("s", [model.full_dof(base, "uz")], k=5e7))),
             ("stiffness_change", (e,), mk(E))]
    for t, (kind, where, truth) in enumerate(cases):           # discover: four hidden effects
        for noise in (0, 1):
            data = su.ModalData.from_model(truth, modes=range(8), dofs=dofs, **noisy(noise, t, 0.002))
            rep, dt = quiet(su.discover, model, data)
            got = first_effect(rep)
            right = got == (kind, where) and len(rep.effects) == 1
            rows.append((right, dt))
            print(f"space frame discover, {kind} at {where}, noise {noise}: {rep.status:16s} right {right!s:5s} "
                  f"{got} {dt:.1f} s", flush=True)
    tally(rows)


# ------------------------------------------------------------------ continua (scikit-fem meshes)
def continuum(mesh, elem, fixed=None, nu=0.3):
    """Plane-stress (2D mesh) or solid (3D) elasticity on ``ElementVector(elem)``, E = rho = 1;
    ``fixed(basis)`` gives the fixed DOF (None: free-free)."""
    import skfem
    basis = skfem.Basis(mesh, skfem.ElementVector(elem))
    from skfem_update.model.forms import solid_forms
    k, m = (su.plane_stress_forms if mesh.dim() == 2 else solid_forms)(nu=nu)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=None if fixed is None else fixed(basis))


def on(basis, axis, value, comps=None):
    """DOF on the plane x_axis = value (all components, or ``comps`` such as ["u^2"])."""
    d = basis.get_dofs(lambda x: np.isclose(x[axis], value))
    return d.all() if comps is None else d.all(comps)


def centroids(model):
    return model.points[model.cells].mean(axis=1)


def nearest(model, centre, n):
    """The ``n`` elements whose centroids are nearest ``centre``."""
    return np.sort(np.argsort(np.linalg.norm(centroids(model) - centre, axis=1))[:n])


def free_sensors(model, n, rng, dirs=None):
    """``n`` random free translational DOF labels (``dirs``: allowed directions)."""
    labels = [lab for lab in model.dof_labels() if lab[1] in (dirs or model.dof_names)]
    return [labels[i] for i in sorted(rng.choice(len(labels), n, replace=False))]


def _located(model, ch, patch, change, noise):
    from skfem_update.methods.regions import share_inside
    from skfem_update.model.geometry import element_measures
    from skfem_update.methods.regions import grow
    share = share_inside(model, ch, patch, rings=1)
    w = element_measures(model)
    mean = float(np.sum(ch[patch] * w[patch]) / np.sum(w[patch]))
    near = grow(model, patch, 1)
    # noisy data may spread the change over the patch and its ring: the integrated change counts
    spread = float(np.sum(ch[near] * w[near]) / (change * np.sum(w[patch])))
    ok = 0.5 <= mean / change <= 1.5 or (noise and 0.5 <= spread <= 1.5)
    return share >= (0.5 if noise else 0.7) and ok, share, mean


def classify(located, status):
    if located:
        return "right"
    return "WRONG" if status == "converged" else "honest"


def update_case(label, model, truth, patch, change, param, modes, dofs, noise, seed, rows):
    """One update case: data from ``truth``, the default call on ``model``, scored on ``patch``."""
    data = su.ModalData.from_model(truth, modes=modes, dofs=dofs, **noisy(noise, seed))
    try:
        res, dt = quiet(su.update, model, data, parameters=[param], mass=param == "rho")
    except Exception as exc:                                   # noqa: BLE001 (a probe reports every failure)
        kind = "honest" if isinstance(exc, ValueError) else "WRONG"
        rows.append((kind, 0.0))
        print(f"{label}, noise {noise}: {kind} raised {type(exc).__name__}: {str(exc)[:160]}", flush=True)
        return
    located, share, mean = _located(model, res.changes[param], patch, change, noise)
    s = res.summary()
    kind = classify(located, res.status)
    rows.append((kind, dt))
    print(f"{label}, noise {noise}: {res.method:12s} {res.status:16s} {kind:6s} share {share:.2f}, patch mean "
          f"{mean:+.3f} (truth {change:+.3f}), max freq err {100 * s['max_frequency_error_before']:.3g} % -> "
          f"{100 * s['max_frequency_error_after']:.3g} %; {dt:.1f} s", flush=True)


def tally3(rows):
    kinds = [r[0] for r in rows]
    t = [r[1] for r in rows]
    print(f"n {len(rows)}: right {kinds.count('right')}, honest-not-right {kinds.count('honest')}, WRONG "
          f"{kinds.count('WRONG')}; CPU median {np.median(t):.2f} s, max {np.max(t):.1f} s", flush=True)


def changed(model, param, patch, factor):
    v = model.parameters[param].copy()
    v[patch] *= factor
    return model.with_parameters(**{param: v})


def _meshio_roundtrip(mesh):
    """The mesh written to a Gmsh file and read back by ``skfem.Mesh.load`` (meshio)."""
    import os
    import tempfile

    import skfem
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "plate.msh")
        mesh.save(path)
        return skfem.Mesh.load(path)


def tri2(seed):
    """P2 triangles, 2 x 1 plate clamped on x = 0 and y = 0 (ElementTriP2: ~2e3 DOF)."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 17), np.linspace(0, 1, 9))
    for trial, (what, read) in enumerate([("stiff", False), ("tiny", False), ("corner", True), ("stiff", True)]):
        msh = _meshio_roundtrip(mesh) if read else mesh
        model = continuum(msh, skfem.ElementTriP2(), lambda b: np.union1d(on(b, 0, 0.0), on(b, 1, 0.0)))
        c = centroids(model)
        if what == "corner":
            patch, f = nearest(model, np.array([2.0, 1.0]), 8), rng.uniform(0.4, 0.7)
        else:
            centre = np.array([rng.uniform(0.4, 1.6), rng.uniform(0.3, 0.7)])
            patch = nearest(model, centre, 4 if what == "tiny" else 12)
            f = rng.uniform(1.3, 1.8) if what == "stiff" else rng.uniform(0.4, 0.6)
        dofs = free_sensors(model, 30, rng)
        for noise in (0, 1):
            update_case(f"tri2 {what}{' (meshio)' if read else ''} {len(patch)} el. x {f:.2f} at "
                        f"({c[patch, 0].mean():.2f}, {c[patch, 1].mean():.2f})", model, changed(model, "E", patch, f),
                        patch, f - 1, "E", range(6), dofs, noise, trial, rows)
    tally3(rows)


def quad2(seed):
    """Q2 quadrilaterals, 3 x 1 plate on rollers (uy = 0 at y = 0, ux = 0 at x = 0)."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0, 3, 19), np.linspace(0, 1, 7))
    model = continuum(mesh, skfem.ElementQuad2(), lambda b: np.union1d(on(b, 1, 0.0, ["u^2"]), on(b, 0, 0.0, ["u^1"])))
    for trial, what in enumerate(["soft", "rho", "two", "rho"]):
        centre = np.array([rng.uniform(0.5, 2.5), rng.uniform(0.2, 0.8)])
        if what == "two":
            patch = np.union1d(nearest(model, np.array([0.6, 0.5]), 5), nearest(model, np.array([2.4, 0.5]), 5))
        else:
            patch = nearest(model, centre, 8)
        f = rng.uniform(1.3, 1.8) if what == "rho" else rng.uniform(0.4, 0.7)
        param = "rho" if what == "rho" else "E"
        dofs = free_sensors(model, 24, rng)
        for noise in (0, 1):
            update_case(f"quad2 {what} {len(patch)} el. {param} x {f:.2f}", model, changed(model, param, patch, f),
                        patch, f - 1, param, range(6), dofs, noise, trial, rows)
    tally3(rows)


def free(seed):
    """Free-free models: a P1 plate (3 rigid-body modes) and a Hex1 block (6)."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    plate = continuum(skfem.MeshTri.init_tensor(np.linspace(0, 2, 21), np.linspace(0, 1, 11)), skfem.ElementTriP1())
    block = continuum(skfem.MeshHex.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 0.6, 5),
                                                np.linspace(0, 0.4, 4)), skfem.ElementHex1())
    for trial, (model, nrb) in enumerate([(plate, 3), (plate, 3), (block, 6)]):
        lo, hi = model.points.min(axis=0), model.points.max(axis=0)
        patch = nearest(model, lo + rng.uniform(0.2, 0.8, lo.size) * (hi - lo), 6)
        f = rng.uniform(0.4, 0.7)
        dofs = free_sensors(model, 30, rng)
        for noise, with_rb in ((0, True), (0, False), (1, True), (1, False)):
            modes = range(0 if with_rb else nrb, nrb + 6)
            update_case(f"free-free {model.cell_type} {'with' if with_rb else 'without'} its {nrb} rigid modes, "
                        f"{len(patch)} el. x {f:.2f}", model, changed(model, "E", patch, f), patch, f - 1, "E", modes,
                        dofs, noise, trial, rows)
    tally3(rows)


def square(seed):
    """Q1 square 12 x 12 clamped all round: D4 symmetric, pairs of equal eigenvalues; the truth's
    patch splits them a little; the null case (truth = model) leaves them exactly repeated."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    x = np.linspace(0, 1, 13)
    model = continuum(skfem.MeshQuad.init_tensor(x, x), skfem.ElementQuad1(),
                      lambda b: b.get_dofs().all())
    f0, _ = model.modes(8)
    print("square: model frequencies", np.round(f0, 4).tolist(), flush=True)
    for trial in range(4):
        patch = nearest(model, rng.uniform(0.2, 0.8, 2), 6)
        f = rng.uniform(0.4, 0.7)
        dofs = free_sensors(model, 24, rng)
        for noise in (0, 1):
            update_case(f"square {len(patch)} el. x {f:.2f}", model, changed(model, "E", patch, f), patch, f - 1,
                        "E", range(8), dofs, noise, trial, rows)
    # null: truth = the model (exactly repeated pairs, the measured shapes a rotation within them)
    dofs = free_sensors(model, 24, rng)
    for noise in (0, 1):
        data = su.ModalData.from_model(model, modes=range(8), dofs=dofs, **noisy(noise, 9))
        res, dt = quiet(su.update, model, data, parameters=["E"])
        big = float(np.max(np.abs(res.changes["E"])))
        kind = "right" if big < (1e-6 if not noise else 0.05) else ("WRONG" if res.status == "converged" else "honest")
        rows.append((kind, dt))
        print(f"square null, noise {noise}: {res.method:12s} {res.status:16s} {kind:6s} largest change {big:.3g}; "
              f"{dt:.1f} s", flush=True)
    tally3(rows)


def tet2(seed):
    """TetP2 block 2 x 0.5 x 0.4 clamped at x = 0 (~3e3 DOF): graded change, a patch along a whole
    edge, a rho change."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 2, 9), np.linspace(0, 0.5, 3), np.linspace(0, 0.4, 3))
    model = continuum(mesh, skfem.ElementTetP2(), lambda b: on(b, 0, 0.0))
    c = centroids(model)
    print(f"tet2: {model.ndofs} DOF, {model.nelements} tets", flush=True)
    for trial, what in enumerate(["graded", "edge", "rho"]):
        if what == "edge":                    # the tets along the top front edge y = 0, z = 0.4
            patch = np.flatnonzero((c[:, 1] < 0.12) & (c[:, 2] > 0.28) & (c[:, 0] > 0.5))
        else:
            patch = nearest(model, np.array([rng.uniform(0.3, 1.2), 0.25, 0.2]), 24)
        f = rng.uniform(0.5, 0.7) if what != "rho" else rng.uniform(1.3, 1.8)
        param = "rho" if what == "rho" else "E"
        if what == "graded":                  # -20 % .. -60 % along x across the patch
            t = (c[patch, 0] - c[patch, 0].min()) / max(np.ptp(c[patch, 0]), 1e-12)
            v = model.parameters["E"].copy()
            v[patch] *= 0.8 - 0.4 * t
            truth, change = model.with_parameters(E=v), float(np.mean(v[patch]) - 1)
        else:
            truth, change = changed(model, param, patch, f), f - 1
        dofs = free_sensors(model, 30, rng)
        for noise in (0, 1):
            update_case(f"tet2 {what} {len(patch)} el. {param} {change:+.2f}", model, truth, patch, change, param,
                        range(6), dofs, noise, trial, rows)
    tally3(rows)


def sensors(seed):
    """P1 plate 2.5 x 1 clamped at x = 0: uy-only sensors, 4 sensors for 8 modes, 6 sensors for 10."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    model = continuum(skfem.MeshTri.init_tensor(np.linspace(0, 2.5, 26), np.linspace(0, 1, 9)), skfem.ElementTriP1(),
                      lambda b: on(b, 0, 0.0))
    for trial, (n, nm, dirs) in enumerate([(12, 6, ["uy"]), (4, 8, None), (6, 10, None), (8, 6, ["ux"])]):
        patch = nearest(model, np.array([rng.uniform(0.3, 2.0), rng.uniform(0.2, 0.8)]), 10)
        f = rng.uniform(0.4, 0.7)
        dofs = free_sensors(model, n, rng, dirs)
        for noise in (0, 1):
            update_case(f"sensors {n} {'+'.join(dirs or ['ux', 'uy'])} for {nm} modes, {len(patch)} el. x {f:.2f}",
                        model, changed(model, "E", patch, f), patch, f - 1, "E", range(nm), dofs, noise, trial, rows)
    tally3(rows)


def edge_springs(model, axis, value, k):
    """Truth: the clamped boundary x_axis = value released onto distributed springs of k per unit
    length / area in every direction (consistent: scikit-fem's facet assembly)."""
    import scipy.sparse as sp
    import skfem
    from skfem import BilinearForm
    from skfem.helpers import dot

    from skfem_update.model.parametric import Term, TermGroup
    basis = model.groups[0].basis
    mesh = basis.mesh
    fb = skfem.FacetBasis(mesh, basis.elem, facets=mesh.facets_satisfying(lambda x: np.isclose(x[axis], value)))
    Ks = sp.csr_matrix(BilinearForm(lambda u, v, w: dot(u, v)).assemble(fb))
    d = np.unique(Ks.nonzero()[0])
    where = {int(j): (int(n), model.dof_names[c]) for n, c in np.argwhere(model.dof_table >= 0)
             for j in [model.dof_table[n, c]]}
    labels = [where[int(i)] for i in d]
    released = model.with_released(labels)
    base = Ks[d][:, d].toarray()[None]
    group = TermGroup(name="edge", dofs=d[None, :], params={"k_edge": k},
                      K_terms=(Term(coef=lambda p: p["k_edge"], dcoef={"k_edge": lambda p: np.ones_like(p["k_edge"])},
                                    base=base),))
    return released.with_group(group)


def _discover_case(label, model, truth, expect, modes, dofs, noise, seed, rows):
    data = su.ModalData.from_model(truth, modes=modes, dofs=dofs, **noisy(noise, seed))
    try:
        rep, dt = quiet(su.discover, model, data)
    except Exception as exc:                                   # noqa: BLE001
        kind = "honest" if isinstance(exc, ValueError) else "WRONG"
        rows.append((kind, 0.0))
        print(f"{label}, noise {noise}: {kind} raised {type(exc).__name__}: {str(exc)[:160]}", flush=True)
        return
    got = [(e.kind, e.location) for e in rep.effects]
    right = expect(rep)
    # wrong: a wrong answer with status converged, or an effect named where there is none
    false_alarm = truth is model and bool(rep.effects)
    kind = "right" if right else ("WRONG" if rep.status == "converged" or false_alarm else "honest")
    rows.append((kind, dt))
    show = [(k, loc if len(loc) < 6 else f"{len(loc)} elements") for k, loc in got]
    print(f"{label}, noise {noise}: {rep.status:16s} {kind:6s} {show} chi2 {rep.chi2_before:.3g} -> "
          f"{rep.chi2_after:.3g} (crit {rep.chi2_critical:.3g}); {dt:.1f} s", flush=True)


def _names_patch(rep, patch):
    """Element stiffness effects only, their elements together at least half in ``patch`` and
    covering at least half of it (a patch named as two pieces counts)."""
    kinds = {"regional_stiffness_change", "stiffness_change"}
    if not rep.effects or any(e.kind not in kinds for e in rep.effects):
        return False
    named = {int(i) for e in rep.effects for i in e.location}
    return len(named & set(patch.tolist())) >= 0.5 * max(len(patch), len(named))


def discover_cont(seed):
    """su.discover on a P2 plate clamped on x = 0 and a Hex1 block clamped at x = 0."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    plate = continuum(skfem.MeshTri.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 0.6, 5)),
                      skfem.ElementTriP2(), lambda b: on(b, 0, 0.0))
    block = continuum(skfem.MeshHex.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 0.4, 3),
                                                np.linspace(0, 0.3, 3)), skfem.ElementHex1(), lambda b: on(b, 0, 0.0))
    for model in (plate, block):
        dim = model.points.shape[1]
        dofs = su.place_sensors(model, 20, modes=range(6))
        free_nodes = sorted({n for n, _ in model.dof_labels()})
        node = int(rng.choice(free_nodes))
        mtot = float(model.groups[0].basis.mesh.volume()) if hasattr(model.groups[0].basis.mesh, "volume") else 1.0
        mass = 0.05 * mtot
        at = [[model.full_dof(node, c) for c in model.dof_names[:dim]]]
        patch = nearest(model, np.r_[rng.uniform(0.3, 1.5), model.points.mean(axis=0)[1:]], 6)
        k_edge = 10 ** rng.uniform(0.5, 1.5)
        cases = [("mass", model.with_group(su.mass_group("m", at, [mass])),
                  lambda r, node=node: [(e.kind, e.location) for e in r.effects] == [("added_mass", (node,))]),
                 ("elastic edge", edge_springs(model, 0, 0.0, k_edge),
                  lambda r: len(r.effects) == 1 and r.effects[0].kind == "elastic_support"
                  and r.effects[0].location[0] == "x = 0"),
                 (f"soft patch {patch.tolist()}", changed(model, "E", patch, 0.5),
                  lambda r, patch=patch: _names_patch(r, patch)),
                 ("nothing", model, lambda r: not r.effects and r.agrees)]
        for t, (what, truth, expect) in enumerate(cases):
            for noise in (0, 1):
                _discover_case(f"discover {model.cell_type} {what}", model, truth, expect, range(6), dofs, noise, t,
                               rows)
    tally3(rows)


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "joints"
    s = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    {"joints": lambda: joints(s), "frame-mass": lambda: two_member("frame", s),
     "truss-mass": lambda: two_member("truss", s), "space-frame": lambda: space_frame_cases(s),
     "tri2": lambda: tri2(s), "quad2": lambda: quad2(s), "free": lambda: free(s), "square": lambda: square(s),
     "tet2": lambda: tet2(s), "sensors": lambda: sensors(s), "discover-cont": lambda: discover_cont(s)}[what]()
