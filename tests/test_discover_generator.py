"""Seeded generator of hidden-effect cases for su.discover: kinds x structures x noise x sensors.

Every case builds a *truth* model from the analytical one with one hidden effect drawn by a
seeded generator (kind, location, magnitude), places sensors on the **analytical** model by
effective independence, and gives ``discover`` only the analytical model and the data. The truth
is used only for scoring. Structures: the paper cantilever (2D frame), the paper truss, a
three-span continuous beam on rollers (2D frame), a 3D portal frame, and a from_forms plane-stress
plate (scikit-fem MeshTri). ``test_generator_study`` (slow) prints the confusion table (true kind
vs named kind) and the rates; the fast test runs a few drawn cases.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.discovery.library import element_sizes, library
from skfem_update.discovery.library import joint_sites
from skfem_update.model.skeletal import mass_group, spring_group, with_joint_release

EQUIVALENT = {"global_stiffness_change": "global_mass_change", "global_mass_change": "global_stiffness_change"}


# ------------------------------------------------------------------ structures
def cantilever():
    return su.paper_cantilever2d()


def truss():
    return su.paper_truss()


def continuous_beam():
    x = np.linspace(0.0, 300.0, 31)
    nodes = np.c_[x, 0 * x]
    members = np.c_[np.arange(30), np.arange(1, 31)]
    fixed = [(0, "ux"), (0, "uy"), (10, "uy"), (20, "uy"), (30, "uy")]
    return su.frame2d(nodes, members, E=3.0e7, A=4.0, I=2.0, rho=7.3e-4, fixed=fixed)


def frame3d():
    h, w = 100.0, 80.0
    nodes = np.array([[0, 0, 0], [0, 0, h / 2], [0, 0, h], [w / 2, 0, h], [w, 0, h], [w, 0, h / 2], [w, 0, 0],
                      [0, w, 0], [0, w, h], [w, w, h], [w, w, 0]], float)
    members = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [7, 8], [8, 9], [9, 10], [2, 8], [4, 9]])
    return su.frame3d(nodes, members, E=3.0e7, A=3.0, Iy=2.0, Iz=1.5, nu=0.3, rho=7.3e-4, fixed=[0, 6, 7, 10])


def plate():
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2.0, 41), np.linspace(0, 0.5, 11))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 7e10, "rho": 2700.0},
                                         fixed_dofs=fixed)


STRUCTURES = {"cantilever": (cantilever, 5, [(i, "uy") for i in range(1, 21)]),
              "truss": (truss, 6, None),
              "continuous_beam": (continuous_beam, 5, [(i, "uy") for i in range(31) if i % 10]),
              "frame3d": (frame3d, 6, None),
              "plate": (plate, 6, None)}
_CACHE: dict = {}


def structure(name):
    if name not in _CACHE:
        _CACHE[name] = STRUCTURES[name][0]()
    return _CACHE[name]


# ------------------------------------------------------------------ hidden effects
def hide(model, kind, rng):
    """(truth model, truth dict) with one effect of ``kind`` drawn by ``rng``."""
    P = model.parameters
    if kind == "support_spring":
        j = int(rng.choice(np.flatnonzero(model.fixed)))
        node, k = np.argwhere(model.dof_table == j)[0]
        lab = (int(node), model.dof_names[int(k)])
        kd = library(model, ["support_spring"], with_directions=False, only={("support_spring", lab)})[0].log_ref
        kval = float(kd * 10 ** rng.uniform(-1.3, -0.3))
        t = model.with_released([lab]).with_group(spring_group("t", [j], k=kval, param="k_t"))
        return t, dict(kind=kind, location=lab, magnitude=kval)
    if kind == "added_mass":
        free_nodes = [n for n in range(model.nnodes) if not model.fixed[model.dof_table[n, 0]]]
        n = int(rng.choice(free_nodes))
        m = float(model.total_mass() * rng.uniform(0.03, 0.12))
        dofs = [int(model.dof_table[n, model.dof_names.index(d)]) for d in model.dof_names if d.startswith("u")]
        return model.with_group(mass_group("t", [dofs], m, param="m_t")), dict(kind=kind, location=(n,), magnitude=m)
    if kind == "ground_spring":
        free = np.flatnonzero(~model.fixed)
        j = int(rng.choice(free))
        node, k = np.argwhere(model.dof_table == j)[0]
        lab = (int(node), model.dof_names[int(k)])
        kd = library(model, ["ground_spring"], with_directions=False, only={("ground_spring", lab)})[0].log_ref
        kval = float(kd * 10 ** rng.uniform(-2.0, -1.0))
        return model.with_group(spring_group("t", [j], k=kval, param="k_t")), dict(kind=kind, location=lab,
                                                                                   magnitude=kval)
    if kind in ("stiffness_change", "mass_change"):
        e = int(rng.integers(model.nelements))
        c = float(rng.choice([-1, 1]) * rng.uniform(0.25, 0.5))
        p = "E" if kind == "stiffness_change" else "rho"
        v = P[p].copy()
        v[e] *= 1 + c
        return model.with_parameters(**{p: v}), dict(kind=kind, location=(e,), magnitude=c)
    if kind == "missing_member":
        nz = int(np.sum(model.modes(8)[0] < 1e-3))
        while True:
            e = int(rng.integers(model.nelements))
            A = P["A"].copy()
            A[e] = 0.0
            t = model.with_parameters(A=A)
            if int(np.sum(t.modes(8)[0] < 1e-3)) == nz:
                return t, dict(kind=kind, location=(e,), magnitude=-1.0)
    if kind == "regional_stiffness_change":
        c = np.asarray(model.points)[np.asarray(model.cells)].mean(axis=1)
        x0 = rng.uniform(0.4, 1.6)
        y_top = bool(rng.integers(2))
        inside = (np.abs(c[:, 0] - x0) < 0.1) & ((c[:, 1] > 0.4) if y_top else (c[:, 1] < 0.1))
        els = np.flatnonzero(inside)
        E = P["E"].copy()
        E[els] *= 0.6
        return model.with_parameters(E=E), dict(kind=kind, location=tuple(int(e) for e in els), magnitude=-0.4)
    if kind == "elastic_support":
        cs = library(model, ["elastic_support"], with_directions=False)
        # the clamped edge, all translations, lumped (the last lumped one: the same truth as before the
        # consistent and per-node variants joined the library)
        cand = [c for c in cs if c.meta.get("fixed") and len(c.location) == 2][int(rng.integers(2)) * 0 - 1]
        kval = float(cand.log_ref * 10 ** rng.uniform(-1.5, -0.5))
        return cand.build(kval), dict(kind=kind, location=cand.location, magnitude=kval)
    if kind == "joint_flexibility":
        node, e = joint_sites(model)[int(rng.integers(len(joint_sites(model))))]
        ref = library(model, ["joint_flexibility"], with_directions=False,
                      only={("joint_flexibility", (node, e))})[0].log_ref
        kval = float(ref * 10 ** rng.uniform(-1.3, -0.3))
        return with_joint_release(model, node, e, kval), dict(kind=kind, location=(node, e), magnitude=kval)
    if kind in ("global_stiffness_change", "global_mass_change"):
        p = "E" if kind == "global_stiffness_change" else "rho"
        c = float(rng.choice([-1, 1]) * rng.uniform(0.03, 0.08))
        return model.with_parameters(**{p: P[p] * (1 + c)}), dict(kind=kind, location=(), magnitude=c)
    if kind is None:
        return model, dict(kind=None)
    raise ValueError(kind)


KINDS_OF = {"cantilever": ["support_spring", "added_mass", "stiffness_change", "mass_change", "ground_spring", None],
            "truss": ["missing_member", "stiffness_change", "added_mass", "mass_change", None],
            "continuous_beam": ["support_spring", "stiffness_change", "added_mass", None],
            "frame3d": ["support_spring", "stiffness_change", "added_mass", None],
            "plate": ["regional_stiffness_change", "elastic_support", None]}


#: kinds added for issue 10 (joints, global factors): drawn from their own seed, so the cases of
#: KINDS_OF stay the ones measured before
EXTRA_KINDS_OF = {"continuous_beam": ["joint_flexibility", "global_stiffness_change"],
                  "frame3d": ["joint_flexibility"],
                  "cantilever": ["global_mass_change"]}


def cases(seed=2026, extra_seed=2027):
    """The drawn cases: (structure, kind, noise, n_sensors, case seed); ``extra_seed=None``: the
    original kinds only."""
    out = _draw(KINDS_OF, seed)
    return out if extra_seed is None else out + _draw(EXTRA_KINDS_OF, extra_seed)


def _draw(kinds_of, seed):
    rng = np.random.default_rng(seed)
    out = []
    for name, kinds in kinds_of.items():
        for kind in kinds:
            for noise in (0.0, 0.01):
                ns = [8, 12] if name in ("truss", "frame3d", "plate") else [6, 8]
                # null cases at both sensor counts (false alarms are the other half of the study)
                for n in (ns if kind is None else [int(rng.choice(ns))]):
                    out.append((name, kind, noise, n, int(rng.integers(1 << 30))))
    return out


def run_case(name, kind, noise, n_sensors, seed):
    model = structure(name)
    rng = np.random.default_rng(seed)
    _, n_modes, cand = STRUCTURES[name]
    f0, _ = model.modes(n_modes + 6)
    n_rigid = int(np.sum(f0 < 1e-3 * f0.max()))
    modes = list(range(n_rigid, n_rigid + n_modes))
    # an effect the measured modes cannot see is a null case, not a hidden effect: redraw until the
    # largest frequency change is 5 standard deviations of the frequency noise that discover assumes
    # (its default frequency_tol 0.1 %) or of the noise added (0.2 % with 1 % shape noise)
    visible = 5 * max(1e-3, noise / 5)
    for _ in range(30):
        truth, hidden = hide(model, kind, rng)
        ft, _ = truth.modes(max(modes) + 1)
        if kind is None or np.max(np.abs(ft[modes] / f0[modes] - 1)) > visible:
            break
    sensors = su.place_sensors(model, n_sensors, modes=modes, candidates=cand)
    kw = dict(noise=noise, frequency_noise=noise / 5, seed=seed) if noise else {}
    data = su.ModalData.from_model(truth, modes=modes, dofs=sensors, **kw)
    t0 = time.perf_counter()
    rep = su.discover(model, data)
    sec = time.perf_counter() - t0
    row = score(model, hidden, rep, noise, sec, name)
    # the gap to the truth model itself (noise-free frequencies, scoring only): with 1 % noise the
    # frequencies measured carry 0.2 % noise, so the error against them cannot fall below that
    ft = np.sort(truth.modes(max(modes) + 1)[0][modes])
    fb = np.sort(model.modes(max(modes) + 1)[0][modes])
    fu = np.sort(rep.updated_model.modes(max(modes) + 1)[0][modes])
    b, a = float(np.max(np.abs(fb / ft - 1))), float(np.max(np.abs(fu / ft - 1)))
    row.update(true_before=b, true_after=a, true_gap_ok=True if hidden["kind"] is None else
               bool(a <= b / 10 or a < 0.002))
    return row


def score(model, hidden, rep, noise, sec, name):
    s = rep.summary()
    e = rep.effect
    named = None if e is None else e.kind
    row = dict(structure=name, true=hidden["kind"], named=named, noise=noise, seconds=sec,
               fe_before=s["max_frequency_error_before"], fe_after=s["max_frequency_error_after"])
    if hidden["kind"] is None:
        row.update(kind_ok=e is None, loc_ok=e is None, mag_ok=True, gap_ok=True, overlap=None)
        return row
    if named is not None and named == EQUIVALENT.get(hidden["kind"]):
        e = dataclasses.replace(e, kind=hidden["kind"], magnitude=1.0 / (1.0 + e.magnitude) - 1.0)   # the twin
    kind_ok = named == hidden["kind"] or EQUIVALENT.get(named) == hidden["kind"]
    overlap = None
    if hidden["kind"].startswith("regional") and kind_ok:
        a, b = set(e.location), set(hidden["location"])
        sz = element_sizes(model)
        overlap = float(sz[list(a & b)].sum() / sz[list(a | b)].sum())
        loc_ok = overlap >= 0.6
    else:
        loc_ok = kind_ok and tuple(e.location) == tuple(hidden["location"])
    mag_ok = False
    if loc_ok:
        m, t = e.magnitude, hidden["magnitude"]
        tol = 0.1 if noise == 0 else 0.3
        mag_ok = abs(m / t - 1) <= tol if hidden["kind"] in ("support_spring", "added_mass", "ground_spring",
                                                              "elastic_support", "missing_member",
                                                              "joint_flexibility") \
            else abs(m - t) <= tol * abs(t)
    b, a = row["fe_before"], row["fe_after"]
    row.update(kind_ok=kind_ok, loc_ok=loc_ok, mag_ok=mag_ok, gap_ok=bool(a <= b / 10 or a < 0.002), overlap=overlap)
    return row


def table(rows):
    kinds = sorted({str(r["true"]) for r in rows})
    named = sorted({str(r["named"]) for r in rows} | set(kinds))
    lines = ["true \\ named".ljust(28) + " ".join(n[:14].rjust(14) for n in named)]
    for k in kinds:
        cnt = [sum(1 for r in rows if str(r["true"]) == k and str(r["named"]) == n) for n in named]
        lines.append(k.ljust(28) + " ".join(str(c).rjust(14) for c in cnt))
    eff = [r for r in rows if r["true"] is not None]
    null = [r for r in rows if r["true"] is None]
    nf = [r for r in eff if r["noise"] == 0]
    nn = [r for r in eff if r["noise"] > 0]

    def rate(xs, key):
        n_ok = sum(bool(x[key]) for x in xs)
        return f"{n_ok}/{len(xs)} = {100 * n_ok / max(len(xs), 1):.0f} %"
    sec = np.array([r["seconds"] for r in rows])
    lines += [f"kind and location right: {rate(eff, 'loc_ok')}",
              f"kind right: {rate(eff, 'kind_ok')}",
              f"magnitude within 10 % (noise-free): {rate(nf, 'mag_ok')}",
              f"magnitude within 30 % (1 % noise): {rate(nn, 'mag_ok')}",
              f"no missing effect on null cases: {rate(null, 'kind_ok')}",
              f"max frequency error shrinks >= 10x or below 0.2 %: {rate(eff, 'gap_ok')}",
              f"  same, against the truth model's noise-free frequencies: {rate(eff, 'true_gap_ok')}",
              f"seconds: median {np.median(sec):.2f}, max {sec.max():.1f}"]
    for st in sorted({r["structure"] for r in rows}):
        ss = [r["seconds"] for r in rows if r["structure"] == st]
        lines.append(f"  {st}: median {np.median(ss):.2f} s")
    ov = [r["overlap"] for r in rows if r["overlap"] is not None]
    if ov:
        lines.append("region overlaps (area IoU with truth): " + ", ".join(f"{o:.2f}" for o in ov))
    return "\n".join(lines)


@pytest.mark.slow
def test_generator_study(capsys):
    all_cases = cases()
    assert len(all_cases) >= 40 and sum(c[1] is None for c in all_cases) >= 12
    rows = [run_case(*c) for c in all_cases]
    n0 = len(cases(extra_seed=None))
    txt = table(rows)
    with capsys.disabled():
        print(f"\nthe {n0} cases of the original kinds:\n" + table(rows[:n0]))
        print(f"\nall {len(rows)} cases (+ joints and global factors):\n" + txt)
        for r in rows:
            if not (r["kind_ok"] and r["loc_ok"] and r["mag_ok"] and r["gap_ok"]):
                print("  miss:", r["structure"], r["true"], "->", r["named"], f"noise {r['noise']}",
                      f"location {'ok' if r['loc_ok'] else 'wrong'}, magnitude {'ok' if r['mag_ok'] else 'off'}, "
                      f"max frequency error {100 * r['fe_before']:.3g} % -> {100 * r['fe_after']:.3g} % "
                      f"(against the truth model {100 * r['true_before']:.3g} % -> {100 * r['true_after']:.3g} %)")
    eff = [r for r in rows if r["true"] is not None]
    null = [r for r in rows if r["true"] is None]
    # floors below the measured rates (printed above; 2026-12-16: 41/42, 20/20, 41/42, overlaps 0.69 and
    # 0.62): the study must stay meaningful
    assert sum(r["loc_ok"] for r in eff) >= 0.9 * len(eff)
    assert sum(r["kind_ok"] for r in null) >= 0.95 * len(null)
    assert sum(r["gap_ok"] for r in eff) >= 0.7 * len(eff)
    assert sum(r["true_gap_ok"] for r in eff) >= 0.9 * len(eff)
    assert all(r["overlap"] >= 0.6 for r in eff if r["overlap"] is not None)


@pytest.mark.parametrize("name, kind", [("continuous_beam", "support_spring"), ("truss", "missing_member"),
                                        ("frame3d", "stiffness_change"), ("frame3d", "joint_flexibility"),
                                        ("continuous_beam", "global_stiffness_change")])
def test_generated_cases_fast(name, kind):
    """A few drawn cases, noise-free: kind, location and magnitude right, gap closed."""
    rng = np.random.default_rng(7)
    r = run_case(name, kind, 0.0, 8, int(rng.integers(1 << 30)))
    assert r["kind_ok"] and r["loc_ok"] and r["mag_ok"] and r["gap_ok"], r
