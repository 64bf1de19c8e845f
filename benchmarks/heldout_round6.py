# ruff: noqa: B023  (every lambda below is called at once, inside its loop iteration)
"""Held-out probes, round 6: structures, damage kinds, data kinds and calls no earlier round built.

Each case builds a separate truth model and gives the default call (``su.update(model, data,
parameters=[...])`` or ``su.discover(model, data)``) only the analytical model and the data,
noise-free and with 1 % shape / 0.1 % frequency noise (standard deviations given); seeds 0 and 1 in
every class. One line per case and a tally per class (right / honest / WRONG, the rule of
``docs/notes/probe8.md``; class-specific rules in each function's docstring).

    python benchmarks/heldout_round6.py building [seed]   3D frame building (4 storeys, 6 DOF per node): a
                                                           repair (+30 %), a near loss (-90 %), -2 % at 0.1 % noise
    python benchmarks/heldout_round6.py tower [seed]      space truss tower (per-bar matrices): a bar -90 %, a
                                                           bar +30 %, one level's mass +25 % (bars and level
                                                           masses updated together, mass=True)
    python benchmarks/heldout_round6.py curved [seed]     a P1 arch (half annulus clamped at its feet) and a P2
                                                           skew plate: E graded linearly over a patch, rho only
    python benchmarks/heldout_round6.py data-kinds [seed] rotations-only sensors, unit-max / sign-flipped shapes,
                                                           a repeated sensor DOF, std 0 in some entries, NaN in
                                                           one entry, rad/s said to the reader, complex shapes
                                                           with small phases in a .mat file
    python benchmarks/heldout_round6.py calls [seed]      max_iter=1, the same call twice, a free-free frame
                                                           whose data start at the first flexible mode, discover
                                                           on a healthy model, elements={"E": columns, "rho":
                                                           beams}
    python benchmarks/heldout_round6.py mixed [seed]      member E and support springs updated together (a
                                                           continuous beam on springs with point masses; a 3D
                                                           building on rotational base springs)
    python benchmarks/heldout_round6.py discover3d [seed] discover on the 3D building (a floor mass, a flexible
                                                           column base) and on the arch (a lumped mass)
    python benchmarks/heldout_round6.py close-tower [seed] discover on a square-plan tower with bending pairs
                                                           0.13-0.6 % apart: a column softer (seeds seed..seed+3)
"""
import dataclasses
import os
import sys
import tempfile
import warnings

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import heldout_probes as hp  # noqa: E402

import skfem_update as su  # noqa: E402

E0, A0, I0, RHO = hp.E0, hp.A0, hp.I0, hp.RHO


def _v(v):
    return "WRONG" if v == "wrong" else ("honest" if v == "noise" else v)


def _series(label, case, seeds, rows, noises=(0, 1)):
    for noise in noises:
        for s in seeds:
            v, dt = hp.run_case(f"{label} seed {s} noise {noise}", case, s, noise)
            rows.append((_v(v), dt))


def _noise(noise, seed, small=False):
    if not noise:
        return {}
    return dict(noise=0.001, frequency_noise=0.0001, seed=seed) if small else hp.noisy(noise, seed)


# ------------------------------------------------------------------ 3D building
def building_geometry(nx=2, ny=1, nz=4, w=5.0, d=4.0, h=3.2):
    """Nodes, members and ground nodes of an nx x ny bay, nz storey 3D frame building."""
    X, m, fixed = hp.space_frame(nx, ny, nz, w, h)
    X[:, 1] *= d / w
    return X, m, fixed


def building(E=E0, fixed_dirs=None, X=None):
    Xg, m, fixed = building_geometry()
    X = Xg if X is None else X
    fx = fixed if fixed_dirs is None else fixed_dirs
    return su.frame3d(X, m, E=E, A=A0, Iy=I0, Iz=6e-5, nu=0.3, rho=RHO, fixed=fx)


def _floor_sensors(rng, n=16):
    X, _, fixed = building_geometry()
    free = [i for i in range(len(X)) if i not in fixed]
    return [(int(k), str(rng.choice(["ux", "uy"]))) for k in rng.choice(free, n, replace=False)]


def _building_case(seed, noise, kind):
    rng = np.random.default_rng(seed)
    X, m, fixed = building_geometry()
    E = np.full(len(m), E0)
    j = int(rng.integers(len(m)))
    E[j] *= {"repair": 1.3, "loss": 0.1, "tiny": 0.98}[kind]
    truth = building(E)
    dofs = _floor_sensors(rng)
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, dofs, 8), dofs=dofs,
                                   **_noise(noise, seed, kind == "tiny"))
    return su.update(building(), data, parameters=["E"]), {"E": E / E0 - 1}, noise, truth


def building_class(seed):
    """A 2 x 1 bay, 4-storey frame3d building (52 members, 6 DOF per node), 16 horizontal floor sensors,
    8 modes the sensors see: one member repaired (E +30 %), one near loss (E -90 %), one -2 % (noisy
    variant at 0.1 % shape / 0.01 % frequency noise). Scored by ``heldout_probes.verdict``."""
    rows = []
    for kind in ("repair", "loss", "tiny"):
        _series(f"building {kind}", lambda s, n, k=kind: _building_case(s, n, k), range(seed, seed + 2), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ space truss tower
def tower_geometry(levels=5, a=2.0, h=3.0):
    """A square space-truss tower: 4 legs, a square frame and one diagonal per face at every level."""
    X = np.array([[x, y, k * h] for k in range(levels + 1) for x, y in ((0, 0), (a, 0), (a, a), (0, a))], float)
    m = []
    for k in range(1, levels + 1):
        lo, hi = 4 * (k - 1), 4 * k
        m += [[lo + i, hi + i] for i in range(4)]                       # legs
        m += [[hi + i, hi + (i + 1) % 4] for i in range(4)]             # level square
        m += [[lo + i, hi + (i + 1) % 4] for i in range(4)]             # face diagonals
        m += [[hi, hi + 2]]                                             # plan diagonal
    return X, np.array(m)


def tower(f_bars, f_mass, levels=5):
    X, m = tower_geometry(levels)
    ea = E0 * 2e-3
    parts = hp.truss3d_parts(X, m, ea * np.asarray(f_bars))
    L = np.linalg.norm(X[m[:, 1]] - X[m[:, 0]], axis=1)
    lump = np.zeros(3 * len(X))
    for (a, b), ll in zip(m, L, strict=True):
        lump[3 * a:3 * a + 3] += RHO * 2e-3 * ll / 2
        lump[3 * b:3 * b + 3] += RHO * 2e-3 * ll / 2
    mass_parts = []
    for k in range(1, levels + 1):                                      # a 2 t deck mass on every level
        d = np.zeros(3 * len(X))
        d[12 * k:12 * k + 12] = 500.0
        mass_parts.append(sp.diags(d * f_mass[k - 1]).tocsr())
    names = [f"bar{j}" for j in range(len(m))]
    return su.ParametricModel.from_matrices(parts, mass=sp.diags(lump), mass_parts=mass_parts, names=names,
                                            mass_names=[f"deck{k}" for k in range(1, levels + 1)],
                                            fixed_dofs=np.arange(12)), names


def _tower_case(seed, noise, kind):
    rng = np.random.default_rng(seed)
    X, m = tower_geometry()
    fb, fm = np.ones(len(m)), np.ones(5)
    if kind == "mass":
        fm[rng.integers(5)] = 1.25
    else:
        fb[rng.integers(len(m))] = 0.1 if kind == "loss" else 1.3
    truth, names = tower(fb, fm)
    model, _ = tower(np.ones(len(m)), np.ones(5))
    free = np.arange(12, 3 * len(X))
    dofs = [(int(i), "u") for i in rng.choice(free, 18, replace=False)]
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, dofs, 8), dofs=dofs, **_noise(noise, seed))
    params = names + [f"deck{k}" for k in range(1, 6)]
    res = su.update(model, data, parameters=params, mass=True)
    t = {nm: [fb[j] - 1] for j, nm in enumerate(names)}
    t.update({f"deck{k}": [fm[k - 1] - 1] for k in range(1, 6)})
    return res, t, noise, truth


def tower_class(seed):
    """A 5-level space truss tower (65 bars as per-bar matrices, 5 deck masses as mass parts), 18 sensors,
    8 modes: a bar -90 % (near loss), a bar +30 % (repair), one deck's mass +25 % (no stiffness change);
    every bar factor and every deck factor updated (``mass=True``). Scored by ``heldout_probes.verdict``."""
    rows = []
    for kind in ("loss", "repair", "mass"):
        _series(f"tower {kind}", lambda s, n, k=kind: _tower_case(s, n, k), range(seed, seed + 2), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ curved / skewed continua
def arch(n_r=4, n_t=40):
    """A P1 half annulus (radii 0.8..1.2, the arch y >= 0) clamped at both feet (y = 0)."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0.8, 1.2, n_r + 1), np.linspace(0, np.pi, n_t + 1))
    r, t = mesh.p
    mesh = skfem.MeshTri(np.vstack([r * np.cos(t), r * np.sin(t)]), mesh.t)
    return hp.continuum(mesh, skfem.ElementTriP1(), lambda b: b.get_dofs(lambda x: np.abs(x[1]) < 1e-9).all())


def skew_plate(nx=12, ny=6, skew=0.6):
    """A P2 parallelogram plate (x' = x + skew y) clamped along its left edge."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    x, y = mesh.p
    mesh = skfem.MeshTri(np.vstack([x + skew * y, y]), mesh.t)
    return hp.continuum(mesh, skfem.ElementTriP2(),
                        lambda b: b.get_dofs(lambda p: np.abs(p[0] - skew * p[1]) < 1e-9).all())


def _graded(model, patch, lo=0.5, hi=0.9):
    """E x lo..hi linearly along the patch's longest extent; returns (truth, mean relative change)."""
    c = hp.centroids(model)[patch]
    ax = int(np.argmax(np.ptp(c, axis=0)))
    s = (c[:, ax] - c[:, ax].min()) / max(np.ptp(c[:, ax]), 1e-12)
    E = model.parameters["E"].copy()
    E[patch] *= lo + (hi - lo) * s
    from skfem_update.model.geometry import element_measures
    w = element_measures(model)[patch]
    return model.with_parameters(E=E), float(np.sum((E[patch] - 1) * w) / np.sum(w))


def curved(seed):
    """A P1 arch (160 triangles... 320) and a P2 skew plate (144 triangles, clamped on the skewed edge):
    E graded linearly from x 0.5 to x 0.9 over a 12-element patch (scored against its area-weighted mean
    change), and rho x 1.5 in a 12-element patch with ``["rho"]``, ``mass=True``; 24 sensors, 6 modes.
    Scored by ``heldout_probes.update_case``."""
    rows = []
    for name, model in (("arch P1", arch()), ("skew plate P2", skew_plate())):
        for s in range(seed, seed + 2):
            rng = np.random.default_rng(s)
            c = hp.centroids(model)
            at = c[rng.integers(len(c))]
            patch = hp.nearest(model, at, 12)
            dofs = hp.free_sensors(model, 24, rng)
            truth, mean = _graded(model, patch)
            for noise in (0, 1):
                hp.update_case(f"curved {name} seed {s} graded E at {np.round(c[patch].mean(0), 2).tolist()}", model,
                               truth, patch, mean, "E", range(6), dofs, noise, s, rows)
                hp.update_case(f"curved {name} seed {s} rho +50 % at {np.round(c[patch].mean(0), 2).tolist()}", model,
                               hp.changed(model, "rho", patch, 1.5), patch, 0.5, "rho", range(6), dofs, noise, s,
                               rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ data kinds
def _same(label, res, ref, rows, tol=1e-4, inexact=False):
    """``heldout_probes._same_as``; with ``inexact`` (data that are no longer exact normal modes, e.g.
    complex shapes rotated to real) the same changes under a status short of ``converged`` count
    honest, not WRONG: such data cannot reach the noise-free floor."""
    hp._same_as(label, res, ref, rows, tol)
    if inexact and rows[-1][0] == "WRONG" and res.status in hp.HONEST:
        d = max(float(np.max(np.abs(np.asarray(res.changes[k]) - np.asarray(ref.changes[k])))) for k in ref.changes)
        if d <= tol:
            rows[-1] = ("honest", rows[-1][1])
            print("   (counted honest: the changes agree, the status says the data stop short of the floor)")


def _refused(label, fn, words, rows):
    """Right when ``fn`` raises a ValueError whose message holds every one of ``words``; honest for
    another ValueError; WRONG when it runs (the bad input went through) or crashes otherwise."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = fn()
        kind = "WRONG"
        say = f"ran: {getattr(out, 'status', out)}"
    except ValueError as exc:
        kind = "right" if all(w in str(exc) for w in words) else "honest"
        say = f"ValueError {str(exc)[:220]}"
    except Exception as exc:  # noqa: BLE001
        kind, say = "WRONG", f"CRASH {type(exc).__name__} {str(exc)[:200]}"
    rows.append((kind, 0.0))
    print(f"{label}: {kind:6s} {say}", flush=True)


def _rz_only(seed, noise):
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), "rz") for n in rng.choice(free, 10, replace=False)]
    truth = su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(su.frame2d(X, m, E=E0, A=A0, I=I0, rho=RHO, fixed=fixed), data, ["E"]), {"E": E / E0 - 1}, \
        noise, truth


def _mat_file(path, data, unit, phase=None, rng=None):
    import scipy.io
    f = data.frequencies_hz * (2 * np.pi if unit == "rad/s" else 1.0)
    S = data.shapes.astype(complex)
    if phase is not None:                                   # a small phase per entry (light damping)
        S = S * np.exp(1j * rng.normal(0, phase, S.shape)) * np.exp(1j * rng.uniform(-np.pi, np.pi, S.shape[1]))
    idx = [d for d in data.dofs]
    v = {"freqExp": f, "psiExp_m": S, "measDOFs": np.array([i + 1 for i in idx])}
    scipy.io.savemat(path, v)


def data_kinds(seed):
    """A 3 x 3 portal frame, two members x 0.5-0.8 (``heldout_probes._portal_case``): rotations-only
    sensors (10 rz; verdict); shapes scaled to unit max per mode and sign-flipped per mode (same answer as
    the plain call); one sensor DOF listed twice (two accelerometers on one DOF: refused naming it, or the
    plain answer); shape std 0 in one entry per mode (the plain answer within the noise: changes within
    0.02); NaN in one shape entry (refused naming it); a frequency std of 0 for one mode (refused); the
    frequencies in rad/s written to a .mat file and read with ``frequency_unit="rad/s"`` (the plain
    answer); complex shapes with small phases (0.02 rad rms per entry, a random phase per mode) in a
    .mat file (the plain answer within 2e-3)."""
    rows = []
    _series("data-kinds rotations-only sensors", _rz_only, range(seed, seed + 2), rows)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(100 + s)
        for noise in (0, 1):
            model, truth, t, data = hp._portal_case(s, noise)
            ref, _ = hp.quiet(su.update, model, data, ["E"])
            v = _v(hp.verdict(ref, t, noise, truth))
            rows.append((v, 0.0))
            print(f"data-kinds plain seed {s} noise {noise}: {ref.method} {ref.status} {v}", flush=True)
            c = np.max(np.abs(data.shapes), axis=0) * rng.choice([-1.0, 1.0], data.n_modes)
            std = None if data.shape_std is None else data.shape_std / np.abs(c)
            res, _ = hp.quiet(su.update, model, dataclasses.replace(data, shapes=data.shapes / c, shape_std=std), ["E"])
            _same(f"data-kinds unit-max, sign-flipped per mode seed {s} noise {noise}", res, ref, rows)
            rep = lambda: dataclasses.replace(                                      # noqa: E731
                data, shapes=np.vstack([data.shapes, data.shapes[:1]]), dofs=tuple(data.dofs) + (data.dofs[0],),
                shape_std=None if data.shape_std is None else np.vstack([data.shape_std, data.shape_std[:1]]))
            _refused(f"data-kinds sensor DOF listed twice seed {s} noise {noise}",
                     lambda: su.update(model, rep(), ["E"]), ["duplicate", str(data.dofs[0][0]), "average"], rows)
            if noise:
                z = data.shape_std.copy()
                z[rng.integers(z.shape[0], size=z.shape[1]), np.arange(z.shape[1])] = 0.0
                res, _ = hp.quiet(su.update, model, dataclasses.replace(data, shape_std=z), ["E"])
                d = max(float(np.max(np.abs(res.changes["E"] - ref.changes["E"]))), 0.0)
                v = "right" if d <= 0.02 and res.status == ref.status else (
                    "honest" if res.status in hp.HONEST else "WRONG")
                rows.append((v, 0.0))
                print(f"data-kinds shape std 0 in one entry per mode seed {s}: {res.method} {res.status} {v} "
                      f"largest difference to the plain call {d:.2g}", flush=True)
                fz = data.frequency_std.copy()
                fz[2] = 0.0
                _refused(f"data-kinds frequency std 0 for mode 3 seed {s}",
                         lambda: su.update(model, dataclasses.replace(data, frequency_std=fz), ["E"]), ["3"], rows)
            nan = data.shapes.copy()
            nan[3, 1] = np.nan
            _refused(f"data-kinds NaN in one shape entry seed {s} noise {noise}",
                     lambda: su.update(model, dataclasses.replace(data, shapes=nan), ["E"]), ["NaN", "[3, 1]"], rows)
            with tempfile.TemporaryDirectory() as tmp:
                idx = np.array([model.dof_labels().index(d) for d in data.dofs])
                plain = dataclasses.replace(data, dofs=tuple(int(i) for i in idx))
                for unit, phase in (("rad/s", None), ("Hz", 0.02)):
                    p = os.path.join(tmp, "d.mat")
                    _mat_file(p, plain, unit, phase, rng)
                    try:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            rd = su.ModalData.from_mat(p, frequencies="freqExp", frequency_unit=unit)
                        std = {} if data.shape_std is None else dict(shape_std=data.shape_std,
                                                                     frequency_std=data.frequency_std)
                        res, _ = hp.quiet(su.update, model, dataclasses.replace(rd, **std), ["E"])
                        _same(f"data-kinds .mat {'rad/s said' if unit == 'rad/s' else 'complex, small phases'} seed "
                              f"{s} noise {noise}", res, ref, rows, tol=1e-4 if phase is None else 2e-3,
                              inexact=phase is not None)
                    except Exception as exc:  # noqa: BLE001
                        rows.append(("WRONG", 0.0))
                        print(f"data-kinds .mat {unit} seed {s} noise {noise}: WRONG {type(exc).__name__}: "
                              f"{str(exc)[:200]}", flush=True)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ calls
def _free_frame(E=E0):
    X = np.array([[0, 0], [3, 0], [6, 0], [9, 0], [0, 2.5], [3, 2.5], [6, 2.5], [9, 2.5]], float)
    m = np.array([[0, 1], [1, 2], [2, 3], [4, 5], [5, 6], [6, 7], [0, 4], [1, 5], [2, 6], [3, 7], [0, 5], [2, 7]])
    return su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO), len(m)


def _free_case(seed, noise):
    """A free-free plane frame (3 rigid-body modes) measured from its first flexible mode on."""
    rng = np.random.default_rng(seed)
    model, ne = _free_frame()
    E = np.full(ne, E0)
    E[rng.choice(ne, 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    truth, _ = _free_frame(E)
    dofs = [(int(n), str(d)) for n in range(8) for d in ("ux", "uy")]
    dofs = [dofs[i] for i in sorted(rng.choice(len(dofs), 10, replace=False))]
    data = su.ModalData.from_model(truth, modes=range(3, 9), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(model, data, ["E"]), {"E": E / E0 - 1}, noise, truth


def _mixture(seed, noise):
    """elements={"E": columns, "rho": beams}: E of one column and rho of one beam changed."""
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    col = [k for k, (a, b) in enumerate(m) if np.isclose(X[a, 0], X[b, 0])]
    beam = [k for k in range(len(m)) if k not in col]
    E, rho = np.full(len(m), E0), np.full(len(m), RHO)
    jc, jb = int(rng.choice(col)), int(rng.choice(beam))
    E[jc] *= rng.uniform(0.5, 0.8)
    rho[jb] *= rng.uniform(1.3, 1.8)
    mk = lambda E, rho: su.frame2d(X, m, E=E, A=A0, I=I0, rho=rho, fixed=fixed)   # noqa: E731
    truth = mk(E, rho)
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), str(d)) for n in free for d in ("ux", "uy")]
    dofs = [dofs[i] for i in sorted(rng.choice(len(dofs), 14, replace=False))]
    data = su.ModalData.from_model(truth, modes=range(8), dofs=dofs, **hp.noisy(noise, seed))
    res = su.update(mk(E0, RHO), data, ["E", "rho"], mass=True, elements={"E": col, "rho": beam})
    tE, tr = np.zeros(len(m)), np.zeros(len(m))
    tE[jc], tr[jb] = E[jc] / E0 - 1, rho[jb] / RHO - 1
    return res, {"E": tE, "rho": tr}, noise, truth


def _deterministic(label, fn, rows):
    a, _ = hp.quiet(fn)
    b, dt = hp.quiet(fn)
    d = max(float(np.max(np.abs(np.asarray(a.changes[k]) - np.asarray(b.changes[k])))) for k in a.changes)
    v = "right" if d == 0.0 and a.status == b.status else "WRONG"
    rows.append((v, dt))
    print(f"{label}: {a.method} {a.status} / {b.status} {v} largest difference {d:.3g}; {dt:.1f} s", flush=True)


def _max_iter_one(label, model, data, rows, answer):
    """``max_iter=1``: "greedy" / "modal-greedy" read it per refit (documented), "sbebe" / "modal" as
    the loop limit; right when the status is ``max_iter``, or ``converged`` on the right answer
    (``answer(res)``); a method that does not read it ("regions") must say so (else WRONG: a silent
    drop); WRONG too when the status claims what the numbers do not show."""
    res, dt = hp.quiet(su.update, model, data, ["E"], max_iter=1)
    s = res.summary()
    ok = answer(res)
    said = "max_iter=1 is not read" in res.method_reason
    if res.method == "regions" and not said:
        v = "WRONG"
    elif res.status == "max_iter" or (res.status == "converged" and ok):
        v = "right"
    else:
        v = "honest" if res.status in hp.HONEST else "WRONG"
    rows.append((v, dt))
    print(f"{label}: {res.method} {res.status} {v} iterations {res.iterations}, answer right {ok}, not-read said "
          f"{said}, max freq err {100 * s['max_frequency_error_before']:.3g} % -> "
          f"{100 * s['max_frequency_error_after']:.3g} %; {res.status_reason[:100]}", flush=True)


def _healthy(label, model, dofs, modes, noise, seed, rows):
    data = su.ModalData.from_model(model, modes=modes, dofs=dofs, **hp.noisy(noise, seed, 0.002))
    rep, dt = hp.quiet(su.discover, model, data)
    words = str(rep.summary()).lower()
    v = "right" if not rep.effects and "no missing effect" in words else "WRONG"
    rows.append((v, dt))
    print(f"{label} noise {noise}: {rep.status} {v} effects {[e.kind for e in rep.effects]}; 'no missing effect' "
          f"said {'no missing effect' in words}; {dt:.1f} s", flush=True)


def calls(seed):
    """Calls a user makes: ``max_iter=1`` (right: ``max_iter``, or ``converged`` at the floor), the same
    call twice (identical output), a free-free frame measured from its first flexible mode (verdict),
    ``discover`` on a healthy model (the 3D building and a P1 plate; right: no effect and "no missing
    effect" said), ``elements={"E": columns, "rho": beams}`` with ``mass=True`` (verdict)."""
    rows = []
    for s in range(seed, seed + 2):
        for noise in (0, 1):
            model, truth, t, data = hp._portal_case(s, noise)
            _max_iter_one(f"calls max_iter=1 portal seed {s} noise {noise}", model, data, rows,
                          lambda r, t=t, z=noise, tr=truth: hp.verdict(r, t, z, tr) in ("right", "noise"))
            _deterministic(f"calls same call twice portal seed {s} noise {noise}",
                           lambda m=model, d=data: su.update(m, d, ["E"]), rows)
    plate = hp._plate_p1(16, 8)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        patch = hp.nearest(plate, [rng.uniform(0.4, 1.6), rng.uniform(0.2, 0.8)], 8)
        for noise in (0, 1):
            d = su.ModalData.from_model(hp.changed(plate, "E", patch, 0.6), modes=range(6),
                                        dofs=hp.free_sensors(plate, 20, rng), **hp.noisy(noise, s))
            _max_iter_one(f"calls max_iter=1 plate seed {s} noise {noise}", plate, d, rows,
                          lambda r, p=patch, z=noise: hp._located(plate, r.changes["E"], p, -0.4, z)[0])
            _deterministic(f"calls same call twice plate seed {s} noise {noise}",
                           lambda d=d: su.update(plate, d, ["E"]), rows)
    _series("calls free-free frame, data from the first flexible mode", _free_case, range(seed, seed + 2), rows)
    _series("calls elements={E: columns, rho: beams}", _mixture, range(seed, seed + 2), rows)
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        for noise in (0, 1):
            _healthy(f"calls discover healthy building seed {s}", building(), _floor_sensors(rng), range(6), noise, s,
                     rows)
            _healthy(f"calls discover healthy plate seed {s}", plate, hp.free_sensors(plate, 20, rng), range(6), noise,
                     s, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ mixed models
def _spring_beam(E, k, mpt):
    """A 4-span continuous beam (16 members, frame2d) pinned at its left end, on vertical springs at the
    other three supports, with a point mass at each mid-span node."""
    X = np.c_[np.linspace(0, 16, 17), np.zeros(17)]
    m = np.c_[np.arange(16), np.arange(1, 17)]
    model = su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=[(0, "ux"), (0, "uy")])
    for j, node in enumerate((4, 8, 12, 16)):
        model = model.with_group(su.spring_group(f"s{j}", [model.full_dof(node, "uy")], k=[k[j]], param=f"k{j}"))
    at = [[model.full_dof(n, "ux"), model.full_dof(n, "uy")] for n in (2, 6, 10, 14)]
    return model.with_group(su.mass_group("pts", at, [mpt] * 4))


def _spring_beam_case(seed, noise):
    rng = np.random.default_rng(seed)
    k0 = np.full(4, 5e7)
    E, k = np.full(16, E0), k0.copy()
    E[rng.integers(16)] *= rng.uniform(0.5, 0.8)
    k[rng.integers(4)] *= rng.uniform(0.2, 0.5)
    truth, model = _spring_beam(E, k, 800.0), _spring_beam(E0, k0, 800.0)
    dofs = [(int(n), "uy") for n in sorted(rng.choice(np.arange(1, 17), 10, replace=False))]
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, dofs, 8), dofs=dofs, **hp.noisy(noise, seed))
    res = su.update(model, data, parameters=["E", "k0", "k1", "k2", "k3"])
    t = {"E": E / E0 - 1}
    t.update({f"k{j}": [k[j] / k0[j] - 1] for j in range(4)})
    return res, t, noise, truth


def _sprung_building(E, k):
    X, m, fixed = building_geometry()
    model = building(E, fixed_dirs=[(i, d) for i in fixed for d in ("ux", "uy", "uz", "rz")])
    for j, i in enumerate(fixed):
        model = model.with_group(su.spring_group(f"b{j}", [model.full_dof(i, "rx"), model.full_dof(i, "ry")],
                                                 k=[k[j], k[j]], param=f"b{j}"))
    return model


def _sprung_case(seed, noise):
    rng = np.random.default_rng(seed)
    X, m, fixed = building_geometry()
    k0 = np.full(len(fixed), 4 * E0 * I0 / 3.2)
    E, k = np.full(len(m), E0), k0.copy()
    E[rng.integers(len(m))] *= rng.uniform(0.5, 0.8)
    k[rng.integers(len(fixed))] *= rng.uniform(0.2, 0.5)
    truth, model = _sprung_building(E, k), _sprung_building(E0, k0)
    dofs = _floor_sensors(rng, 18)
    data = su.ModalData.from_model(truth, modes=hp.seen_modes(truth, dofs, 8), dofs=dofs, **hp.noisy(noise, seed))
    names = [f"b{j}" for j in range(len(fixed))]
    res = su.update(model, data, parameters=["E"] + names)
    t = {"E": E / E0 - 1}
    t.update({nm: np.full(2, k[j] / k0[j] - 1) for j, nm in enumerate(names)})     # rx and ry springs
    return res, t, noise, truth


def mixed(seed):
    """Element fields and part factors in one call: a 4-span beam on three vertical springs with point
    masses (E of one of 16 members x 0.5-0.8 and one spring x 0.2-0.5; 10 uy sensors, 8 modes); the 3D
    building on rotational base springs (6 parts; one member and one spring changed; 18 sensors).
    Scored by ``heldout_probes.verdict``."""
    rows = []
    _series("mixed beam on springs + masses", _spring_beam_case, range(seed, seed + 2), rows)
    _series("mixed building on base springs", _sprung_case, range(seed, seed + 2), rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ discover on new structures
def discover3d(seed):
    """``su.discover`` on the 3D building: a 4 t mass at a floor node, a column base whose rx / ry are a
    spring (0.2 x 4EI/h) instead of a clamp; on the P1 arch: a lumped mass (3 % of the total) at a node.
    Right: the true effect named alone (``heldout_probes._discover_case``)."""
    rows = []
    model = building()
    X, m, fixed = building_geometry()
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        node = int(rng.choice([i for i in range(len(X)) if i not in fixed]))
        at = [[model.full_dof(node, d) for d in ("ux", "uy", "uz")]]
        truth = model.with_group(su.mass_group("a", at, [4000.0]))
        dofs = _floor_sensors(rng, 18)
        for noise in (0, 1):
            v, dt = hp._discover_case(f"discover3d building floor mass seed {s}", model, truth, dofs, range(6),
                                      [("added_mass", (node,))], noise, s)
            rows.append((_v(v), dt))
        foot = int(rng.choice(fixed))
        kt = 0.2 * 4 * E0 * I0 / 3.2
        soft = building(fixed_dirs=[(i, d) for i in fixed for d in ("ux", "uy", "uz", "rx", "ry", "rz")
                                    if i != foot or d in ("ux", "uy", "uz", "rz")])
        soft = soft.with_group(su.spring_group("f", [soft.full_dof(foot, "rx"), soft.full_dof(foot, "ry")],
                                               k=[kt, kt]))
        for noise in (0, 1):
            data = su.ModalData.from_model(soft, modes=range(6), dofs=dofs, **hp.noisy(noise, s, 0.002))
            rep, dt = hp.quiet(su.discover, model, data)
            got = [(e.kind, tuple(e.location)) for e in rep.effects]
            ok = len(got) == 1 and got[0][0] == "support_spring" and foot in got[0][1]
            v = "right" if ok else ("honest" if rep.status in hp.HONEST else "WRONG")
            rows.append((v, dt))
            print(f"discover3d building flexible column base at node {foot} seed {s} noise {noise}: {rep.status} {v} "
                  f"found {got}; {dt:.1f} s", flush=True)
    a = arch()
    total = float(a.M().diagonal().sum()) / 2
    for s in range(seed, seed + 2):
        rng = np.random.default_rng(s)
        node = int(rng.choice(np.flatnonzero(a.points[:, 1] > 0.2)))
        at = [[a.full_dof(node, "ux"), a.full_dof(node, "uy")]]
        truth = a.with_group(su.mass_group("a", at, [0.03 * total]))
        for noise in (0, 1):
            v, dt = hp._discover_case(f"discover3d arch lumped mass seed {s}", a, truth, hp.free_sensors(a, 24, rng),
                                      range(6), [("added_mass", (node,))], noise, s)
            rows.append((_v(v), dt))
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ close modes (discover)
def close_tower(seed):
    """``su.discover`` on a 1 x 1 bay, 4-storey square-plan frame3d tower whose two bending pairs lie
    0.13-0.16 % apart (Iz 0.6 % above Iy) or 0.5-0.6 % apart (Iz 2.5 % above): a column's E x 0.85-0.95,
    10 sensors, 6 modes. Close modes with distinct shapes: the pairs' in-plane angle carries where the
    column is. Right: the column named alone (``heldout_probes._discover_case``)."""
    rows = []
    X, m, fixed = hp.space_frame(1, 1, 4, 4.0, 3.0)
    col = [k for k, (a, b) in enumerate(m) if np.allclose(X[a, :2], X[b, :2])]
    for iz in (8.05e-5, 8.2e-5):
        mk = lambda E, iz=iz: su.frame3d(X, m, E=E, A=A0, Iy=I0, Iz=iz, nu=0.3, rho=RHO, fixed=fixed)   # noqa: E731
        for s in range(seed, seed + 4):
            rng = np.random.default_rng(s)
            E = np.full(len(m), E0)
            j = int(rng.choice(col[:8]))
            E[j] *= rng.uniform(0.85, 0.95)
            free = [i for i in range(len(X)) if i not in fixed]
            dofs = [(int(n), str(d)) for n in free for d in ("ux", "uy")]
            dofs = [dofs[i] for i in sorted(rng.choice(len(dofs), 10, replace=False))]
            for noise in (0, 1):
                v, dt = hp._discover_case(f"close-tower Iz/Iy {iz / I0:.4f} seed {s} column {j} x {E[j] / E0:.2f}",
                                          mk(E0), mk(E), dofs, range(6), [("stiffness_change", (j,))], noise, s)
                rows.append((_v(v), dt))
    hp.tally_cont(rows)
    return rows


CLASSES = {"building": building_class, "tower": tower_class, "curved": curved, "data-kinds": data_kinds,
           "calls": calls, "mixed": mixed, "discover3d": discover3d,
           "close-tower": close_tower}

if __name__ == "__main__":
    print(os.popen("uptime").read().strip(), flush=True)
    CLASSES[sys.argv[1]](int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    print(os.popen("uptime").read().strip(), flush=True)
