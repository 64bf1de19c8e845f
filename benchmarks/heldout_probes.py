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


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "joints"
    s = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    {"joints": lambda: joints(s), "frame-mass": lambda: two_member("frame", s),
     "truss-mass": lambda: two_member("truss", s), "space-frame": lambda: space_frame_cases(s)}[what]()
