"""Real measured data: SMU's steel pedestrian bridge (946 DOF, 17 stiffness parts, singular mass).

FE model from ``SteelPedestrianBridgeExp.mat`` (``M0`` and the 17 substructure stiffness matrices
K_Frame, K_Truss, K_Conc1..11, K_y1, K_z1, K_y2, K_z2), measured modes from ``ExpModeInfo_FEM.mat``
(5 modes at the 58 ``measDOFs``, 1-based). Updating variables as SMU: K = sum_j (1 + a_j) K_j with
bounds frame/truss [-0.1, 0.1], concrete [-0.2, 0.4], springs [-1, 10]. The nominal model's first
two modes are swapped relative to the measured ones; frequencies and MAC are reported for the MAC
pairing (``res.pairs_before`` / ``res.pairs_after``).

Main run: the default call ``su.update(model, data, NAMES, bounds=bounds_smu())`` ("auto" ->
``"modal"``, a fit of frequencies and sensor shapes, SMU's formulation, with the "frequencies first"
weighting of :func:`skfem_update.weights.default_modal_weighting`: each relative eigenvalue error
weighs 1, each mode's normalized shape residual 0.01, so the shapes only decide between parameter
sets that fit the frequencies equally; mean MAC pays a little, 0.956 -> 0.931). The parameter
standard deviations come from the measured stds (first-order covariance). For comparison
``method="modal"`` with ``shape_weight = SHAPE_WEIGHT`` (0.05, the earlier configuration) and the
SB-EBE modal-force-residual run (``method="sbebe", zoom=False``), which on these data removes
support springs and creates mechanisms (see skfem_update/modal_fit.py for why).

The data are read from ``../shared/data/smu/`` (never copied into the repository).

Run: ``python examples/real_bridge.py [out_dir]``.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import skfem_update as su
from skfem_update.data.io import read_mat

def _smu_folder():
    """``shared/data/smu`` next to the checkout, or next to a parent folder (git worktrees)."""
    here = Path(__file__).resolve().parent.parent
    for d in [here.parent] + list(here.parents)[1:]:
        if (d / "shared" / "data" / "smu").is_dir():
            return d / "shared" / "data" / "smu"
    return here.parent / "shared" / "data" / "smu"


DATA = _smu_folder()
MODEL_FILE = DATA / "SteelPedestrianBridgeExp.mat"
MODES_FILE = DATA / "ExpModeInfo_FEM.mat"
NAMES = ["K_Frame", "K_Truss"] + [f"K_Conc{i}" for i in range(1, 12)] + ["K_y1", "K_z1", "K_y2", "K_z2"]


def bounds_smu():
    """SMU's bounds on the relative changes a_j."""
    out = {}
    for n in NAMES:
        if n in ("K_Frame", "K_Truss"):
            out[n] = (-0.1, 0.1)
        elif n.startswith("K_Conc"):
            out[n] = (-0.2, 0.4)
        else:
            out[n] = (-1.0, 10.0)
    return out


def load():
    """(model, data): the nominal bridge model and the measured modes."""
    from scipy.io import loadmat
    b = loadmat(str(MODEL_FILE))
    parts = [sp.csr_matrix(b[n]).astype(float) for n in NAMES]
    model = su.ParametricModel.from_matrices(parts, mass=sp.csr_matrix(b["M0"]).astype(float), names=NAMES)
    data = read_mat(MODES_FILE, eigenvalues="lambdaExp", shapes="psiExp_m", dofs="measDOFs",
                    dofs_file=MODEL_FILE, one_based=True, dof_map=lambda i: (i, "u"))
    return model, data


SHAPE_WEIGHT = 0.05


def run(weights="relative", method="auto"):
    """(result, seconds, bounds): the default call (``method="auto"``), ``"modal"`` with
    ``SHAPE_WEIGHT``, or SB-EBE (``method="sbebe"``, no zoom, mode ``weights``)."""
    model, data = load()
    w = su.mode_weights(data).mode if weights == "std" and method != "modal" else weights
    bnd = bounds_smu()
    t0 = time.perf_counter()
    if method == "auto":
        res = su.update(model, data, NAMES, bounds=bnd)
    elif method == "modal":
        res = su.update(model, data, NAMES, method="modal", bounds=bnd, max_iter=100,
                        options=dict(shape_weight=SHAPE_WEIGHT, tol=1e-6))
    else:
        res = su.update(model, data, NAMES, mass=False, zoom=False, method=method, bounds=bnd, weights=w)
    seconds = time.perf_counter() - t0
    return res, seconds, bnd


def digest(res, seconds, bnd, weights):
    s = res.summary()
    fe1 = np.asarray(s["frequency_error_after"], dtype=float)
    mac1 = np.asarray(s["mac_after"], dtype=float)
    ch = {k: float(v[0]) for k, v in s["changes"].items()}
    inside = all(bnd[k][0] - 1e-12 <= v <= bnd[k][1] + 1e-12 for k, v in ch.items())
    paired_ok = np.isfinite(fe1)
    return {
        "case": f"SMU steel pedestrian bridge, 17 stiffness parts, {res.method}",
        "weights": weights if isinstance(weights, str) else "array",
        "seconds": seconds,
        "iterations": s["iterations"],
        "converged": s["converged"],
        "message": s["message"],
        "measured_hz": s["measured_frequencies_hz"],
        "pairs_before": s["pairs_before"],
        "pairs_after": s["pairs_after"],
        "unpaired_after": s["unpaired_measured_after"],
        "frequencies_before_hz": s["frequencies_before_hz"],
        "frequencies_after_hz": s["frequencies_after_hz"],
        "frequency_error_before": s["frequency_error_before"],
        "frequency_error_after": s["frequency_error_after"],
        "mac_before": s["mac_before"],
        "mac_after": s["mac_after"],
        "mean_mac_before": float(np.mean(s["mac_before"])),
        "mean_mac_after": float(np.mean(mac1)),
        "max_abs_frequency_error_after": float(np.nanmax(np.abs(fe1))) if paired_ok.any() else None,
        "changes": ch,
        "inside_bounds": bool(inside),
        "parameter_std": {k: float(v[0]) for k, v in res.parameter_std.items()},
        "target_met": bool(paired_ok.all() and np.all(np.abs(fe1) < 0.01) and np.mean(mac1) >= 0.92 and inside),
        "residual_history": s["residual_history"],
    }


def main(out="reports/real_bridge", compare=True):
    out = Path(out)
    res, seconds, bnd = run(method="auto")
    summary = {"default": digest(res, seconds, bnd, "default call (auto: frequencies first)")}
    su.report(res, out / "default", title="SMU bridge - default call")
    if compare:
        res1, seconds1, _ = run(method="modal")
        summary["modal"] = digest(res1, seconds1, bnd, "unit, shape_weight=%g" % SHAPE_WEIGHT)
        su.report(res1, out / "modal", title="SMU bridge - modal, shape_weight %g" % SHAPE_WEIGHT)
        res2, seconds2, _ = run("relative", method="sbebe")
        summary["sbebe"] = digest(res2, seconds2, bnd, "relative")
        su.report(res2, out / "sbebe", title="SMU bridge - sbebe")
    out.mkdir(parents=True, exist_ok=True)
    (out / "real_bridge.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "reports/real_bridge"
    print(json.dumps(main(out), indent=2, default=str))
