"""Paper Sec. V.B: a global stiffness error in a 2D cantilever.

20 Euler-Bernoulli 2D beam elements (L = 100, A = 2.5, I = A^2/12, E = 1e5, rho = 2.588e-4,
lumped mass), clamped at node 0, 60 DOF. Analytical E = 99,000 in every element (-1 %);
"measured": the 5 lowest modes of the nominal beam at 8 transverse DOF chosen by effective
independence on the analytical model (``su.place_sensors``). Stiffness only, parameters E and
A. Bending data see E through EI; A enters only EA, which the bending modes do not strain, so
A is unobservable and must stay put. Expected: every E corrected by +1/0.99 - 1 = +1.0101 %.

Run: ``python examples/paper_vb.py [out_dir]``.
"""
import json
import sys
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.gallery import paper_cantilever2d

TRUE_E = 1.0 / 0.99 - 1.0


def models():
    truth = paper_cantilever2d()
    return truth, truth.with_parameters(E=99000.0)


def sensors(analytical):
    return su.place_sensors(analytical, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])


def run(**kw):
    truth, analytical = models()
    data = su.ModalData.from_model(truth, modes=range(5), dofs=sensors(analytical))
    _, Vt = truth.modes(5)
    return su.update(analytical, data, parameters=["E", "A"], mass=False, method="sbebe", zoom=False, max_iter=50,
                     truth_shapes=Vt, **kw)


def main(out="reports/paper_vb"):
    out = Path(out)
    res = run()
    su.report(res, out, truth=models()[0],
              title="V.B cantilever")
    dE = res.changes["E"]
    s = {
        "E_change_percent": (100 * dE).tolist(),
        "E_max_deviation_points": float(100 * np.max(np.abs(dE - TRUE_E))),
        "E_mean_percent": float(100 * dE.mean()),
        "A_max_abs_change_percent": float(100 * np.max(np.abs(res.changes["A"]))),
        "max_freq_error_before": res.summary()["max_frequency_error_before"],
        "max_freq_error_after": res.summary()["max_frequency_error_after"],
        "expansion_error": res.expansion_error(res.truth_shapes).tolist(),
        "iterations": res.iterations,
        "seconds": res.seconds,
        "sensors": [list(d) for d in res.data.dofs],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_vb.json").write_text(json.dumps(s, indent=2))
    print(json.dumps(s))
    return s


if __name__ == "__main__":
    main(*sys.argv[1:])
