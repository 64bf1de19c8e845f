"""Paper Sec. V.C: a local area error in a 3D cantilever (element 7, -1 % and -70 %).

The V.B beam as 20 3D elements (Appendix A torsion gamma = E A^2 / (4 pi L (1 + nu)),
nu = 0.3, Iy = Iz), 120 DOF, clamped at node 0; 12 translational DOF measured (chosen by
effective independence among the uy/uz DOF), 5 lowest modes; analytical A7 = 2.475 (-1 %) and
A7 = 0.75 (-70 %); parameters A, E, rho, Iy with mass updating.

Identifiability (derived, not assumed): the five lowest modes are bending modes. In bending, A
enters K only through EA and GJ, which bending does not strain, and M through rho A. So the
data see A7 and rho7 only as the product rho A (mass per length) and cannot split it; the paper's
"A found" is one member of a family of exact fits. We report the identifiable mass-per-length
change rho*A and check it; which factor moved is a choice of the solver (greedy takes one).
Truth: (rho A)_7 change = 2.5 / A7 - 1 (+1.0101 % and +233.3 %).

Run: ``python examples/paper_vc.py [out_dir]``.
"""
import json
import sys
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.gallery import paper_cantilever3d

CASES = {"minus1": 2.475, "minus70": 0.75}


def models(A7):
    truth = paper_cantilever3d()
    A = truth.parameters["A"].copy()
    A[6] = A7
    return truth, truth.with_parameters(A=A)


def sensors(analytical):
    cands = [(i, c) for i in range(1, 21) for c in ("uy", "uz")]
    return su.place_sensors(analytical, 12, modes=range(5), candidates=cands)


def run(A7, method="greedy", **kw):
    truth, analytical = models(A7)
    data = su.ModalData.from_model(truth, modes=range(5), dofs=sensors(analytical))
    return su.update(analytical, data, parameters=["A", "E", "rho", "Iy"], mass=True, method=method,
                     max_iter=30, **kw)


def mass_per_length_change(res):
    p0, p1 = res.initial_model.parameters, res.model.parameters
    return p1["rho"] * p1["A"] / (p0["rho"] * p0["A"]) - 1.0


def main(out="reports/paper_vc"):
    out = Path(out)
    summary = {}
    for name, A7 in CASES.items():
        res = run(A7)
        truth_rA = np.zeros(20)
        truth_rA[6] = 2.5 / A7 - 1.0
        su.report(res, out / name, truth=models(A7)[0],
                  title=f"V.C A7={A7}")
        rA = mass_per_length_change(res)
        k = int(np.argmax(np.abs(rA)))
        summary[name] = {
            "largest_rhoA_change_element": k + 1,
            "rhoA_change_7": float(rA[6]),
            "true_rhoA_change_7": float(truth_rA[6]),
            "largest_other_abs_change": float(max(np.max(np.abs(np.delete(c, 6))) for c in res.changes.values())),
            "selected": res.selected,
            "iterations": res.iterations,
            "max_freq_error_before": res.summary()["max_frequency_error_before"],
            "max_freq_error_after": res.summary()["max_frequency_error_after"],
            "seconds": res.seconds,
        }
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_vc.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main(*sys.argv[1:])
