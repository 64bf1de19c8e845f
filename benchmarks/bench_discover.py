"""Discovery on 3D continua, a plate and the skeletal cases: what is named, where, and how long it takes.

Every case builds a *truth* model independently of discovery's library (springs on a face from
scikit-fem's own facet assembly, element parameters, spring and mass groups) and gives
``su.discover`` only the analytical model and the measured modes at sensors chosen on the
analytical model (effective independence). Printed per case: the kind named (and whether it is the
hidden one), for regions the overlap (volume IoU) with the truth, whether the patch is one connected
piece and whether its stated centre lies inside the truth, the status, the seconds (wall and CPU)
and the cost: base points (one factorization of ``K - sigma M`` and one eigen-solution each) and
solves on them.

Sections (arguments; default ``solid 2000 5000``)::

    python benchmarks/bench_discover.py solid 2000 5000 50000   # tet blocks of about that many DOF
    python benchmarks/bench_discover.py heldout 5000            # other faces, places, sizes
    python benchmarks/bench_discover.py places 5000 50000       # noisy soft balls: right place or a tie
    python benchmarks/bench_discover.py plate                   # soft patch + lumped mass on a plate
    python benchmarks/bench_discover.py variants 2000 5000      # a box patch, a ball elsewhere, 1 % noise
    python benchmarks/bench_discover.py skeletal                # examples/discover_hidden_effects.py
                                                                # cases and the seeded generator

Solid: a steel block ``2 x 0.5 x 0.4`` m (MeshTet.init_tensor, ElementVector(ElementTetP1())),
clamped at x = 0, the solid forms of :mod:`skfem_update.model.forms`; 6 modes at 24 sensors.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import skfem_update as su  # noqa: E402
from skfem_update.model.parametric import Term, TermGroup  # noqa: E402
from skfem_update.model.skeletal import mass_group  # noqa: E402
from skfem_update.model.forms import solid_forms  # noqa: E402

NOISE = dict(noise=0.01, frequency_noise=0.002, seed=11)


def block(ndof: int, dims=(2.0, 0.5, 0.4)):
    """A clamped tet block with about ``ndof`` DOF (3 per node)."""
    import skfem
    L, W, H = dims
    h = (L * W * H / (ndof / 3.0)) ** (1.0 / 3.0)
    n = [max(2, int(round(d / h))) for d in dims]
    mesh = skfem.MeshTet.init_tensor(*[np.linspace(0, d, k + 1) for d, k in zip(dims, n)])
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2.1e11, "rho": 7850.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def face_springs(model, axis: int, value: float, k: float, variant: str, release: bool):
    """The truth: springs (k per unit area) in every direction on the face ``x[axis] = value`` from
    scikit-fem's facet assembly (``lumped``: its row sums); ``release``: the face was clamped."""
    import skfem
    from skfem import BilinearForm
    from skfem.helpers import dot
    basis = model.groups[0].basis
    mesh = basis.mesh
    on = lambda x: np.isclose(x[axis], value)  # noqa: E731
    nodes = np.flatnonzero(on(mesh.p))
    out = model
    if release:
        out = model.with_released([(int(n), d) for n in nodes for d in ("ux", "uy", "uz")])
    fb = skfem.FacetBasis(mesh, basis.elem, facets=mesh.facets_satisfying(on))
    Ks = BilinearForm(lambda u, v, w: dot(u, v)).assemble(fb).tocsr()
    if variant == "lumped":
        Ks = sp.diags(np.asarray(Ks.sum(axis=1)).ravel()).tocsr()
    d = np.unique(Ks.nonzero()[0])
    g = TermGroup(name="face", dofs=d[None, :], params={"k_face": k},
                  K_terms=(Term(coef=lambda p: p["k_face"], dcoef={"k_face": lambda p: np.ones_like(p["k_face"])},
                                base=Ks[d][:, d].toarray()[None]),))
    return out.with_group(g)


def ball(model, centre, radius):
    c = model.points[model.cells].mean(axis=1)
    return np.flatnonzero(np.linalg.norm(c - np.asarray(centre), axis=1) <= radius)


def soft(model, els, factor):
    E = model.parameters["E"].copy()
    E[els] *= factor
    return model.with_parameters(E=E)


def point_mass(model, where, share):
    node = int(np.argmin(np.linalg.norm(model.points - np.asarray(where), axis=1)))
    dofs = [[model.full_dof(node, d) for d in model.dof_names if d.startswith("u")]]
    return model.with_group(mass_group("pm", dofs, share * model.total_mass(), param="m_pm")), node


def solid_cases(model, heldout=False):
    """(name, truth, hidden) on a block: hidden = dict(kind, location | elements)."""
    L, W, H = np.asarray(model.points).max(axis=0)
    kf = 1.35e13 * (0.5 if heldout else 1.0)
    out = []
    if not heldout:
        for v in ("lumped", "consistent"):
            loc = ("x = 0", "ux+uy+uz") + (() if v == "lumped" else (v,))
            out.append((f"face x=0 {v}", face_springs(model, 0, 0.0, kf, v, True), dict(kind="elastic_support",
                                                                                      location=loc), {}))
        els = ball(model, (0.9 * L / 2, W / 2, H / 2), 0.15)
        out.append(("soft ball", soft(model, els, 0.5), dict(kind="regional_stiffness_change", elements=els), {}))
        out.append(("soft ball 1 %", soft(model, els, 0.5), dict(kind="regional_stiffness_change", elements=els),
                    NOISE))
        tr, node = point_mass(model, (0.75 * L, W, H), 0.05)
        out.append(("lumped mass", tr, dict(kind="added_mass", location=(node,)), {}))
        return out
    # held-out variants: a free face on ground springs, other places and sizes, a corner mass
    out.append(("face x=L consistent (free)", face_springs(model, 0, L, 2e11, "consistent", False),
                dict(kind="elastic_support", location=(f"x = {L:.3g}", "ux+uy+uz", "consistent")), {}))
    out.append(("face x=0 lumped, k/2", face_springs(model, 0, 0.0, kf, "lumped", True),
                dict(kind="elastic_support", location=("x = 0", "ux+uy+uz")), {}))
    els = ball(model, (0.3 * L, 0.3 * W, 0.7 * H), 0.1)
    out.append(("small soft ball near root", soft(model, els, 0.4), dict(kind="regional_stiffness_change",
                                                                        elements=els), {}))
    els = ball(model, (0.6 * L, W / 2, H / 2), 0.25)
    out.append(("large soft ball 1 %", soft(model, els, 0.7), dict(kind="regional_stiffness_change", elements=els),
                NOISE))
    tr, node = point_mass(model, (L, 0.0, 0.0), 0.03)
    out.append(("corner mass 1 %", tr, dict(kind="added_mass", location=(node,)), NOISE))
    return out


def region_scores(model, got, truth):
    """(IoU by volume, one connected piece, stated centre inside the truth)."""
    from skfem_update.discovery.geometry import components, element_sizes, inside_patch, patch_centre
    got = np.asarray(got)
    sz = element_sizes(model)
    a, b = set(got.tolist()), set(np.asarray(truth).tolist())
    iou = float(sz[list(a & b)].sum() / sz[list(a | b)].sum())
    centre, _ = patch_centre(model, got)
    return iou, len(components(model, got)) == 1, bool(inside_patch(model, np.asarray(truth), centre))


def run(model, name, truth, hidden, noise, n_sensors=24, n_modes=6, sensors=None):
    sensors = sensors if sensors is not None else su.place_sensors(model, n_sensors, modes=range(n_modes))
    data = su.ModalData.from_model(truth, modes=range(n_modes), dofs=sensors, **noise)
    t0, c0 = time.perf_counter(), time.process_time()
    rep = su.discover(model, data)
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    e = rep.effect
    named = "none" if e is None else e.kind
    ok = e is not None and e.kind == hidden["kind"]
    extra = ""
    if ok and "elements" in hidden:
        iou, one, inside = region_scores(model, e.location, hidden["elements"])
        extra = f"IoU {iou:.2f}, {'one piece' if one else 'SPLIT'}, centre {'inside' if inside else 'OUTSIDE'}"
    elif ok:
        ok = tuple(e.location) == tuple(hidden["location"])
        extra = "location right" if ok else f"location WRONG ({e.location})"
    mag = "" if e is None else f"{e.magnitude:.3g}"
    c = rep.cost
    print(f"  {name:30s} {('OK ' if ok else 'MISS'):4s} {named:26s} {mag:>10s} {extra:38s} {rep.status:12s} "
          f"{sec:7.1f} s wall {cpu:7.1f} s CPU  {c.get('base_points', 0)} fact.+eig., {c.get('solves', 0)} solves, "
          f"{c.get('exact_evaluations', 0)} eig. of built models; chi2 {rep.chi2_before:.3g} -> {rep.chi2_after:.3g}",
          flush=True)
    return dict(name=name, ok=ok, seconds=sec, cpu=cpu, status=rep.status)


def section_solid(sizes, heldout=False):
    for n in sizes:
        model = block(int(n))
        t0 = time.perf_counter()
        sensors = su.place_sensors(model, 24, modes=range(6))
        what = "held-out variants" if heldout else "cases"
        print(f"\nsolid block, {model.ndofs} free DOF, {model.cells.shape[0]} tets ({what}; "
              f"sensors placed in {time.perf_counter() - t0:.1f} s)", flush=True)
        rows = [run(model, *c, sensors=sensors) for c in solid_cases(model, heldout)]
        sec = [r["seconds"] for r in rows]
        cpu = [r["cpu"] for r in rows]
        print(f"  named right {sum(r['ok'] for r in rows)}/{len(rows)}; wall seconds median {np.median(sec):.1f}, "
              f"max {max(sec):.1f}; CPU seconds median {np.median(cpu):.1f}, max {max(cpu):.1f}", flush=True)


#: (centre as fractions of the block, radius m, E factor, noise seed or None) of the place check
PLACES = [((0.45, 0.5, 0.5), 0.15, 0.5, 11), ((0.45, 0.5, 0.5), 0.15, 0.5, 3), ((0.45, 0.5, 0.5), 0.15, 0.5, None),
          ((0.3, 0.3, 0.7), 0.1, 0.4, 5), ((0.7, 0.5, 0.3), 0.2, 0.6, 7), ((0.85, 0.25, 0.75), 0.12, 0.5, 13),
          ((0.15, 0.7, 0.5), 0.12, 0.5, 17), ((0.7, 0.5, 0.3), 0.2, 0.6, None)]


def place_row(model, sensors, centre, radius, factor, seed):
    """One soft ball: named at the right place (IoU > 0.3, stated centre inside the truth), a tie
    whose set holds the right place (a tied patch with IoU > 0.3 or its centre inside the truth), or
    "no missing effect" (the data agree with the model within the noise): honest answers."""
    from skfem_update.discovery.geometry import inside_patch, patch_centre
    L, W, H = np.asarray(model.points).max(axis=0)
    els = ball(model, np.asarray(centre) * [L, W, H], radius)
    noise = {} if seed is None else dict(NOISE, seed=seed)
    data = su.ModalData.from_model(soft(model, els, factor), modes=range(6), dofs=sensors, **noise)
    c0 = time.process_time()
    rep = su.discover(model, data)
    cpu = time.process_time() - c0
    e = rep.effect
    if e is not None and e.kind == "regional_stiffness_change":
        iou, one, inside = region_scores(model, e.location, els)
        ok = iou > 0.3 and inside
        what = f"named: IoU {iou:.2f}, centre {'inside' if inside else 'OUTSIDE'}, E {100 * e.magnitude:+.1f} %"
        verdict = "right place" if ok else "WRONG PLACE"
    elif rep.ties:
        hits = []
        for t in rep.ties:
            if not t["kind"].startswith("regional"):
                continue
            loc = np.asarray(t["location"])
            c, _ = patch_centre(model, loc)
            iou = region_scores(model, loc, els)[0]
            hits.append((iou > 0.3 or inside_patch(model, els, c), iou))
        ok = any(h for h, _ in hits)
        best = max((i for _, i in hits), default=0.0)
        what = f"tie of {len(rep.ties)} places (best IoU {best:.2f})"
        verdict = "tie, truth in the set" if ok else "tie, truth NOT in the set"
    elif rep.agrees:
        ok, what, verdict = True, "none: the data agree within the noise", "effect within the noise"
    else:
        ok, what, verdict = False, "none named", "MISS"
    print(f"  {str(centre):18s} r {radius:4.2f} E x{factor:3.1f} {'noise-free' if seed is None else f'seed {seed}':10s}"
          f" {what:44s} {rep.status:16s} {verdict:26s} chi2 {rep.chi2_before:7.1f} -> {rep.chi2_after:7.1f} "
          f"(crit {rep.chi2_critical:.1f}) {cpu:6.1f} s CPU", flush=True)
    return ok, cpu


def section_places(sizes):
    """Noisy (1 % shape, 0.2 % frequency, std given) and noise-free soft balls at several places, radii
    and noise seeds: the place named must be right, or the status a tie whose set holds the right place."""
    for n in sizes:
        model = block(int(n))
        sensors = su.place_sensors(model, 24, modes=range(6))
        print(f"\nsolid block, {model.ndofs} free DOF, {model.cells.shape[0]} tets: soft balls", flush=True)
        res = [place_row(model, sensors, *p) for p in PLACES]
        cpu = [c for _, c in res]
        print(f"  right place or honest tie: {sum(ok for ok, _ in res)}/{len(res)}; CPU median {np.median(cpu):.1f} s,"
              f" max {max(cpu):.1f} s", flush=True)


def section_variants(sizes):
    """Regions the other sections do not hold: a box-shaped patch, a small ball near a long edge, and a
    large weak ball with 1 % shape / 0.2 % frequency noise (std given)."""
    for n in sizes:
        model = block(int(n))
        sensors = su.place_sensors(model, 24, modes=range(6))
        c = model.points[model.cells].mean(axis=1)
        box = np.flatnonzero((np.abs(c[:, 0] - 1.3) <= 0.15) & (np.abs(c[:, 1] - 0.3) <= 0.1)
                             & (np.abs(c[:, 2] - 0.2) <= 0.1))
        print(f"\nsolid block, {model.ndofs} free DOF, {model.cells.shape[0]} tets: region variants", flush=True)
        rows = [("box 0.3 x 0.2 x 0.2, E x0.6", box, 0.6, {}),
                ("ball r 0.12 at (0.4, 0.15, 0.3), E x0.5", ball(model, (0.4, 0.15, 0.3), 0.12), 0.5, {}),
                ("ball r 0.2 at (1.2, 0.25, 0.2), E x0.7, 1 %", ball(model, (1.2, 0.25, 0.2), 0.2), 0.7, NOISE)]
        for name, els, factor, noise in rows:
            run(model, name, soft(model, els, factor), dict(kind="regional_stiffness_change", elements=els), noise,
                sensors=sensors)


def section_plate():
    """A plane-stress plate (MeshTri 2 x 0.5 m, 60 x 15 squares, clamped at x = 0) with a soft patch
    (E -40 % in a disc of radius 0.12 m) and a lumped mass (3 % of the plate) at once."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2.0, 61), np.linspace(0, 0.5, 16))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 7e10, "rho": 2700.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    print(f"\nplate, {model.ndofs} free DOF, {model.cells.shape[0]} triangles: soft patch + lumped mass")
    sensors = su.place_sensors(model, 16, modes=range(8))
    for (cx, cy), (mx, my), noise in [((0.7, 0.25), (1.6, 0.5), {}), ((1.2, 0.1), (2.0, 0.25), {}),
                                      ((0.7, 0.25), (1.6, 0.5), NOISE)]:
        els = ball(model, (cx, cy), 0.12)
        truth, node = point_mass(soft(model, els, 0.6), (mx, my), 0.03)
        data = su.ModalData.from_model(truth, modes=range(8), dofs=sensors, **noise)
        t0 = time.perf_counter()
        rep = su.discover(model, data)
        sec = time.perf_counter() - t0
        kinds = {e.kind: e for e in rep.effects}
        ok_m = "added_mass" in kinds and tuple(kinds["added_mass"].location) == (node,)
        reg = kinds.get("regional_stiffness_change")
        txt = "no region"
        if reg is not None:
            iou, one, inside = region_scores(model, reg.location, els)
            txt = f"region IoU {iou:.2f}, {'one piece' if one else 'SPLIT'}, centre {'inside' if inside else 'OUTSIDE'}"
        print(f"  patch at ({cx}, {cy}), mass at node {node}{' 1 %' if noise else ''}: named "
              f"{[e.kind for e in rep.effects]}; mass {'right' if ok_m else 'WRONG/absent'}; {txt}; "
              f"{rep.status}; {sec:.1f} s", flush=True)


def section_skeletal():
    """Seconds per case over the example's cases and the seeded generator (and its accuracy rates)."""
    sys.path.insert(0, str(ROOT / "examples"))
    sys.path.insert(0, str(ROOT / "tests"))
    import discover_hidden_effects as ex
    import test_discover_generator as gen
    secs, cpus = [], []
    print("\nskeletal: examples/discover_hidden_effects.py cases", flush=True)
    for name, analytical, truth, modes, rule, noise, _hidden, *units in ex.cases():
        data = su.ModalData.from_model(truth, modes=modes, dofs=rule(analytical), **noise)
        t0, c0 = time.perf_counter(), time.process_time()
        rep = su.discover(analytical, data, units=units[0] if units else ("lbf", "in"))
        secs.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        print(f"  {name:26s} {secs[-1]:6.2f} s wall {cpus[-1]:6.2f} s CPU  "
              f"{' + '.join(e.kind for e in rep.effects) or 'none'} ({rep.status})", flush=True)
    c0 = time.process_time()
    rows = [gen.run_case(*c) for c in gen.cases()]
    cpu_gen = time.process_time() - c0
    print("\nseeded generator (tests/test_discover_generator.py):\n" + gen.table(rows))
    allsec = np.array(secs + [r["seconds"] for r in rows])
    print(f"\nskeletal wall seconds over {allsec.size} cases: median {np.median(allsec):.2f} (target <= 2), "
          f"max {allsec.max():.1f} (target <= 30); example cases CPU median {np.median(cpus):.2f} s, max "
          f"{max(cpus):.1f} s; generator CPU {cpu_gen:.0f} s over {len(rows)} cases (with its eigen-solutions)")


def main(argv):
    argv = argv or ["solid", "2000", "5000"]
    sec = argv[0]
    nums = [float(a) for a in argv[1:]]
    if sec == "solid":
        section_solid(nums or [2000, 5000])
    elif sec == "heldout":
        section_solid(nums or [5000], heldout=True)
    elif sec == "places":
        section_places(nums or [5000])
    elif sec == "plate":
        section_plate()
    elif sec == "variants":
        section_variants(nums or [2000, 5000])
    elif sec == "skeletal":
        section_skeletal()
    else:
        raise SystemExit(f"unknown section {sec!r}: solid, heldout, places, plate, variants or skeletal")


if __name__ == "__main__":
    main(sys.argv[1:])
