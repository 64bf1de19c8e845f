"""Paper Sec. V.D: finding missing members (44 and 45 removed from the floating truss).

Truth: the 10-bay truss without members 44 and 45 (bay 9's diagonals; bay 9 becomes a
mechanism, an extra zero mode). Analytical: the intact truss. Data: 3 rigid-body modes +
flexible modes 1, 2, 8, 9 of the truth at 6 DOF. Parameter A (enters K and M), mass updating.
Every run is the default call ``su.update(analytical, data, parameters=["A"], mass=True)``
("auto" -> the sparse SB-EBE selection with unweighted modal force residuals, as in the paper, so
that the high modes 8 and 9, which strain the damaged bay most (paper Fig. 12), count by their
modal force; missing-member hypotheses are evaluated directly, see ``updating._probe_bounds``).

Sensors: effective independence on the analytical model's target modes (documented rule);
"moved": the same rule with the damaged members' nodes (8, 9, 19, 20) excluded; and the
paper's Fig. 13 variant with flexible modes 1-4. The rigid-body modes are geometric rigid
motions (the truth's zero-frequency space also holds the mechanism).
Robustness: 10 seeded draws of 6 random DOF.

Run: ``python examples/paper_vd.py [out_dir]``.
"""
import json
import sys
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.data.modal import rigid_body_shapes
from skfem_update.gallery import paper_truss

DAMAGED = (43, 44)                       # elements (paper members 44, 45)
MODES = {"1,2,8,9": [1, 2, 8, 9], "1-4": [1, 2, 3, 4]}


def models():
    analytical = paper_truss()
    keep = [k for k in range(analytical.nelements) if k not in DAMAGED]
    truth = su.truss2d(analytical.points, analytical.cells[keep], E=4.0e7, A=1.0, rho=2.588e-4)
    return truth, analytical


def damaged_nodes(analytical):
    return sorted(set(analytical.cells[list(DAMAGED)].ravel().tolist()))


def sensors(analytical, flexible, moved=False, seed=None):
    excl = set(damaged_nodes(analytical)) if moved else set()
    cands = [(n, c) for n in range(analytical.nnodes) for c in ("ux", "uy") if n not in excl]
    if seed is not None:
        pick = np.random.default_rng(seed).choice(len(cands), 6, replace=False)
        return [cands[k] for k in sorted(pick)]
    return su.place_sensors(analytical, 6, modes=[0, 1, 2] + [2 + m for m in flexible], candidates=cands)


def data_for(truth, dofs, flexible, noise=0.0, seed=0):
    # truth spectrum: 4 zero modes (3 rigid + the bay-9 mechanism), then flexible ones
    flex = su.ModalData.from_model(truth, modes=[3 + m for m in flexible], dofs=dofs, noise=noise, seed=seed)
    return su.ModalData(frequencies_hz=np.r_[0.0, 0.0, 0.0, flex.frequencies_hz],
                        shapes=np.c_[rigid_body_shapes(truth, flex.dofs), flex.shapes], dofs=flex.dofs)


def run(flexible=(1, 2, 8, 9), moved=False, seed=None, noise=0.0, **kw):
    """The default call on one sensor set (``kw``: e.g. ``method="sbebe", zoom=False`` for the
    paper's algorithm by name)."""
    truth, analytical = models()
    dofs = sensors(analytical, list(flexible), moved, seed)
    data = data_for(truth, dofs, list(flexible), noise, seed or 0)
    return su.update(analytical, data, parameters=["A"], mass=True, **kw)


def found(res):
    c = res.changes["A"]
    return bool(c[DAMAGED[0]] < -0.9 and c[DAMAGED[1]] < -0.9 and np.delete(c, DAMAGED).min() > -0.2)


def study(seeds=range(10), noise=0.0):
    """Both members found by the default call, per random 6-DOF draw (seeds)."""
    return [found(run(seed=s, noise=noise)) for s in seeds]


def main(out="reports/paper_vd", robustness=False):
    out = Path(out)
    truth_change = np.zeros(51)
    truth_change[list(DAMAGED)] = -1.0
    runs = {"efi": run(), "efi_moved": run(moved=True), "modes_1_4": run(flexible=(1, 2, 3, 4), moved=True),
            "nozoom_sbebe": run(method="sbebe", zoom=False, max_iter=30, weights="none")}
    summary = {}
    for name, res in runs.items():
        su.report(res, out / name, truth={"A": truth_change, "EA": truth_change}, title=f"V.D {name}")
        c = res.changes["A"]
        low = np.argsort(c)[:4]
        summary[name] = {
            "found_44_45": found(res), "A44": float(1 + c[43]), "A45": float(1 + c[44]),
            "lowest": {f"member {k + 1}": float(1 + c[k]) for k in low},
            "min_other_A": float(1 + np.delete(c, DAMAGED).min()),
            "mean_A": float(np.mean(1 + c)), "scale_factor": res.scale_factor,
            "sensors": [list(d) for d in res.data.dofs], "iterations": res.iterations,
            "seconds": res.seconds, "selected": res.selected,
        }
    if robustness:
        for noise in (0.0, 0.01):
            ok = study(noise=noise)
            summary[f"random_draws_noise_{noise}"] = {"found": ok, "rate": f"{sum(ok)}/{len(ok)}"}
            print(f"V.D random 6-DOF draws (noise {noise:.0%}): 44 and 45 found in {sum(ok)}/{len(ok)}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_vd.json").write_text(json.dumps(summary, indent=2))
    for k, v in summary.items():
        print(k, json.dumps(v))
    return summary


if __name__ == "__main__":
    main(*sys.argv[1:])
