"""Real measured data: SMU's four-story laboratory shear frame (shake table).

Nominal lumped model as in SMU: 4-DOF chain with fixed base, floor mass 12.060/386.088 lbf s^2/in,
story stiffness 10 lbf/in. One stiffness factor per story (``from_matrices``: K = sum_j (1 + a_j) K_j,
K_j the story's 2x2 spring between floors j-1 and j). Measured ``test_frequency`` (Hz) and
``test_mode`` (floors 1-4 x modes 1-4) from ``FourStoryStructure.mat``.

Updated on modes 1-2 only; modes 3-4 are predicted and compared with the measurement (frequency
error and MAC, nominal vs updated). Main run: ``method="modal"`` (frequencies and shapes, unit
weights, ``shape_weight=1``). For comparison SB-EBE (``method="sbebe", zoom=False``) with both mode
weightings (``weights="none"`` and ``"relative"``): with 4 factors and 2 fully measured modes the
modal-force least-squares compromise depends on the weighting, and neither predicts the frequencies
of modes 3-4 as well as the modal fit.

Also the eighteen-story one-third-scale steel frame (E-Defense, ``ExpModalInfo_18DOF.mat``): 3 modes
at floors 3, 6, ..., 18 of SMU's 18-DOF shear model, updated with six stiffness factors (stories
1-3, 4-6, ..., 16-18; 18 story factors would be more than 3 modes can determine), bounds
[-0.5, 1.0], shape_weight 0.1. The fit reaches the three frequencies to 0.2 %, but the six factors
are not determined by 3 modes x 6 sensors: they move by tens of percent when shape_weight changes
(0.3 vs 0.1), and three groups (1-6, 7-12, 13-18) cannot fit the frequencies better than 1-5 %
without the top group stiffening 2.6x. Read the 18-story result as a fit, not as an identification.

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

def _smu_folder():
    """``shared/data/smu`` next to the checkout, or next to a parent folder (git worktrees)."""
    here = Path(__file__).resolve().parent.parent
    for d in [here.parent] + list(here.parents)[1:]:
        if (d / "shared" / "data" / "smu").is_dir():
            return d / "shared" / "data" / "smu"
    return here.parent / "shared" / "data" / "smu"


DATA = _smu_folder() / "FourStoryStructure.mat"
FLOOR_MASS = 12.060 / 386.088      # lbf s^2 / in
STORY_K = 10.0                     # lbf / in
NAMES = [f"k{j}" for j in range(1, 5)]


def story_stiffness(n, stories, k):
    """Stiffness of shear stories (0-based; story j joins floor j-1 and floor j, floor -1 = fixed base)."""
    A = np.zeros((n, n))
    for j in stories:
        A[j, j] += k[j]
        if j > 0:
            A[j - 1, j - 1] += k[j]
            A[j - 1, j] -= k[j]
            A[j, j - 1] -= k[j]
    return sp.csr_matrix(A)


def nominal_model(n=4, k=STORY_K, m=FLOOR_MASS):
    parts = [story_stiffness(n, [j], np.full(n, k)) for j in range(n)]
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


def run(weights, method="sbebe"):
    model = nominal_model()
    train = load_data([0, 1])
    full = load_data()
    t0 = time.perf_counter()
    if method == "modal":
        res = su.update(model, train, NAMES, method="modal", max_iter=100,
                        options=dict(shape_weight=1.0, tol=1e-9))
    else:
        res = su.update(model, train, NAMES, mass=False, zoom=False, method="sbebe", weights=weights)
    seconds = time.perf_counter() - t0
    f0, e0, m0 = compare(model, full)
    f1, e1, m1 = compare(res.model, full)
    summary = {
        "method": res.method,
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


DATA18 = DATA.parent / "ExpModalInfo_18DOF.mat"
STORY_K18 = 100.0 * np.array([1155, 1092, 1073, 1028, 1028, 990, 963, 938, 876, 840, 824, 788, 712, 660, 619,
                              562, 491, 363], dtype=float)        # kN/m
FLOOR_W18 = np.array([208.0] * 11 + [206.0] * 6 + [202.0])       # kN; mass = W / 9.8 (t)
GROUPS18 = [range(3 * g, 3 * g + 3) for g in range(6)]


def eighteen_story_model():
    parts = [story_stiffness(18, grp, STORY_K18) for grp in GROUPS18]
    names = [f"stories {g[0] + 1}-{g[-1] + 1}" for g in GROUPS18]
    return su.ParametricModel.from_matrices(parts, mass=sp.diags(FLOOR_W18 / 9.8), names=names), names


def eighteen_story_data():
    from scipy.io import loadmat
    d = loadmat(str(DATA18))
    f = np.asarray(d["freqExp"], dtype=float).ravel()
    psi = np.asarray(d["psiExp_m"], dtype=float)
    dofs = np.asarray(d["measDOFs"]).ravel().astype(int) - 1
    return su.ModalData(frequencies_hz=f, shapes=psi, dofs=[(int(i), "u") for i in dofs])


def run_eighteen():
    model, names = eighteen_story_model()
    data = eighteen_story_data()
    res = su.update(model, data, names, method="modal", bounds=(-0.5, 1.0), max_iter=100,
                    options={"shape_weight": 0.1})
    s = res.summary()
    return res, {"measured_hz": s["measured_frequencies_hz"], "frequencies_before_hz": s["frequencies_before_hz"],
                 "frequencies_after_hz": s["frequencies_after_hz"],
                 "frequency_error_before": s["frequency_error_before"],
                 "frequency_error_after": s["frequency_error_after"], "mac_before": s["mac_before"],
                 "mac_after": s["mac_after"], "changes": {k: float(v[0]) for k, v in res.changes.items()},
                 "iterations": res.iterations, "seconds": res.seconds}


def main(out="reports/real_shear_frames"):
    out = Path(out)
    runs = {"modal": run(None, method="modal")}
    runs.update({f"sbebe_{w}": run(w) for w in ("none", "relative")})
    su.report(runs["modal"][0], out / "four_story", title="4-story frame - modal")
    summary = {"case": "SMU four-story shear frame, 4 story factors, updated on modes 1-2",
               "runs": {w: s for w, (_, s) in runs.items()}}
    if DATA18.exists():
        res18, s18 = run_eighteen()
        su.report(res18, out / "eighteen_story", title="18-story frame - modal")
        summary["eighteen_story"] = s18
    out.mkdir(parents=True, exist_ok=True)
    (out / "real_shear_frames.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1] if len(sys.argv) > 1 else "reports/real_shear_frames"), indent=2))
