"""Real measured data: SMU's four-story laboratory shear frame (shake table).

Nominal lumped model as in SMU: 4-DOF chain with fixed base, floor mass 12.060/386.088 lbf s^2/in,
story stiffness 10 lbf/in. One stiffness factor per story (``from_matrices``: K = sum_j (1 + a_j) K_j,
K_j the story's 2x2 spring between floors j-1 and j). Measured ``test_frequency`` (Hz) and
``test_mode`` (floors 1-4 x modes 1-4) from ``FourStoryStructure.mat``.

Updated on modes 1-2 only (``method="sbebe", zoom=False``, stiffness only); modes 3-4 are
predicted and compared with the measurement (frequency error and MAC, nominal vs updated).
Both mode weightings of ``update`` are run and reported (``weights="none"`` and the default
``"relative"``): with 4 factors and 2 fully measured modes (8 equations) the least-squares
compromise depends on the weighting, and the two give visibly different answers. The report
(``su.report``) is written for ``weights="none"``.

Data read from ``../shared/data/smu/`` (never copied into the repository).
Run: ``python examples/real_shear_frames.py [out_dir]``.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import skfem_update as su

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "smu" / "FourStoryStructure.mat"
FLOOR_MASS = 12.060 / 386.088      # lbf s^2 / in
STORY_K = 10.0                     # lbf / in
NAMES = [f"k{j}" for j in range(1, 5)]


def nominal_model(n=4, k=STORY_K, m=FLOOR_MASS):
    parts = []
    for j in range(n):                      # story j+1 connects floor j (0 = base, fixed) and floor j+1
        A = np.zeros((n, n))
        A[j, j] += k
        if j > 0:
            A[j - 1, j - 1] += k
            A[j - 1, j] -= k
            A[j, j - 1] -= k
        parts.append(sp.csr_matrix(A))
    return su.ParametricModel.from_matrices(parts, mass=sp.identity(n, format="csr") * m, names=NAMES)


def load_data(modes=None):
    from scipy.io import loadmat
    d = loadmat(str(DATA))
    f = np.asarray(d["test_frequency"], dtype=float).ravel()
    V = np.asarray(d["test_mode"], dtype=float)
    idx = np.arange(f.size) if modes is None else np.asarray(modes)
    return su.ModalData(frequencies_hz=f[idx], shapes=V[:, idx], dofs=[(i, "u") for i in range(4)],
                        names=[f"mode {i + 1}" for i in idx])


def compare(model, data):
    """Frequencies, relative errors and MAC of the model's modes paired by MAC with all measured modes."""
    f, V = model.modes(4)
    p = su.pair_modes(f, V, data.frequencies_hz, data.shapes, mac_min=0.3)
    M = su.mac(data.shapes, V)
    fa = np.full(data.n_modes, np.nan)
    mc = np.zeros(data.n_modes)
    for i, j in p.pairs:
        fa[i], mc[i] = f[j], M[i, j]
    return fa, (fa - data.frequencies_hz) / data.frequencies_hz, mc


def run(weights):
    model = nominal_model()
    train = load_data([0, 1])
    full = load_data()
    t0 = time.perf_counter()
    res = su.update(model, train, NAMES, mass=False, zoom=False, method="sbebe", weights=weights)
    seconds = time.perf_counter() - t0
    f0, e0, m0 = compare(model, full)
    f1, e1, m1 = compare(res.model, full)
    summary = {
        "weights": weights,
        "seconds": seconds, "iterations": res.iterations, "converged": bool(res.converged),
        "message": res.message,
        "measured_hz": full.frequencies_hz.tolist(),
        "frequencies_before_hz": f0.tolist(), "frequencies_after_hz": f1.tolist(),
        "frequency_error_before": e0.tolist(), "frequency_error_after": e1.tolist(),
        "mac_before": m0.tolist(), "mac_after": m1.tolist(),
        "changes": {k: float(v[0]) for k, v in res.changes.items()},
        "predicted_modes_3_4_max_abs_error_before": float(np.max(np.abs(e0[2:]))),
        "predicted_modes_3_4_max_abs_error_after": float(np.max(np.abs(e1[2:]))),
        "predicted_modes_3_4_mean_mac_before": float(np.mean(m0[2:])),
        "predicted_modes_3_4_mean_mac_after": float(np.mean(m1[2:])),
    }
    return res, summary


def main(out="reports/real_shear_frames"):
    runs = {w: run(w) for w in ("none", "relative")}
    su.report(runs["none"][0], out)
    summary = {"case": "SMU four-story shear frame, 4 story factors, updated on modes 1-2",
               "runs": {w: s for w, (_, s) in runs.items()}}
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "real_shear_frames.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1] if len(sys.argv) > 1 else "reports/real_shear_frames"), indent=2))
