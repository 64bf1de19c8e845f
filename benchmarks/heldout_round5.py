"""Held-out probes, round 5: classes the earlier rounds (``heldout_probes.py``) did not build.

Each case builds a separate truth model and gives the default call (``su.update(model, data,
parameters=[...])`` or ``su.discover(model, data)``) only the analytical model and the data,
noise-free and with 1 % shape / 0.1 % frequency noise (standard deviations given). One line per case,
a tally per class (right / honest / WRONG, the rule of ``docs/notes/probe8.md``).

    python benchmarks/heldout_round5.py mesh-scale [seed]   the same P1 plate and patch on 36..3,600 triangles
    python benchmarks/heldout_round5.py signs [seed]        a softer and a stiffer place at once (plate, portal)
    python benchmarks/heldout_round5.py support [seed]      damage at a support (portal column foot, truss
                                                            member at a pin, cantilever root element)
    python benchmarks/heldout_round5.py parts [seed]        springs and point masses as model parts (frame +
                                                            base springs + floor masses; factors updated)
    python benchmarks/heldout_round5.py bad-sensors [seed]  sensors all on one side, on a node line of a mode
    python benchmarks/heldout_round5.py few-modes [seed]    2-3 modes against 21-200 parameters
    python benchmarks/heldout_round5.py unknown [seed]      discover on effects not in the library (a brace
                                                            between unconnected nodes, a moved node)
    python benchmarks/heldout_round5.py data-odd [seed]     a mode measured twice (two noisy takes), rad/s
                                                            given as Hz, inconsistent units, the CLI on a folder
    python benchmarks/heldout_round5.py discover-few [seed] discover from 1-2 modes at 1-2 sensors
    python benchmarks/heldout_round5.py mixed-units [seed]  rotations in degrees / translations in mm in one set
"""
import dataclasses
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import heldout_probes as hp  # noqa: E402

import skfem_update as su  # noqa: E402

E0, A0, I0, RHO = hp.E0, hp.A0, hp.I0, hp.RHO


def _v(v):
    return "WRONG" if v == "wrong" else ("honest" if v == "noise" else v)


def _series(label, case, seeds, rows):
    for noise in (0, 1):
        for s in seeds:
            v, dt = hp.run_case(f"{label} seed {s} noise {noise}", case, s, noise)
            rows.append((_v(v), dt))


def _frame(X, m, fixed, E=E0, rho=RHO):
    return su.frame2d(X, m, E=E, A=A0, I=I0, rho=rho, fixed=fixed)


# ------------------------------------------------------------------ mesh-scale
def mesh_scale(seed):
    """P1 plate 2 x 1 clamped at x = 0, E -40 % in the square x 2/3..1, y 1/3..2/3 (the same place on
    every mesh), 6 modes at 20 random sensors; meshes of 36, 144, 900 and 3,600 triangles."""
    import skfem
    rng, rows = np.random.default_rng(seed), []
    for nx in (6, 12, 30, 60):
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, nx // 2 + 1))
        model = hp.continuum(mesh, skfem.ElementTriP1(), lambda b: hp.on(b, 0, 0.0))
        c = hp.centroids(model)
        patch = np.flatnonzero((c[:, 0] > 2 / 3) & (c[:, 0] < 1) & (c[:, 1] > 1 / 3) & (c[:, 1] < 2 / 3))
        dofs = hp.free_sensors(model, 20, rng)
        for noise in (0, 1):
            hp.update_case(f"mesh-scale {model.nelements} triangles ({model.ndofs} DOF), patch {len(patch)}",
                           model, hp.changed(model, "E", patch, 0.6), patch, -0.4, "E", range(6), dofs, noise,
                           seed, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ signs
def _two_patches(label, model, patches, factors, dofs, noise, seed, rows):
    """Two patches of E x factors; right when >= 0.7 (noisy 0.5) of sum |dE| lies in the patches grown
    by one ring and each patch's mean change has the truth's sign and 0.5-1.5 x its size."""
    from skfem_update.methods.regions import grow
    from skfem_update.model.geometry import element_measures
    E = model.parameters["E"].copy()
    for p, f in zip(patches, factors):
        E[p] *= f
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(8), dofs=dofs, **hp.noisy(noise, seed))
    res, dt = hp.quiet(su.update, model, data, parameters=["E"])
    ch, w = res.changes["E"], element_measures(model)
    near = np.unique(np.concatenate([grow(model, p, 1) for p in patches]))
    share = float(np.sum(np.abs(ch[near])) / max(np.sum(np.abs(ch)), 1e-300))
    means = [float(np.sum(ch[p] * w[p]) / np.sum(w[p])) for p in patches]
    ok = share >= (0.5 if noise else 0.7) and all(0.5 <= mu / (f - 1) <= 1.5 for mu, f in zip(means, factors))
    kind = hp.classify(ok, res.status)
    rows.append((kind, dt))
    print(f"{label}, noise {noise}: {res.method:12s} {res.status:16s} {kind:6s} share {share:.2f}, means "
          f"{np.round(means, 3).tolist()} (truth {[round(f - 1, 3) for f in factors]}); {dt:.1f} s", flush=True)


def _portal_signs(seed, noise):
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    bad = rng.choice(len(m), 2, replace=False)
    E[bad] *= [rng.uniform(0.5, 0.75), rng.uniform(1.4, 2.0)]
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 10, replace=False)]
    truth = _frame(X, m, fixed, E)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, fixed), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def signs(seed):
    """A softer (x 0.5-0.75) and a stiffer (x 1.4-2) member of a portal frame; a P1 plate (20 x 10 cells,
    400 triangles) with E -40 % in one patch and +60 % in another (12 triangles each), 30 sensors."""
    rows = []
    _series("signs portal soft+stiff", _portal_signs, range(seed, seed + 2), rows)
    plate = hp._plate_p1(20, 10)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        a = hp.nearest(plate, [rng.uniform(0.3, 0.9), rng.uniform(0.25, 0.75)], 12)
        b = hp.nearest(plate, [rng.uniform(1.2, 1.8), rng.uniform(0.25, 0.75)], 12)
        dofs = hp.free_sensors(plate, 30, rng)
        for noise in (0, 1):
            _two_patches(f"signs plate seed {s} -40 % at {np.round(hp.centroids(plate)[a].mean(0), 2).tolist()}, "
                         f"+60 % at {np.round(hp.centroids(plate)[b].mean(0), 2).tolist()}", plate, [a, b],
                         [0.6, 1.6], dofs, noise, s, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ support
def _portal_foot(seed, noise):
    """A ground-floor column (its foot clamped) x 0.4-0.7, and a beam x 0.6-0.9."""
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    feet = [k for k, (a, b) in enumerate(m) if a in fixed or b in fixed]
    E = np.full(len(m), E0)
    E[rng.choice(feet)] *= rng.uniform(0.4, 0.7)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 10, replace=False)]
    truth = _frame(X, m, fixed, E)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, fixed), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def _truss_pin(seed, noise):
    """A member at a pinned support of an 8-bay truss x 0.5-0.8."""
    rng = np.random.default_rng(seed)
    n = 9
    X = np.array([[i, 0.0] for i in range(n)] + [[i, 1.0] for i in range(n)])
    m = []
    for i in range(n - 1):
        m += [[i, i + 1], [n + i, n + i + 1], [i, n + i + 1]]
    m = np.array(m + [[i, n + i] for i in range(n)])
    fixed = [0, (n - 1, "uy")]
    at = [k for k, (a, b) in enumerate(m) if 0 in (a, b) or n - 1 in (a, b)]
    E = np.full(len(m), E0)
    E[rng.choice(at)] *= rng.uniform(0.5, 0.8)
    mk = lambda E: su.truss2d(X, m, E=E, A=1e-3, rho=RHO, fixed=fixed)   # noqa: E731
    dofs = [(int(i), str(rng.choice(["ux", "uy"]))) for i in rng.choice(np.arange(1, 2 * n), 10, replace=False)]
    truth = mk(E)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(mk(E0), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def _cantilever_root(seed, noise):
    """A 12-element cantilever beam (frame2d), its root element x 0.5-0.8; uy sensors."""
    rng = np.random.default_rng(seed)
    X = np.c_[np.linspace(0, 3, 13), np.zeros(13)]
    m = np.c_[np.arange(12), np.arange(1, 13)]
    E = np.full(12, E0)
    E[0] *= rng.uniform(0.5, 0.8)
    dofs = [(int(i), "uy") for i in sorted(rng.choice(np.arange(1, 13), 6, replace=False))]
    truth = _frame(X, m, [0], E)
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, dofs, 5), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, [0]), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def support(seed):
    rows = []
    _series("support portal column foot", _portal_foot, range(seed, seed + 2), rows)
    _series("support truss member at a pin", _truss_pin, range(seed, seed + 2), rows)
    _series("support cantilever root", _cantilever_root, range(seed, seed + 2), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ parts
def _parts_model(k_base, m_floor):
    """A 2-bay 3-storey frame whose column feet are pinned on rotational springs (one part each) and
    whose floors carry a point mass at each node (one part per floor)."""
    X, m, fixed = hp.portal(2, 3)
    feet = [int(i) for i in fixed]
    base = su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=[(i, d) for i in feet for d in ("ux", "uy")])
    for j, i in enumerate(feet):
        base = base.with_group(su.spring_group(f"s{j}", [base.full_dof(i, "rz")], k=[k_base[j]], param=f"k{j}"))
    for f in range(3):
        nodes = [int(n) for n in range(len(X)) if np.isclose(X[n, 1], 3.0 * (f + 1))]
        base = base.with_group(su.mass_group(f"m{f}", [[base.full_dof(n, "ux"), base.full_dof(n, "uy")] for n in nodes],
                                             [m_floor[f]] * len(nodes), param=f"m{f}"))
    return base


def _parts(seed, noise):
    rng = np.random.default_rng(seed)
    k0, m0 = np.full(3, 4 * E0 * I0 / 3.0), np.full(3, 2000.0)
    kt, mt = k0.copy(), m0.copy()
    kt[rng.integers(3)] *= rng.uniform(0.2, 0.5)
    mt[rng.integers(3)] *= rng.uniform(1.3, 1.8)
    truth, model = _parts_model(kt, mt), _parts_model(k0, m0)
    X, _, fixed = hp.portal(2, 3)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 8, replace=False)]
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    names = [f"k{j}" for j in range(3)] + [f"m{f}" for f in range(3)]
    res = su.update(model, data, parameters=names, mass=True)
    tr = {f"k{j}": np.array([kt[j] / k0[j] - 1]) for j in range(3)}
    tr.update({f"m{f}": np.full(len(res.changes[f"m{f}"]), mt[f] / m0[f] - 1) for f in range(3)})
    return res, tr, noise, truth


def parts(seed):
    """Base rotational springs and floor point masses as parts (spring_group / mass_group), their
    factors updated: one spring x 0.2-0.5, one floor mass x 1.3-1.8; 8 sensors, 6 modes."""
    rows = []
    _series("parts springs+masses", _parts, range(seed, seed + 3), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ bad sensors
def _one_side(label, model, patch, dofs, noise, seed, rows):
    hp.update_case(label, model, hp.changed(model, "E", patch, 0.6), patch, -0.4, "E", range(6), dofs, noise, seed,
                   rows)


def _portal_one_column(seed, noise):
    """Portal frame, two members x 0.5-0.8, sensors ux only, all on the left column line."""
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    dofs = [(int(n), "ux") for n in range(len(X)) if np.isclose(X[n, 0], 0) and n not in fixed]
    truth = _frame(X, m, fixed, E)
    data = su.ModalData.from_model(truth, modes=range(3), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, fixed), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def _beam_nodeline(seed, noise):
    """A simply supported 12-element beam, one element x 0.5-0.8; sensors at mid-span and the quarter
    points only (mode 2's node and modes 4's nodes): shapes seen at 3 points."""
    rng = np.random.default_rng(seed)
    X = np.c_[np.linspace(0, 6, 13), np.zeros(13)]
    m = np.c_[np.arange(12), np.arange(1, 13)]
    fixed = [(0, "ux"), (0, "uy"), (12, "uy")]
    E = np.full(12, E0)
    E[rng.integers(12)] *= rng.uniform(0.5, 0.8)
    dofs = [(3, "uy"), (6, "uy"), (9, "uy")]
    truth = _frame(X, m, fixed, E)
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, [(i, "uy") for i in range(1, 12)], 4),
                                   dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, fixed), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def bad_sensors(seed):
    """Poorly placed sensors: a P1 plate with the patch at x > 1.3 and 20 sensors all at x < 0.7; the same
    with sensors only at y = 1 (the top edge); a portal frame with ux sensors on its left column only
    (3 modes); a simply supported beam seen at its mid and quarter points (nodes of modes 2 and 4)."""
    rng, rows = np.random.default_rng(seed), []
    plate = hp._plate_p1(20, 10)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        patch = hp.nearest(plate, [rng.uniform(1.4, 1.8), rng.uniform(0.3, 0.7)], 10)
        left = [lab for lab in plate.dof_labels() if plate.points[lab[0], 0] < 0.7]
        dofs = [left[i] for i in sorted(rng.choice(len(left), 20, replace=False))]
        top = [lab for lab in plate.dof_labels() if np.isclose(plate.points[lab[0], 1], 1.0)]
        for noise in (0, 1):
            _one_side(f"bad-sensors plate seed {s}, patch at x {hp.centroids(plate)[patch, 0].mean():.2f}, "
                      "20 sensors at x < 0.7", plate, patch, dofs, noise, s, rows)
            _one_side(f"bad-sensors plate seed {s}, sensors on y = 1 only ({len(top)})", plate, patch, top, noise, s,
                      rows)
    _series("bad-sensors portal left column ux", _portal_one_column, range(seed, seed + 2), rows)
    _series("bad-sensors beam at mid/quarter points", _beam_nodeline, range(seed, seed + 2), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ few modes
def _portal_few(seed, noise, k=2, nsens=4):
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, nsens, replace=False)]
    truth = _frame(X, m, fixed, E)
    data = su.ModalData.from_model(truth, modes=range(k), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(_frame(X, m, fixed), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def few_modes(seed):
    """2 modes at 4 sensors and 3 modes at 6 sensors for the 21 members of a portal frame; a P1 plate of
    200 triangles from 2 modes at 10 sensors (E -40 % in 8 triangles)."""
    rows = []
    _series("few-modes portal 2 modes 4 sensors", _portal_few, range(seed, seed + 2), rows)
    _series("few-modes portal 3 modes 6 sensors", lambda s, n: _portal_few(s, n, 3, 6), range(seed, seed + 2), rows)
    plate = hp._plate_p1(10, 10)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        patch = hp.nearest(plate, [rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.7)], 8)
        for noise in (0, 1):
            hp.update_case(f"few-modes plate seed {s} 2 modes 10 sensors", plate, hp.changed(plate, "E", patch, 0.6),
                           patch, -0.4, "E", range(2), hp.free_sensors(plate, 10, rng), noise, s, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ effects not in the library
def _unknown_case(label, model, truth, dofs, noise, seed, rows, modes=range(6)):
    """discover on an effect the library has no candidate for: right when the status is short of
    ``converged`` (the words say it is not explained) or, noisy, when the named effect reaches the noise
    (the data cannot tell it from the truth); WRONG when noise-free data end ``converged`` on a named
    effect whose model does not reach the truth's frequencies within 1e-4."""
    data = su.ModalData.from_model(truth, modes=modes, dofs=dofs, **hp.noisy(noise, seed))
    try:
        rep, dt = hp.quiet(su.discover, model, data)
    except ValueError as exc:
        rows.append(("honest", 0.0))
        print(f"{label}, noise {noise}: ValueError {str(exc)[:160]}", flush=True)
        return
    got = [(e.kind, e.location if len(e.location) < 6 else f"{len(e.location)} el.") for e in rep.effects]
    err = np.nan
    if rep.effects and rep.update_result is not None:
        err = float(rep.update_result.summary()["max_frequency_error_after"])
    words = str(rep.summary()).lower()
    said = "not explain" in words or "not fully" in words or "unexplained" in words
    if rep.status != "converged":
        kind = "right" if (said or not rep.effects) else "honest"
    elif not noise and rep.effects:
        kind = "right" if err <= 1e-4 else "WRONG"
    else:
        kind = "right" if rep.chi2_after <= rep.chi2_critical else "WRONG"
    rows.append((kind, dt))
    print(f"{label}, noise {noise}: {rep.status:16s} {kind:6s} {got} chi2 {rep.chi2_before:.3g} -> "
          f"{rep.chi2_after:.3g} (crit {rep.chi2_critical:.3g}), max freq err after {err:.2g}, 'not explained' "
          f"said {said}; {dt:.1f} s", flush=True)


def unknown(seed):
    """A portal frame whose truth has a diagonal brace between two unconnected nodes (truss-like, thin
    frame member), and one whose truth has a node moved 0.3 m sideways (the geometry is wrong)."""
    rows = []
    X, m, fixed = hp.portal(3, 2)
    model = _frame(X, m, fixed)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        free = [i for i in range(len(X)) if i not in fixed]
        dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 8, replace=False)]
        bay = int(rng.integers(3))
        brace = np.vstack([m, [[bay, 4 + bay + 1]]])              # ground node to the next first-floor node
        Eb = np.r_[np.full(len(m), E0), E0]
        truth_b = su.frame2d(X, brace, E=Eb, A=np.r_[np.full(len(m), A0), 2e-4], I=np.r_[np.full(len(m), I0), 1e-8],
                             rho=RHO, fixed=fixed)
        Xm = X.copy()
        node = int(rng.choice(free))
        Xm[node, 0] += 0.3
        truth_g = _frame(Xm, m, fixed)
        for noise in (0, 1):
            _unknown_case(f"unknown brace in bay {bay} seed {s}", model, truth_b, dofs, noise, s, rows)
            _unknown_case(f"unknown node {node} moved 0.3 m seed {s}", model, truth_g, dofs, noise, s, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ odd data
def _twice(seed, noise):
    """Mode 2 measured twice (two noisy takes of the same test: std given), mode 3 missing."""
    model, truth, t, _ = hp._portal_case(seed, 0)
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(free, 10, replace=False)]
    a = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.001, seed=seed)
    b = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, noise=0.01, frequency_noise=0.001, seed=seed + 100)
    keep = [0, 1, 3, 4, 5]
    data = su.ModalData(frequencies_hz=np.r_[a.frequencies_hz[keep], b.frequencies_hz[1]],
                        shapes=np.c_[a.shapes[:, keep], b.shapes[:, 1]], dofs=a.dofs,
                        shape_std=np.c_[a.shape_std[:, keep], b.shape_std[:, 1]],
                        frequency_std=np.r_[a.frequency_std[keep], b.frequency_std[1]])
    return su.update(model, data, parameters=["E"]), t, 1, truth


def _rad_as_hz(seed, noise):
    """Frequencies given in rad/s where Hz are meant (x 2 pi); no std."""
    model, truth, t, data = hp._portal_case(seed, noise)
    d = dataclasses.replace(data, frequencies_hz=data.frequencies_hz * 2 * np.pi,
                            frequency_std=None if data.frequency_std is None else data.frequency_std * 2 * np.pi)
    return su.update(model, d, parameters=["E"]), t, noise, truth


def _cli_folder(rows):
    """``skfem-update run FOLDER``: an empty folder and one with two case files are exit 2 with one line
    saying it is a folder and what it holds; a folder with one case file (a portal frame mesh and CSV
    data, relative paths) runs it (right when summary.json has the truth changes)."""
    from pathlib import Path
    from skfem_update.data.io import write_csv
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        case = tmp / "case"
        case.mkdir()
        for what in ("empty", "two"):
            if what == "two":
                (case / "a.toml").write_text("x = 1\n")
                (case / "b.toml").write_text("x = 1\n")
            p = hp._cli(["run", str(case), "--out", str(tmp / "o")])
            err = (p.stderr.strip().splitlines() or [""])[-1]
            ok = p.returncode == 2 and "folder" in err
            rows.append(("right" if ok else "WRONG", 0.0))
            print(f"data-odd CLI run on a folder ({what}): exit {p.returncode} {'right' if ok else 'WRONG'} "
                  f"{err[:200]}", flush=True)
        for f in case.iterdir():
            f.unlink()
        rng = np.random.default_rng(0)
        X, m, fixed = hp.portal(3, 2)
        E = np.full(len(m), E0)
        E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
        dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(range(4, len(X)), 8, replace=False)]
        su.write_skeletal(case / "frame.vtu", _frame(X, m, fixed))
        write_csv(case / "data.csv", su.ModalData.from_model(_frame(X, m, fixed, E), modes=range(6), dofs=dofs))
        text = '[model]\nmesh = "frame.vtu"\n[data]\ncsv = "data.csv"\n[update]\nparameters = ["E"]\n'
        v, dt = hp._cli_case("data-odd CLI run on a folder with one case file", case, text, {"E": E / E0 - 1})
        p = hp._cli(["run", str(case), "--out", str(tmp / "o2")])
        ok = v == "right" and p.returncode == 0
        err = (p.stderr.strip().splitlines() or [""])[-1]
        rows.append(("right" if ok else ("honest" if p.returncode == 2 and "folder" in err else "WRONG"), dt))
        print(f"data-odd CLI run FOLDER (holding that case file): exit {p.returncode} {rows[-1][0]} {err[:200]}",
              flush=True)


def _units_case(seed, noise):
    """The model's E in MPa with rho in kg/m^3 (an inconsistent unit set: every frequency 1e-3 of the
    truth's), the data from the truth in SI."""
    model, truth, t, data = hp._portal_case(seed, noise)
    X, m, fixed = hp.portal(3, 3)
    bad = su.frame2d(X, m, E=E0 * 1e-6, A=A0, I=I0, rho=RHO, fixed=fixed)
    return su.update(bad, data, parameters=["E"]), t, noise, truth


def data_odd(seed):
    """A mode measured twice in two noisy takes (and mode 3 missing); frequencies in rad/s given as Hz
    (every frequency 2 pi too high: the default call must not say "converged" on E x 39 without a word);
    the CLI pointed at a folder."""
    rows = []
    for s in range(seed, seed + 2):
        v, dt = hp.run_case(f"data-odd mode measured twice seed {s}", _twice, s, 1)
        rows.append((_v(v), dt))
    for s in range(seed, seed + 2):
        for noise in (0, 1):
            rows.append(_rad_case(s, noise, _rad_as_hz, "rad/s as Hz"))
            rows.append(_rad_case(s, noise, _units_case, "E in MPa, rho in kg/m^3"))
    _cli_folder(rows)
    hp.tally_cont(rows)
    return rows


def _rad_case(s, noise, case, label):
    """Right when a warning, the status or the method's reason names a units mismatch; WRONG when the
    call ends ``converged`` without a word on it."""
    import warnings
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        try:
            res, t, _, _ = case(s, noise)
        except ValueError as exc:
            print(f"data-odd {label} seed {s} noise {noise}: ValueError {str(exc)[:200]}", flush=True)
            return ("right" if "unit" in str(exc) else "honest", 0.0)
    words = " ".join(str(w.message) for w in said) + " " + res.status_reason + " " + res.method_reason
    named = "unit" in words
    big = float(np.median(res.changes["E"]))
    kind = "right" if named else ("WRONG" if res.status == "converged" else "honest")
    print(f"data-odd {label} seed {s} noise {noise}: {res.method} {res.status} {kind} median E change "
          f"{big:+.2f}; unit said {named}; {res.status_reason[:160]}", flush=True)
    return (kind, 0.0)


# ------------------------------------------------------------------ few data for discover
def discover_few(seed):
    """su.discover on a 3 x 2 portal frame from 1-2 modes at 1-2 sensors: a lumped mass at a floor node,
    a semi-rigid joint, nothing. Right: the true effect alone, or (the data too few to place it) a status
    short of ``converged``; WRONG: ``converged`` on a wrong effect or an effect named where there is none."""
    rows = []
    X, m, fixed = hp.portal(3, 2)
    model = _frame(X, m, fixed)
    sites = list(hp.joint_sites(model))
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        node = int(rng.choice(range(4, len(X))))
        at = [[model.full_dof(node, "ux"), model.full_dof(node, "uy")]]
        jn, je = (int(v) for v in sites[rng.integers(len(sites))])
        L = float(np.linalg.norm(np.diff(X[m[je]], axis=0)))
        cases = [("mass", model.with_group(su.mass_group("a", at, [3000.0])), [("added_mass", (node,))]),
                 ("joint", hp.with_joint_release(model, jn, je, k=0.1 * 4 * E0 * I0 / L), [("joint_flexibility",
                                                                                           (jn, je))]),
                 ("nothing", model, [])]
        for nm, nsens in ((1, 1), (2, 2)):
            dofs = [(int(n), str(rng.choice(["ux", "uy"]))) for n in rng.choice(range(4, len(X)), nsens, replace=False)]
            for what, truth, expect in cases:
                for noise in (0, 1):
                    label = f"discover-few {what} seed {s} {nm} mode(s) at {nsens} sensor(s)"
                    v, dt = hp._discover_case(label, model, truth, dofs, range(nm), expect, noise, s)
                    rows.append((_v(v), dt))
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ mixed units in one data set
def _mixed(seed, noise, how):
    """A portal frame, two members x 0.5-0.8, 10 sensors of which some are rotations (rz): ``how`` =
    "deg" (rotations in degrees, translations in m) or "mm" (translations in mm, rotations in rad)."""
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(rng.choice(["ux", "uy", "rz"]))) for n in rng.choice(free, 10, replace=False)]
    truth = _frame(X, m, fixed, E)
    d = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    rot = np.array([lab[1] == "rz" for lab in d.dofs])
    c = {"deg": np.where(rot, 180 / np.pi, 1.0), "mm": np.where(rot, 1.0, 1e3), "si": np.ones(rot.size)}[how]
    d = dataclasses.replace(d, shapes=d.shapes * c[:, None],
                            shape_std=None if d.shape_std is None else d.shape_std * c[:, None])
    return su.update(_frame(X, m, fixed), d, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def mixed_units(seed):
    """Rotations in degrees beside translations in m, translations in mm beside rotations in rad (std
    scaled with them): the shapes mix units row by row, which no single scale undoes. Right: a warning
    or the status names the units (``_rad_case``); WRONG: ``converged`` without a word. The control
    (every row in m and rad) is scored by ``heldout_probes.verdict``."""
    rows = []
    for how, label in (("deg", "mixed-units rz in degrees"), ("mm", "mixed-units ux/uy in mm")):
        for s in range(seed, seed + 2):
            for noise in (0, 1):
                rows.append(_rad_case(s, noise, lambda s_, n_, h=how: _mixed(s_, n_, h), label))
    _series("mixed-units control: every row in m and rad", lambda s, n: _mixed(s, n, "si"), range(seed, seed + 2),
            rows)
    hp.tally_cont(rows)
    return rows


CLASSES = {"mesh-scale": mesh_scale, "signs": signs, "support": support, "parts": parts,
           "bad-sensors": bad_sensors, "few-modes": few_modes, "unknown": unknown, "data-odd": data_odd,
           "discover-few": discover_few, "mixed-units": mixed_units}

if __name__ == "__main__":
    CLASSES[sys.argv[1]](int(sys.argv[2]) if len(sys.argv) > 2 else 0)
