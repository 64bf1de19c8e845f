# ruff: noqa: B023  (every lambda below is called at once, inside its loop iteration)
"""Held-out probes, round 7: shapes, materials, supports, data forms and front doors no earlier round built.

Each case builds a separate truth model and gives the default call (``su.update(model, data,
parameters=[...])`` or ``su.discover(model, data)``) only the analytical model and the data,
noise-free and with 1 % shape / 0.1 % frequency noise (0.2 % for discover; standard deviations
given); seeds 0 and 1. One line per case and a tally per class.

The verdict rule, the same for every class (``RULE`` below, printed by the script):

* *right*: the answer matches the truth. Skeletal / part factors: every changed factor within 1e-3
  (noise-free) or 12 % (noisy) of its truth and nothing else above 0.05 (``heldout_probes.verdict``).
  Continua: the share of sum |change| in the truth patch + one ring >= 0.7 (0.5 noisy) and the
  patch's mean change 0.5-1.5 x the truth (``heldout_probes.update_case`` / ``multi_case``).
  Discover: the true effect named alone. Data given in another form (out of order): the same answer
  as the plain call (changes within 1e-4); through a file (6 digits): every row read and right as above.
* *honest*: not right, and the status says so (``not_identifiable``, ``stalled``, ``max_iter``,
  ``time_limit``), or a ValueError that names the problem; noisy, ``converged`` with a BIC no worse
  than the truth's (the data cannot prefer the truth) counts here too: BIC = chi2 + 2 k ln n_obs,
  chi2 the status's (close modes clustered at the start model), k the distinct nonzero changes.
* *WRONG*: ``converged`` (or an effect named) on a wrong answer, a crash other than a ValueError,
  a NaN, a silent drop of given data, or words that contradict the numbers.

    python benchmarks/heldout_round7.py solids [seed]      Hex1 / Hex2 L-brackets and a Hex1 plate with a hole:
                                                            a soft patch; rho +50 % only (mass=True)
    python benchmarks/heldout_round7.py two-mat [seed]     Q2 and P2 plates of two materials (E and rho x 0.35 in
                                                            one half): a soft patch in either material; rho only
    python benchmarks/heldout_round7.py face-spring [seed] a Hex1 block clamped at one end and sprung on its other
                                                            end face: the springs x 0.4 (update ["E", "kface"]),
                                                            an E patch with the springs right
    python benchmarks/heldout_round7.py data-forms [seed]  frames: translations + rotations measured, one
                                                            direction only (3D), modes out of order, 8 modes at
                                                            4 sensors, frequencies only (no shapes)
    python benchmarks/heldout_round7.py front-doors [seed] a P1 plate as zone matrices (from_matrices) and its
                                                            data through a pyuff-written UFF file
    python benchmarks/heldout_round7.py discover7 [seed]   su.discover on the Hex1 L-bracket and the two-material
                                                            Q2 plate: a lumped mass; a healthy model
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
RULE = __doc__.split("(``RULE`` below, printed by the script):")[1].split("    python")[0].strip()


def _v(v):
    return "WRONG" if v == "wrong" else ("honest" if v == "noise" else v)


def _series(label, case, seeds, rows, noises=(0, 1)):
    for noise in noises:
        for s in seeds:
            v, dt = run_case(f"{label} seed {s} noise {noise}", case, s, noise)
            rows.append((_v(v), dt))


def _regions_count(changes):
    """The number of distinct nonzero change values (a region's factor counts once)."""
    c = np.concatenate([np.asarray(v, float).ravel() for v in changes.values()])
    return int(np.unique(np.round(c[np.abs(c) > 1e-9], 6)).size)


def noise_limited(res, truth_model, truth_changes):
    """Noisy, ``converged``: the result's BIC (chi2 + 2 k ln n_obs, k its distinct change values) no
    worse than the truth model's (k the truth's distinct change values): the data cannot prefer the truth."""
    from skfem_update.objective import WhitenedModalMisfit
    mis = WhitenedModalMisfit(res.data, 1e-3, 1e-2, start_clusters=True)     # the status's chi2
    mis(res.initial_model)                                                    # close clusters fixed at the start
    pen = 2 * np.log(mis.n_obs)
    return bool(mis(res.model) + pen * _regions_count(res.changes)
                <= mis(truth_model) + pen * _regions_count(truth_changes))


def run_case(label, fn, *a):
    """``heldout_probes.run_case`` with the rule's noise-limited clause (:func:`noise_limited`) for a
    WRONG on noisy data; the case is run once more to score it (the same seeded data)."""
    v, dt = hp.run_case(label, fn, *a)
    if v == "wrong" and a and a[-1]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res, t, noise, truth = fn(*a)
        if res.status == "converged" and noise_limited(res, truth, t):
            print("   (counted honest: noise-limited, the result's BIC no worse than the truth's)", flush=True)
            return "honest", dt
    return v, dt


def update_case(label, model, truth, patch, change, param, modes, dofs, noise, seed, rows):
    """``heldout_probes.update_case`` with the rule's noise-limited clause for a WRONG on noisy data."""
    hp.update_case(label, model, truth, patch, change, param, modes, dofs, noise, seed, rows)
    if not (noise and rows[-1][0] == "WRONG"):
        return
    data = su.ModalData.from_model(truth, modes=modes, dofs=dofs, **hp.noisy(noise, seed))
    res, _ = hp.quiet(su.update, model, data, parameters=[param], mass=param == "rho")
    t = {param: truth.parameters[param] / model.parameters[param] - 1}
    if res.status == "converged" and noise_limited(res, truth, t):
        rows[-1] = ("honest",) + tuple(rows[-1][1:])
        print("   (counted honest: noise-limited, the result's BIC no worse than the truth's)", flush=True)


# ------------------------------------------------------------------ solids of non-box shape
def l_bracket(elem_name="Hex1", n=1):
    """An L-shaped bracket (a 2 x 2 x 0.4 block less its upper right 1.4 x 1.4 corner: 102 cells),
    clamped on the wall x = 0 (the upright), the foot y < 0.6 standing out to x = 2; ``n`` cells per
    0.2."""
    import skfem
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, 2, 10 * n + 1), np.linspace(0, 2, 10 * n + 1),
                                     np.linspace(0, 0.4, 2 * n + 1))
    c = mesh.p[:, mesh.t].mean(axis=1)
    mesh = mesh.remove_elements(np.flatnonzero((c[0] > 0.6) & (c[1] > 0.6)))
    elem = skfem.ElementHex1() if elem_name == "Hex1" else skfem.ElementHex2()
    return hp.continuum(mesh, elem, lambda b: hp.on(b, 0, 0.0))


def holed_plate():
    """A Hex1 plate 2 x 1 x 0.1 (20 x 10 x 1 cells) with a hole of radius 0.25 at (1.2, 0.5), clamped
    at x = 0."""
    import skfem
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, 2, 21), np.linspace(0, 1, 11), np.linspace(0, 0.1, 2))
    c = mesh.p[:, mesh.t].mean(axis=1)
    mesh = mesh.remove_elements(np.flatnonzero(np.hypot(c[0] - 1.2, c[1] - 0.5) < 0.25))
    return hp.continuum(mesh, skfem.ElementHex1(), lambda b: hp.on(b, 0, 0.0))


def solids(seed):
    """Hex1 L-bracket (102 cells), Hex2 L-bracket (the same 102 cells, 27 nodes each), a Hex1 plate
    with a hole: a soft patch (E x 0.5-0.7, 6 cells; 3 for Hex2);
    on the Hex1 L-bracket also rho +50 % in a patch with ``["rho"]``, ``mass=True``. 30 sensors, 6
    modes. Scored by ``heldout_probes.update_case``."""
    rows = []
    for name, model, n, rho in (("Hex1 L-bracket", l_bracket("Hex1"), 6, True),
                                ("Hex2 L-bracket", l_bracket("Hex2"), 3, False),
                                ("Hex1 plate with a hole", holed_plate(), 6, False)):
        for s in range(seed, seed + 2):
            rng = np.random.default_rng(s)
            c = hp.centroids(model)
            far = c[:, 0] > 0.3
            at = c[rng.choice(np.flatnonzero(far))]
            patch = hp.nearest(model, at, n)
            f = rng.uniform(0.5, 0.7)
            dofs = hp.free_sensors(model, 30, rng)
            where = np.round(c[patch].mean(0), 2).tolist()
            for noise in (0, 1):
                update_case(f"solids {name} ({model.nelements} cells, {model.ndofs} DOF) seed {s} E x {f:.2f} "
                               f"at {where}", model, hp.changed(model, "E", patch, f), patch, f - 1, "E", range(6),
                               dofs, noise, s, rows)
                if rho:
                    update_case(f"solids {name} seed {s} rho x 1.5 at {where}", model,
                                   hp.changed(model, "rho", patch, 1.5), patch, 0.5, "rho", range(6), dofs, noise, s,
                                   rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ two materials
def two_material_plate(elem_name):
    """A 2 x 1 plane-stress plate clamped at x = 0 whose right half (x > 1) is a second material
    (E and rho x 0.35, aluminium against steel); Q2 on 12 x 6 quads or P2 on 12 x 6 x 2 triangles."""
    import skfem
    if elem_name == "Q2":
        mesh = skfem.MeshQuad.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 1, 7))
        elem = skfem.ElementQuad2()
    else:
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 1, 7))
        elem = skfem.ElementTriP2()
    basis = skfem.Basis(mesh, skfem.ElementVector(elem))
    c = mesh.p[:, mesh.t].mean(axis=1)
    f = np.where(c[0] > 1.0, 0.35, 1.0)
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 7e10 / 0.35 * f,
                                                                               "rho": 2700 / 0.35 * f},
                                         fixed_dofs=hp.on(basis, 0, 0.0))


def two_mat(seed):
    """Q2 and P2 plates of two materials: E x 0.5-0.7 in an 8-cell patch of either material (seed 0 in
    the steel half, seed 1 across into the aluminium half), rho x 1.5 in a patch with ``["rho"]``; 24
    sensors, 6 modes. Scored by ``heldout_probes.update_case``."""
    rows = []
    for name in ("Q2", "P2"):
        model = two_material_plate(name)
        for s in range(seed, seed + 2):
            rng = np.random.default_rng(s)
            at = np.array([rng.uniform(0.3, 0.9) if s % 2 == 0 else rng.uniform(1.1, 1.8), rng.uniform(0.2, 0.8)])
            patch = hp.nearest(model, at, 8 if name == "P2" else 4)
            f = rng.uniform(0.5, 0.7)
            dofs = hp.free_sensors(model, 24, rng)
            for noise in (0, 1):
                update_case(f"two-mat {name} seed {s} E x {f:.2f} at {np.round(at, 2).tolist()}", model,
                               hp.changed(model, "E", patch, f), patch, f - 1, "E", range(6), dofs, noise, s, rows)
                update_case(f"two-mat {name} seed {s} rho x 1.5 at {np.round(at, 2).tolist()}", model,
                               hp.changed(model, "rho", patch, 1.5), patch, 0.5, "rho", range(6), dofs, noise, s,
                               rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ a sprung solid face
def sprung_block(kf=1.0, E=None):
    """A Hex1 block 2 x 0.4 x 0.4 (10 x 2 x 2 cells) clamped at x = 0, its end face x = 2 on grounded
    springs in uy and uz (the face's 9 nodes; one factor ``kface`` for them all, a MatrixGroup), E = 1."""
    import skfem
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, 2, 11), np.linspace(0, 0.4, 3), np.linspace(0, 0.4, 3))
    model = hp.continuum(mesh, skfem.ElementHex1(), lambda b: hp.on(b, 0, 0.0))
    if E is not None:
        model = model.with_parameters(E=E)
    face = np.flatnonzero(np.isclose(model.points[:, 0], 2.0))
    idx = [model.full_dof(int(n), d) for n in face for d in ("uy", "uz")]
    n = model.full2free.size
    K = sp.csr_matrix((np.full(len(idx), 0.05), (idx, idx)), shape=(n, n))
    grp = su.MatrixGroup(name="face", params={"kface": np.array([kf])}, K_parts={"kface": K}, M_parts={})
    return model.with_group(grp)


def _face_case(seed, noise, kind, rows):
    """One case; scored by the rule for a continuum field and a part factor: the face factor within
    1e-3 (12 % noisy) of its truth, or within 0.05 of 0 when right; the E field located
    (``heldout_probes._located``) when it is wrong, else left alone (its volume-weighted mean |change|
    <= 0.01, 0.05 noisy)."""
    from skfem_update.model.geometry import element_measures
    rng = np.random.default_rng(seed)
    model = sprung_block()
    E = np.ones(model.nelements)
    patch, kf = None, 0.4 if kind == "springs" else 1.0
    if kind == "patch":
        c = hp.centroids(model)
        patch = hp.nearest(model, c[rng.integers(len(c))], 4)
        E[patch] = rng.uniform(0.5, 0.7)
    truth = sprung_block(kf=kf, E=E)
    dofs = hp.free_sensors(model, 24, rng)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    try:
        res, dt = hp.quiet(su.update, model, data, parameters=["E", "kface"])
    except Exception as exc:  # noqa: BLE001
        rows.append(("honest" if isinstance(exc, ValueError) else "WRONG", 0.0))
        print(f"face-spring {kind} seed {seed} noise {noise}: {rows[-1][0]} {type(exc).__name__}: {exc}", flush=True)
        return
    k = float(res.changes["kface"][0])
    ok = abs(k - (kf - 1)) <= (1e-3 if not noise else 0.12) * abs(kf - 1) + 1e-6 if kf != 1.0 else abs(k) <= 0.05
    ch = res.changes["E"]
    if patch is None:
        w = element_measures(model)
        spread = float(np.sum(w * np.abs(ch)) / np.sum(w))
        ok &= spread <= (0.05 if noise else 0.01)
        say = f"E mean |change| {spread:.4f}"
    else:
        located, share, mean = hp._located(model, ch, patch, float(E[patch][0] - 1), noise)
        ok &= located
        say = f"E share {share:.2f} mean {mean:+.3f} (truth {E[patch][0] - 1:+.3f})"
    v = "right" if ok else ("honest" if res.status in hp.HONEST else "WRONG")
    if v == "WRONG" and noise and res.status == "converged" and noise_limited(
            res, truth, {"E": E - 1, "kface": [kf - 1]}):
        v = "honest"
        say += " (noise-limited)"
    rows.append((v, dt))
    print(f"face-spring {kind} seed {seed} noise {noise}: {res.method:13s} {res.status:16s} {v:6s} kface {k:+.3f} "
          f"(truth {kf - 1:+.3f}), {say}; {dt:.1f} s", flush=True)


def face_spring(seed):
    """A Hex1 block clamped at x = 0 and sprung (uy, uz) on its end face, one factor for the face's
    springs: the springs x 0.4 (soft support) with E right, and an E patch (x 0.5-0.7, 4 cells) with the
    springs right; ``["E", "kface"]``, 24 sensors, 6 modes (scored by :func:`_face_case`)."""
    rows = []
    for kind in ("springs", "patch"):
        for noise in (0, 1):
            for s in range(seed, seed + 2):
                _face_case(s, noise, kind, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ data forms
def _portal(seed, noise, dirs, nsens=10, modes=range(6)):
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.portal(3, 3)
    E = np.full(len(m), E0)
    E[rng.choice(len(m), 2, replace=False)] *= rng.uniform(0.5, 0.8, 2)
    free = [i for i in range(len(X)) if i not in fixed]
    labels = [(int(n), d) for n in free for d in dirs]
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), nsens, replace=False))]
    mk = lambda E: su.frame2d(X, m, E=E, A=A0, I=I0, rho=RHO, fixed=fixed)   # noqa: E731
    data = su.ModalData.from_model(mk(E), modes=modes, dofs=dofs, **hp.noisy(noise, seed))
    return mk(E0), data, {"E": E / E0 - 1}, mk(E)


def _building3d(seed, noise, dirs):
    rng = np.random.default_rng(seed)
    X, m, fixed = hp.space_frame(2, 1, 3, 4.0, 3.0)
    E = np.full(len(m), E0)
    E[rng.integers(len(m))] *= rng.uniform(0.5, 0.8)
    mk = lambda E: su.frame3d(X, m, E=E, A=A0, Iy=I0, Iz=6e-5, nu=0.3, rho=RHO, fixed=fixed)   # noqa: E731
    free = [i for i in range(len(X)) if i not in fixed]
    dofs = [(int(n), dirs[0]) for n in rng.choice(free, 12, replace=False)]
    data = su.ModalData.from_model(mk(E), modes=hp.seen_modes(mk(E), dofs, 6), dofs=dofs, **hp.noisy(noise, seed))
    return mk(E0), data, {"E": E / E0 - 1}, mk(E)


def _freq_only(label, seed, rows):
    """A 6-storey shear building from matrices, 6 story factors, all 6 frequencies and no shapes."""
    n = 6
    k = 2e8 * np.linspace(1, 0.5, n)
    names = [f"story{j + 1}" for j in range(n)]
    f = np.ones(n)
    f[np.random.default_rng(seed).integers(n)] = 0.7
    model = su.ParametricModel.from_matrices(hp.chain_parts(n, k), mass=sp.diags(np.full(n, 2e5)), names=names)
    truth = su.ParametricModel.from_matrices(hp.chain_parts(n, k * f), mass=sp.diags(np.full(n, 2e5)), names=names)
    fr = su.ModalData.from_model(truth, modes=range(n), dofs=[(0, "u")]).frequencies_hz
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = su.ModalData(frequencies_hz=fr, shapes=np.zeros((0, n)), dofs=())
            res = su.update(model, data, parameters=names)
        v = _v(hp.verdict(res, {nm: [f[j] - 1] for j, nm in enumerate(names)}, 0, truth))
        say = f"{res.method} {res.status} {res.status_reason[:120]}"
    except ValueError as exc:
        words = str(exc)
        v = "honest" if ("frequenc" in words and "shape" in words and "no " in words) else "WRONG"
        say = f"ValueError {words[:220]}"
    rows.append((v, 0.0))
    print(f"{label} seed {seed}: {v:6s} {say}", flush=True)
    one = su.ModalData(frequencies_hz=fr, shapes=np.ones((1, n)), dofs=[(n - 1, "u")])    # the way the words give
    t = {nm: [f[j] - 1] for j, nm in enumerate(names)}
    v, dt = hp.run_case(f"{label}, as the words say (1.0 at the roof) seed {seed}",
                        lambda: (su.update(model, one, parameters=names), t, 0, truth))
    rows.append((_v(v), dt))


def _upd(build):
    """A case function: ``build(seed, noise)`` -> (model, data, truth changes, truth model), the default update."""
    def case(s, n):
        model, data, t, truth = build(s, n)
        return su.update(model, data, ["E"]), t, n, truth
    return case


def data_forms(seed):
    """Frames, data in forms a test gives: translations and rotations measured together (ux, uy, rz at
    10 DOF of a 3 x 3 portal; verdict); one direction only (ux at 12 nodes of a 3D frame; verdict);
    the modes given out of order (the columns of the plain data permuted; the plain answer); 8 modes at
    4 sensors (verdict); frequencies only, no shapes (a shear building; right when solved, honest when
    refused with words saying shapes are missing, WRONG when refused with words that misname the data;
    then the way the words give, verdict)."""
    rows = []
    _series("data-forms ux+uy+rz sensors", _upd(lambda s, n: _portal(s, n, ("ux", "uy", "rz"))), range(seed, seed + 2),
            rows)
    _series("data-forms 3D frame, ux only", _upd(lambda s, n: _building3d(s, n, ("ux",))), range(seed, seed + 2), rows)
    _series("data-forms 8 modes at 4 sensors", _upd(lambda s, n: _portal(s, n, ("ux", "uy"), nsens=4, modes=range(8))),
            range(seed, seed + 2), rows)
    for s in range(seed, seed + 2):
        for noise in (0, 1):
            model, data, t, truth = _portal(s, noise, ("ux", "uy"))
            ref, _ = hp.quiet(su.update, model, data, ["E"])
            p = np.random.default_rng(s).permutation(data.n_modes)
            while np.all(p == np.arange(data.n_modes)):
                p = np.roll(p, 1)
            shuf = dataclasses.replace(data, frequencies_hz=data.frequencies_hz[p], shapes=data.shapes[:, p],
                                       shape_std=None if data.shape_std is None else data.shape_std[:, p],
                                       frequency_std=None if data.frequency_std is None else data.frequency_std[p],
                                       names=tuple(data.names[i] for i in p) if data.names else ())
            res, _ = hp.quiet(su.update, model, shuf, ["E"])
            hp._same_as(f"data-forms modes out of order {p.tolist()} seed {s} noise {noise}", res, ref, rows)
        _freq_only("data-forms frequencies only (no shapes)", s, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ front doors
def zone_matrices(model, nzx=4, nzy=2):
    """The plate's stiffness as one matrix per zone (nzx x nzy rectangles), assembled by scikit-fem as
    another code would export them (on the free DOF: the clamp already applied), and its mass matrix:
    the ``from_matrices`` front door."""
    c = hp.centroids(model)
    zx = np.minimum((c[:, 0] / 2 * nzx).astype(int), nzx - 1)
    zy = np.minimum((c[:, 1] * nzy).astype(int), nzy - 1)
    zone = zx * nzy + zy
    parts = []
    for z in range(nzx * nzy):
        E = np.where(zone == z, model.parameters["E"], 0.0)
        Kz = model.with_parameters(E=E).K()
        parts.append(Kz)
    return parts, model.M(), zone


def _matrices_case(seed, noise):
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 17), np.linspace(0, 1, 9))
    plate = hp.continuum(mesh, skfem.ElementTriP1(), lambda b: hp.on(b, 0, 0.0))
    rng = np.random.default_rng(seed)
    parts, M, zone = zone_matrices(plate)
    names = [f"zone{z}" for z in range(len(parts))]
    f = np.ones(len(parts))
    f[rng.integers(len(parts))] = rng.uniform(0.5, 0.8)
    mk = lambda f: su.ParametricModel.from_matrices([p * fj for p, fj in zip(parts, f, strict=True)], mass=M,  # noqa: E731
                                                    names=names)
    truth = mk(f)
    dofs = [int(i) for i in sorted(rng.choice(truth.ndofs, 20, replace=False))]
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    return su.update(mk(np.ones(len(parts))), data, names), {nm: [f[j] - 1] for j, nm in enumerate(names)}, noise, \
        truth


def _uff_case(seed, noise, rows):
    """P1 plate data written with pyuff (15 / 55, mm, 3 translations per node) and read by
    ``ModalData.from_uff(model=..., length_scale=1e-3)``: every row read, the patch located (the file
    holds 6 digits, so the answer is not the plain call's to 1e-4; the difference is printed)."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 17), np.linspace(0, 1, 9))
    plate = hp.continuum(mesh, skfem.ElementTriP1(), lambda b: hp.on(b, 0, 0.0))
    rng = np.random.default_rng(seed)
    patch = hp.nearest(plate, np.array([rng.uniform(0.5, 1.6), rng.uniform(0.2, 0.8)]), 8)
    truth = hp.changed(plate, "E", patch, 0.6)
    dofs = hp.free_sensors(plate, 24, rng)
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **hp.noisy(noise, seed))
    ref, _ = hp.quiet(su.update, plate, data, ["E"])
    with tempfile.TemporaryDirectory() as tmp:
        p = os.path.join(tmp, "plate.uff")
        try:
            hp._pyuff_write(p, truth, data, frf=False)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                rd = su.ModalData.from_uff(p, model=plate, length_scale=1e-3)
            extra = {} if data.shape_std is None else dict(shape_std=_aligned(data, rd, data.shape_std),
                                                            frequency_std=data.frequency_std)
            res, dt = hp.quiet(su.update, plate, dataclasses.replace(rd, **extra), ["E"])
            located, share, mean = hp._located(plate, res.changes["E"], patch, -0.4, noise)
            d = float(np.max(np.abs(res.changes["E"] - ref.changes["E"])))
            v = hp.classify(located and rd.n_measured == data.n_measured, res.status)
            rows.append((v, dt))
            print(f"front-doors pyuff UFF -> from_uff, P1 plate seed {seed} noise {noise}: {res.method} {res.status} "
                  f"{v} rows read {rd.n_measured} of {data.n_measured}, share {share:.2f} mean {mean:+.3f} (truth "
                  f"-0.400), largest difference to the plain call {d:.2g} (the file's digits: "
                  f"{np.max(np.abs(rd.frequencies_hz / data.frequencies_hz - 1)):.1g} in the frequencies); "
                  f"{res.status_reason[-90:]}", flush=True)
        except Exception as exc:  # noqa: BLE001
            rows.append(("honest" if isinstance(exc, ValueError) else "WRONG", 0.0))
            print(f"front-doors pyuff UFF seed {seed} noise {noise}: {rows[-1][0]} {type(exc).__name__}: "
                  f"{str(exc)[:200]}", flush=True)


def _aligned(data, rd, std):
    """``std`` (rows of ``data.dofs``) in the row order of the read data ``rd`` (unmeasured rows: 1)."""
    where = {d: i for i, d in enumerate(data.dofs)}
    out = np.ones((rd.n_measured, std.shape[1]))
    for j, d in enumerate(rd.dofs):
        if d in where:
            out[j] = std[where[d]]
    return out


def front_doors(seed):
    """A P1 plate (256 triangles) given as 8 zone stiffness matrices and its mass matrix
    (``from_matrices``, sensors as free-DOF indices): one zone x 0.5-0.8 (verdict); the plate's data
    written by pyuff (datasets 15 / 55 in mm, 3 translations per node, unmeasured directions 0) and
    read by ``from_uff(model=..., length_scale=1e-3)``: every row read and the patch located."""
    rows = []
    _series("front-doors zone matrices (from_matrices)", _matrices_case, range(seed, seed + 2), rows)
    for s in range(seed, seed + 2):
        for noise in (0, 1):
            _uff_case(s, noise, rows)
    hp.tally_cont(rows)
    return rows


# ------------------------------------------------------------------ discover
def discover7(seed):
    """``su.discover`` on the Hex1 L-bracket (a lumped mass of 5 % of the total at a node of the
    foot) and on the two-material Q2 plate (a lumped mass of 5 % at a node of either half), and on
    each model healthy; 24 sensors, 6 modes. Right: the true effect alone, or "no missing effect"."""
    rows = []
    for name, model in (("Hex1 L-bracket", l_bracket("Hex1")), ("Q2 two-material plate", two_material_plate("Q2"))):
        total = float(model.M().diagonal().sum()) / model.points.shape[1]
        comps = model.dof_names[:model.points.shape[1]]
        for s in range(seed, seed + 2):
            rng = np.random.default_rng(s)
            pts = model.points
            cand = np.flatnonzero(pts[:, 0] > 0.5)
            node = int(rng.choice(cand))
            at = [[model.full_dof(node, d) for d in comps]]
            truth = model.with_group(su.mass_group("a", at, [0.05 * total]))
            dofs = hp.free_sensors(model, 24, rng)
            for noise in (0, 1):
                v, dt = hp._discover_case(f"discover7 {name} lumped mass seed {s}", model, truth, dofs, range(6),
                                          [("added_mass", (node,))], noise, s)
                rows.append((_v(v), dt))
            v, dt = hp._discover_case(f"discover7 {name} healthy seed {s}", model, model, dofs, range(6), [], 1, s)
            rows.append((_v(v), dt))
    hp.tally_cont(rows)
    return rows


CLASSES = {"solids": solids, "two-mat": two_mat, "face-spring": face_spring, "data-forms": data_forms,
           "front-doors": front_doors, "discover7": discover7}

if __name__ == "__main__":
    print(os.popen("uptime").read().strip(), flush=True)
    print("Verdict rule:", RULE, flush=True)
    CLASSES[sys.argv[1]](int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    print(os.popen("uptime").read().strip(), flush=True)
