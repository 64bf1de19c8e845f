"""Benchmark: end-to-end ``su.update`` on a large plane-stress scikit-fem model.

Plane-stress cantilever (ElementVector(ElementTriP1()) on a structured ``MeshTri.init_tensor``
grid of the unit square, clamped on the left edge, nu = 0.3, E and rho per element), built with
``ParametricModel.from_forms``. Truth: the same model with E lowered by ``--loss`` (30 %) in the
``--patch`` (20) elements whose centroids are closest to (0.25, 0.75). Data: the 5 lowest truth
modes at ``--sensors`` (40) free DOF drawn at random (seeded; the paper's rule), exact.

    /tmp/venv/bin/python benchmarks/bench_update_large.py                 # ~1e5 DOF
    /tmp/venv/bin/python benchmarks/bench_update_large.py --ndofs 20000 --methods greedy,sbebe

What runs, in one process (peak RSS is the process peak so far, ``ru_maxrss``):

1. build the model, the truth and the data (truth ``modes(5)``);
2. solver comparison: the 5 expansions of one update iteration (``expand_mode`` with
   ``want_Q=True`` at the initial model, measured shapes) with ``solver="splu"`` and
   ``solver="pardiso"``; time, ratio, largest relative difference of the expanded shapes;
3. ``su.update(model, data, ["E"], method="greedy")`` and ``method="sbebe", zoom=True``
   (``--sbebe-iter`` iterations, default 3), with the solver of ``--update-solver`` (default
   "auto" = pardiso when importable). Per phase from ``res.summary()["seconds_per_phase"]``, plus
   what the phases do not count: the MAC pairing before/after (``modes(r + 4)``, eigsh) and the
   rest (setup, the initial expansions, ...). Number of ``expand_mode`` calls. Whether the patch
   was found: of the ``--patch`` elements with the largest |change|, how many lie in the patch,
   the share of sum |change| inside it and the mean change inside it.
   ``--update-solver splu`` (or ``--methods`` with ``:splu``, e.g. ``greedy:splu``) runs an
   update on splu for a side-by-side ratio (slow at 1e5 DOF).

The solver is switched for ``su.update`` by wrapping ``skfem_update.objective.expand_mode``
(the library calls it without a ``solver`` argument).
"""
from __future__ import annotations

import argparse
import functools
import resource
import time

import numpy as np
import skfem

import skfem_update as su
from skfem_update.model.forms import plane_stress_forms
import skfem_update.objective as obj_mod
import skfem_update.result as res_mod
import skfem_update.updating as upd
from skfem_update.linalg.expansion import expand_mode
from skfem_update.linalg.factor import have_pardiso as _have_pardiso, resolve_solver as _resolve_solver

NU = 0.3
stiffness, mass = plane_stress_forms(NU)


def tic():
    return time.perf_counter()


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0     # Linux: kB


def build(ndofs):
    nside = max(3, int(round(np.sqrt(ndofs / 2.0))))
    x = np.linspace(0.0, 1.0, nside)
    mesh = skfem.MeshTri.init_tensor(x, x).with_boundaries({"left": lambda p: np.isclose(p[0], 0.0)})
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    ne = mesh.nelements
    model = su.ParametricModel.from_forms(basis, stiffness=stiffness, mass=mass,
                                          parameters={"E": np.ones(ne), "rho": np.ones(ne)},
                                          fixed_dofs=basis.get_dofs("left").all())
    return mesh, model


class Counter:
    """Wraps objective.expand_mode (the SB-EBE state's expansions): fixes the solver, counts calls and their time."""

    def __init__(self, solver):
        self.solver, self.calls, self.seconds = solver, 0, 0.0

    def __call__(self, *a, **k):
        t0 = tic()
        try:
            return expand_mode(*a, solver=self.solver, **k)
        finally:
            self.calls += 1
            self.seconds += tic() - t0


class Timed:
    """Wraps a function of updating.py to time it (here: pair_with_model, i.e. modes(r + 4) + MAC)."""

    def __init__(self, fn):
        self.fn, self.calls, self.seconds = fn, 0, 0.0

    def __call__(self, *a, **k):
        t0 = tic()
        try:
            return self.fn(*a, **k)
        finally:
            self.calls += 1
            self.seconds += tic() - t0


def patch_found(change, patch):
    k = patch.size
    top = np.argsort(np.abs(change))[::-1][:k]
    inside = np.isin(top, patch).sum()
    tot = np.abs(change).sum()
    share = np.abs(change[patch]).sum() / tot if tot > 0 else 0.0
    return int(inside), float(share), float(change[patch].mean()), int(np.count_nonzero(np.abs(change) > 1e-6))


def case(args, ndofs):
    """Model, truth patch, sensors (seeded draw) and exact data at ~ndofs DOF."""
    mesh, model = build(ndofs)
    model.K(), model.M()
    ne = mesh.nelements
    mid = mesh.p[:, mesh.t].mean(axis=1)
    patch = np.sort(np.argsort(np.hypot(mid[0] - 0.25, mid[1] - 0.75))[:args.patch])
    E_true = np.ones(ne)
    E_true[patch] *= 1.0 - args.loss
    truth = model.with_parameters(E=E_true)
    rng = np.random.default_rng(args.seed)
    sensors = np.sort(rng.choice(model.ndofs, size=args.sensors, replace=False))
    t0 = tic()
    data = su.ModalData.from_model(truth, modes=list(range(args.modes)), dofs=[int(d) for d in sensors])
    return mesh, model, patch, sensors, data, tic() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ndofs", type=int, default=100_000)
    ap.add_argument("--sensors", type=int, default=40)
    ap.add_argument("--modes", type=int, default=5)
    ap.add_argument("--patch", type=int, default=20)
    ap.add_argument("--loss", type=float, default=0.30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default="greedy,sbebe",
                    help="comma list of greedy|sbebe, each optionally :splu|:pardiso|:auto")
    ap.add_argument("--update-solver", default="auto", choices=["auto", "splu", "pardiso"])
    ap.add_argument("--sbebe-iter", type=int, default=2)
    ap.add_argument("--greedy-iter", type=int, default=3, help="max_iter (Gauss-Newton steps per refit)")
    ap.add_argument("--max-terms", type=int, default=None, help="greedy max_terms (default: the library's)")
    ap.add_argument("--greedy-ndofs", type=int, default=3000,
                    help="size of the (separate, same construction) model greedy runs on; 0 = --ndofs. "
                         "Greedy re-expands all modes ~1000 times (bound probing), see README")
    ap.add_argument("--skip-compare", action="store_true", help="skip the splu/pardiso expansion comparison")
    args = ap.parse_args()
    t_all = tic()
    have_p = _have_pardiso()

    t0 = tic()
    mesh, model, patch, sensors, data, t_data = case(args, args.ndofs)
    K, M = model.K(), model.M()
    t_build = tic() - t0 - t_data
    n, ne = model.ndofs, mesh.nelements
    f0, _ = model.modes(args.modes)
    print(f"plane stress P1, {ne} triangles, {n} free DOF, K.nnz={K.nnz}; truth: E {-100 * args.loss:+.0f} % in "
          f"{args.patch} elements near (0.25, 0.75); data: {args.modes} modes at {args.sensors} sensors "
          f"(seed {args.seed}); pypardiso {'importable' if have_p else 'NOT importable'}; "
          f"update solver auto -> {_resolve_solver(args.update_solver, n) if args.update_solver == 'auto' else args.update_solver}")
    print(f"frequency shift truth/model - 1: {np.array2string(data.frequencies_hz / f0 - 1, precision=2)}")
    print(f"build model + K + M: {t_build:.1f} s; truth modes({args.modes}) + data: {t_data:.1f} s; "
          f"peak RSS {peak_mb():.0f} MB")

    # ---------------------------------------------------------------- solver comparison
    cmp_rows = []
    if not args.skip_compare:
        w2 = data.eigenvalues
        out = {}
        for s in (["splu", "pardiso"] if have_p else ["splu"]):
            t0 = tic()
            out[s] = [expand_mode(K - w2[i] * M, sensors, data.shapes[:, i], want_Q=True, solver=s)
                      for i in range(args.modes)]
            cmp_rows.append((s, tic() - t0, peak_mb()))
        if have_p:
            d = max(np.linalg.norm(a.v - b.v) / np.linalg.norm(a.v) for a, b in zip(out["splu"], out["pardiso"]))
            dq = max(np.abs(a.Q @ (a.Q.T @ a.residual) - b.Q @ (b.Q.T @ a.residual)).max()
                     / np.abs(a.residual).max() for a, b in zip(out["splu"], out["pardiso"]))
        del out

    # ---------------------------------------------------------------- updates
    rows = []
    for spec in args.methods.split(","):
        meth, _, solver = spec.strip().partition(":")
        solver = solver or args.update_solver
        if solver == "pardiso" and not have_p:
            rows.append((meth, solver, None))
            continue
        m_, d_, p_ = model, data, patch
        if meth == "greedy" and 0 < args.greedy_ndofs < args.ndofs:
            _, m_, p_, _, d_, _ = case(args, args.greedy_ndofs)
        counter = Counter(solver)
        pair = Timed(res_mod.pair_with_model)
        obj_mod.expand_mode, upd.pair_with_model, res_mod.pair_with_model = counter, pair, pair
        kw = dict(method="greedy", max_iter=args.greedy_iter, options={"max_terms": args.max_terms}) if meth == "greedy" else \
            dict(method="sbebe", zoom=True, max_iter=args.sbebe_iter)
        t0 = tic()
        try:
            res = su.update(m_, d_, parameters=["E"], mass=False, **kw)
        finally:
            obj_mod.expand_mode, upd.pair_with_model, res_mod.pair_with_model = expand_mode, pair.fn, pair.fn
        wall = tic() - t0
        s = res.summary()
        ph = s["seconds_per_phase"]
        found = patch_found(res.changes["E"], p_)
        rows.append((meth, solver, dict(n=m_.ndofs, wall=wall, ph=ph, pair=pair.seconds, calls=counter.calls,
                                        exp_all=counter.seconds, it=s["iterations"], peak=peak_mb(), found=found,
                                        ferr0=s["max_frequency_error_before"], ferr1=s["max_frequency_error_after"],
                                        res=s["residual_history"], msg=s["message"], sel=s["selected"])))

    # ---------------------------------------------------------------- report
    print()
    if cmp_rows:
        print(f"expansion of the {args.modes} measured modes at the initial model (want_Q=True, one iteration's work)")
        for s, t, pk in cmp_rows:
            print(f"  {s:<8} {t:8.2f} s   peak RSS so far {pk:7.0f} MB")
        if have_p:
            print(f"  splu/pardiso time = {cmp_rows[0][1] / cmp_rows[1][1]:.2f};  max rel diff of v = {d:.1e}; "
                  f"projected residual diff = {dq:.1e}")
        print()
    hdr = (f"{'method':<14}{'solver':<8}{'DOF':>8}{'wall':>8}{'expans.':>9}{'correct.':>9}{'select.':>9}{'pairing':>9}"
           f"{'other':>8}{'#expand':>8}{'iter':>5}{'peak MB':>9}  patch: top-{args.patch} in / share / mean dE / #changed")
    print(hdr)
    print("-" * len(hdr))
    for meth, solver, r in rows:
        if r is None:
            print(f"{meth:<14}{solver:<8}  skipped: pypardiso not importable")
            continue
        ph = r["ph"]
        other = r["wall"] - ph["expansion"] - ph["correction"] - ph["selection"] - r["pair"]
        name = "greedy" if meth == "greedy" else "sbebe+zoom"
        fi, share, mean, nch = r["found"]
        print(f"{name:<14}{solver:<8}{r['n']:8d}{r['wall']:8.1f}{ph['expansion']:9.1f}{ph['correction']:9.1f}"
              f"{ph['selection']:9.1f}{r['pair']:9.1f}{other:8.1f}{r['calls']:8d}{r['it']:5d}{r['peak']:9.0f}"
              f"  {fi:2d}/{args.patch} / {share:5.2f} / {mean:+.3f} / {nch}")
    print()
    for meth, solver, r in rows:
        if r is None:
            continue
        print(f"{meth} ({solver}): max |freq err| {r['ferr0']:.2e} -> {r['ferr1']:.2e}; residual "
              f"{r['res'][0]:.2e} -> {r['res'][-1]:.2e}; all expand_mode calls {r['exp_all']:.1f} s; "
              f"selected {r['sel'][:6]}{' ...' if len(r['sel']) > 6 else ''}; {r['msg']}")
    by = {(m, s): r for m, s, r in rows if r is not None}
    for m in ("greedy", "sbebe"):
        a, b = by.get((m, "splu")), by.get((m, "pardiso")) or by.get((m, "auto"))
        if a and b:
            print(f"{m}: splu/pardiso wall = {a['wall'] / b['wall']:.2f}, all expand_mode calls = "
                  f"{a['exp_all'] / b['exp_all']:.2f}")
    print("phases from res.summary()['seconds_per_phase']; pairing = pair_with_model (modes(r+4) + MAC) before/after; "
          "other = wall - the four (setup, initial expansions, ...)")
    print(f"total wall {tic() - t_all:.1f} s, peak RSS {peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
