"""Where the element finish of ``method="regions"`` stops (issue #20 item 3): one case of
``bench_regions.py``, the default call, with

1. every trial of the finish (``refine._polish_trial``): misfit before / predicted / after (all
   relative to the start's misfit), the rank the BIC chose, the trust radius before and after;
2. at the final point: the residual evaluated again from a fresh start (the eigen-solver's
   reproducibility), the truth's misfit, whether the truth patch lies inside the finish's support
   (the changed elements and one facet ring), the linearized least-squares misfit over that support
   (and two more rings, and every element) by rank, the Jacobian against central differences on a
   few columns, and the full Gauss-Newton step over the support at lengths 1, 0.1, 0.01, 0.001
   (predicted against actual misfit: the model's nonlinearity along it).

Run: ``python benchmarks/diag_finish.py plate:20400:edge:0`` (``PYTHONPATH=.:examples``). The
truth is used only for the diagnosis printed after the update.
"""
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _trace_trials(F, rows):
    orig = F._polish_trial

    def trial(prob, point, x, U, w, svd, box, rule, k_paid, counters, budget, radius, tries=3, held=None):
        c0, rad0 = point.cost, radius[0]
        st = F._tsvd_step(*svd, point.r, np.log1p(x[U]) * w, box[0], box[1], rule, k_paid, radius[0])
        got = orig(prob, point, x, U, w, svd, box, rule, k_paid, counters, budget, radius, tries, held=held)
        rows.append((c0 / rule.cost0, st[1] / rule.cost0 if st else np.nan, st[2] if st else 0, rad0, radius[0],
                     got[1].cost / rule.cost0 if isinstance(got, tuple) else got))
        r = rows[-1]
        print(f"  trial: misfit {r[0]:.3g} predicted {r[1]:.3g} rank {r[2]} radius {r[3]:.3g} -> {r[4]:.3g}: "
              f"{r[5] if isinstance(r[5], str) else f'{r[5]:.3g}'}", flush=True)
        return got
    F._polish_trial = trial


def _stall(case, prob, x, p0, adj):
    c0 = p0.cost
    p = prob.at(x, near=p0)
    pa = prob.at(x)
    print(f"final misfit {p.cost / c0:.3g} of the start (residual {np.sqrt(p.cost / c0):.3g}); evaluated from a "
          f"fresh start: |r - r'| = {np.linalg.norm(pa.r - p.r) / np.sqrt(c0):.2g} of |r0|")
    xt = case.truth.parameters["E"] / case.model.parameters["E"] - 1.0
    print(f"truth's misfit {prob.at(xt, near=p0).cost / c0:.3g}")
    sup = x != 0
    U = np.flatnonzero(adj.grow_facets(sup, 1))
    print(f"support {sup.sum()} changed + ring = {U.size}; patch {case.patch.size}: {np.sum(~sup[case.patch])} "
          f"unchanged, {np.setdiff1d(case.patch, U).size} outside the support; {np.sum(sup & (xt == 0))} changed "
          "outside the patch")
    J = prob.jacobian_at(p)
    for name, cols in (("support", U), ("support + 2 rings", np.flatnonzero(adj.grow_facets(sup, 3))),
                       ("every element", np.arange(x.size))):
        W, s, _ = np.linalg.svd(J[:, cols] * (1 + x[cols])[None, :], full_matrices=False)
        res = (p.r @ p.r - np.cumsum((W.T @ p.r) ** 2)) / c0
        print(f"linearized LS misfit over {name} ({cols.size}) by rank: "
              + ", ".join(f"{k}: {res[k - 1]:.2g}" for k in (10, 20, 40, 80, 120, 200) if k <= res.size))
    rng = np.random.default_rng(0)
    for nm, pool in (("changed", np.flatnonzero(sup)), ("ring", np.setdiff1d(U, np.flatnonzero(sup)))):
        for e in rng.choice(pool, 2, replace=False):
            xp, xm = x.copy(), x.copy()
            xp[e] += 1e-3
            xm[e] -= 1e-3
            fd = (prob.at(xp, near=p).r - prob.at(xm, near=p).r) / 2e-3
            print(f"Jacobian column of a {nm} element against central differences (h = 1e-3): relative error "
                  f"{np.linalg.norm(fd - J[:, e]) / np.linalg.norm(J[:, e]):.2g}")
    A = J[:, U] * (1 + x[U])[None, :]
    du = np.linalg.lstsq(A, -p.r, rcond=1e-10)[0]
    for t in (1.0, 0.1, 0.01, 1e-3):
        xn = x.copy()
        xn[U] = np.expm1(np.log1p(x[U]) + t * du)
        q = prob.at(xn, near=p)
        lin = p.r + t * A @ du
        dev = np.linalg.norm(q.r - lin) / np.sqrt(c0)
        print(f"full Gauss-Newton step x {t:g} (largest log-change {t * np.abs(du).max():.2g}): predicted "
              f"{lin @ lin / c0:.3g}, actual {q.cost / c0:.3g}, |r - r_lin| = {dev:.2g} of |r0|")


def main(spec: str) -> None:
    import bench_regions as br

    import skfem_update as su
    import skfem_update.methods.refine as F
    import skfem_update.methods.regions as R

    case, mod = br.build(spec)
    rows, cap = [], {}
    _trace_trials(F, rows)
    orig_finish = R._finish

    def finish(prob, out, lo, hi, rule, counters, budget, rings, log, max_iter=8):
        print(f"finish starts at misfit {out['cost'] / rule.cost0:.3g} ({counters['jacobians']} Jacobians, "
              f"{counters['eigensolutions']} eigen-solutions spent)", flush=True)
        orig_finish(prob, out, lo, hi, rule, counters, budget, rings, log, max_iter)
        cap.update(prob=prob, x=out["x"])
    R._finish = finish
    res = su.update(case.model, case.data, parameters=["E"])
    s = br.score(case, mod, res)
    print(f"{spec}: {res.status} / {res.cost.get('stop')}, residual {s['residual_ratio']:.3g} of the start, share "
          f"{s['share']:.2f}, patch mean {100 * s['patch_mean']:+.1f} %, {res.cost['jacobians']} Jacobians, "
          f"{res.cost['eigensolutions']} eigen-solutions")
    if cap:
        prob = cap["prob"]
        m = case.model
        _stall(case, prob, cap["x"], prob.at(np.zeros(prob.ps.size)),
               F.MeshAdjacency(m.cells, m.points.shape[0], m.cell_type))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "plate:20400:edge:0")
