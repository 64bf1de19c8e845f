"""Peers of the default ``su.update`` call on the same problems, to the same accuracy, in the same run.

(a) **least_squares + finite differences** -- what a scikit-fem user would write: residuals =
    relative frequency errors and sensor-shape residuals (each analytical shape scaled to the
    measured one by least squares, divided by the measured norm), unit weights,
    ``scipy.optimize.least_squares(method="trf", jac="2-point")`` over the relative changes of E,
    bounds [-0.9, 1]. Each evaluation rebuilds the model (``model.with_parameters``) and solves
    ``model.modes(r)``. Run on the coarse plate (``localize_plate.build_case(2000)``, one parameter
    per element, 1,924 parameters) and on the 20,400-DOF plate with the elements grouped into 50
    blocks (a 10 x 5 grid of the plate, one factor per block).
(b) **classical eigen-sensitivity updater** -- Fox eigenvalue derivatives
    dlam_i/dx_e = phi_i^T dK_e/dx_e phi_i (mass-normalized phi, ``model.element_energies``) and
    Tikhonov-regularized Gauss-Newton on the relative eigenvalue errors, all elements:
    x+ = J^T (J J^T + alpha^2 I)^-1 (J x - r), alpha = 1e-3 ||J||_2, clipped to [-0.9, 1].
(c) **SMU pedestrian bridge** (real data, 17 substructure factors, SMU bounds): the default call
    ``su.update(model, data, NAMES, bounds=bounds_smu())`` ("auto" -> "modal", frequencies first:
    ``weights.default_modal_weighting``; also ``method="modal", options={"shape_weight": 0.05}``) against a plain
    ``least_squares`` (trf, 2-point) on MAC-paired relative frequency errors and 1 - MAC from the
    same start (all factors 0) inside the same bounds. Both results are scored by one function here
    (modes(r + 4), pairing by MAC): max |paired frequency error| and mean MAC.

"Same accuracy": the plate peers stop as soon as their max frequency error reaches the default
call's (measured first, in this run), or at a wall-clock budget (``--budget``, per peer); the time
ratio is peer / default call. Accuracy is also scored by the share of sum |dE| inside the truth
patch + 1 ring.

Run: ``python benchmarks/bench_peers.py [--parts plate,bridge] [--budget 600] [--json PATH]``.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import least_squares, linear_sum_assignment

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

import skfem_update as su  # noqa: E402


class _Stop(Exception):
    pass


# ------------------------------------------------------------------ plate helpers
def sensor_index(model, data):
    return data.resolve(model)


def score(model, data, x, case, mod):
    """(max |freq err|, mean MAC, patch share) of relative changes x of E (index pairing, checked by MAC)."""
    E0 = model.parameters["E"]
    m = model.with_parameters(E=E0 * (1 + x))
    f, V = m.modes(len(data.frequencies_hz))
    idx = sensor_index(model, data)
    A, B = V[idx], data.shapes
    mac = (np.sum(A * B, 0) ** 2) / (np.sum(A * A, 0) * np.sum(B * B, 0))
    err = np.abs(f / data.frequencies_hz - 1)
    return float(err.max()), float(mac.mean()), mod.patch_share(model, x, case.patch)


class Residual:
    """Frequency + sensor-shape residuals of E = E0 (1 + G x) with a wall-clock budget and a target."""

    def __init__(self, model, data, G=None, target=None, budget=np.inf):
        self.model, self.data, self.G = model, data, G
        self.E0 = model.parameters["E"]
        self.idx = sensor_index(model, data)
        self.fm = np.asarray(data.frequencies_hz)
        self.phim = data.shapes
        self.target, self.budget = target, budget
        self.t0 = time.perf_counter()
        self.nev = 0
        self.best = None                # (max freq err, x)
        self.reached = False

    def __call__(self, p):
        if time.perf_counter() - self.t0 > self.budget:
            raise _Stop("budget")
        x = p if self.G is None else self.G @ p
        m = self.model.with_parameters(E=self.E0 * (1 + x))
        f, V = m.modes(self.fm.size)
        self.nev += 1
        A = V[self.idx]
        c = np.sum(A * self.phim, 0) / np.sum(A * A, 0)
        rs = (A * c - self.phim) / np.linalg.norm(self.phim, axis=0)
        rf = f / self.fm - 1
        e = float(np.abs(rf).max())
        if self.best is None or e < self.best[0]:
            self.best = (e, np.array(p, copy=True))
        if self.target is not None and e <= self.target:
            self.reached = True
            raise _Stop("target")
        return np.concatenate([rf, rs.ravel()])


def peer_least_squares(model, data, target, budget, G=None):
    n = model.nelements if G is None else G.shape[1]
    R = Residual(model, data, G=G, target=target, budget=budget)
    t0 = time.perf_counter()
    msg = "converged"
    try:
        out = least_squares(R, np.zeros(n), jac="2-point", bounds=(-0.9, 1.0), method="trf")
        p = out.x
        msg = out.message
    except _Stop as e:
        p = R.best[1]
        msg = "reached the default call's accuracy" if str(e) == "target" else f"budget {budget:.0f} s exhausted"
    wall = time.perf_counter() - t0
    x = p if G is None else G @ p
    return x, wall, R.nev, msg


def peer_fox(model, data, target, budget, max_iter=30):
    """Fox eigenvalue derivatives + Tikhonov Gauss-Newton on relative eigenvalue errors, all elements."""
    t0 = time.perf_counter()
    E0 = model.parameters["E"]
    lam_m = (2 * np.pi * np.asarray(data.frequencies_hz)) ** 2
    r_n = lam_m.size
    x = np.zeros(model.nelements)
    nev, msg = 0, f"max_iter={max_iter}"
    for it in range(max_iter):
        m = model.with_parameters(E=E0 * (1 + x))
        f, V = m.modes(r_n)
        nev += 1
        lam = (2 * np.pi * f) ** 2
        if np.abs(f / data.frequencies_hz - 1).max() <= target:
            msg = f"reached the default call's accuracy at iteration {it}"
            break
        if time.perf_counter() - t0 > budget:
            msg = f"budget {budget:.0f} s exhausted"
            break
        energ = m.element_energies(V, "K")          # (ne, r): phi^T K_e phi at the current E
        J = (energ / (1 + x)[:, None]).T / lam_m[:, None]       # d(lam_i / lam_m_i) / dx_e
        r = lam / lam_m - 1
        alpha2 = (1e-3 * np.linalg.norm(J, 2)) ** 2
        x = J.T @ np.linalg.solve(J @ J.T + alpha2 * np.eye(r_n), J @ x - r)
        x = np.clip(x, -0.9, 1.0)
    return x, time.perf_counter() - t0, nev, msg


def block_groups(model, nx=10, ny=5):
    """Element -> block indicator (ne, nx ny) on an nx x ny grid of the bounding box."""
    c = model.points[model.cells].mean(axis=1)
    lo, hi = model.points.min(axis=0), model.points.max(axis=0)
    ix = np.minimum((nx * (c[:, 0] - lo[0]) / (hi - lo)[0]).astype(int), nx - 1)
    iy = np.minimum((ny * (c[:, 1] - lo[1]) / (hi - lo)[1]).astype(int), ny - 1)
    g = ix * ny + iy
    return sp.csr_matrix((np.ones(g.size), (np.arange(g.size), g)), shape=(g.size, nx * ny))


def plate_part(budget):
    import localize_plate as lp

    rows = []
    for label, ndofs, peers in (("coarse plate", 2000, ("lsq", "fox")), ("plate", 20400, ("lsq50", "fox"))):
        case = lp.build_case(ndofs) if ndofs == 20400 else lp.build_case(ndofs, patch_elements=29)
        model, data = case.model, case.data
        e0 = score(model, data, np.zeros(model.nelements), case, lp)
        t0 = time.perf_counter()
        res = su.update(model, data, parameters=["E"])
        t_def = time.perf_counter() - t0
        x_def = res.changes["E"]
        e_def = score(model, data, x_def, case, lp)
        base = dict(problem=f"{label} {model.ndofs} DOF, {model.nelements} elements", err_before=e0[0],
                    mac_before=e0[1])
        rows.append(dict(base, peer=f"default su.update ({res.method})", wall=t_def, ratio=1.0, evals=None,
                         err=e_def[0], mac=e_def[1], share=e_def[2], msg=str(res.summary().get("message"))))
        print(f"  {label}: default {t_def:.1f} s, err {e_def[0]:.2e}, share {e_def[2]:.2f}", flush=True)
        target = e_def[0]
        for peer in peers:
            if peer == "lsq":
                x, w, nev, msg = peer_least_squares(model, data, target, budget)
                name = f"least_squares FD, {model.nelements} params"
            elif peer == "lsq50":
                G = block_groups(model)
                x, w, nev, msg = peer_least_squares(model, data, target, budget, G=G)
                name = f"least_squares FD, {G.shape[1]} blocks"
            else:
                x, w, nev, msg = peer_fox(model, data, target, budget)
                name = f"Fox + Tikhonov GN, {model.nelements} params"
            e = score(model, data, x, case, lp)
            rows.append(dict(base, peer=name, wall=w, ratio=w / t_def, evals=nev, err=e[0], mac=e[1], share=e[2],
                             msg=msg))
            print(f"  {label}: {name}: {w:.1f} s, err {e[0]:.2e}, share {e[2]:.2f} ({msg})", flush=True)
    return rows


# ------------------------------------------------------------------ bridge
def bridge_part(budget):
    import real_bridge as rb

    if not rb.MODEL_FILE.is_file():          # the example searches the checkout's parents itself
        return [dict(problem="SMU bridge", peer="skipped", msg=f"{rb.MODEL_FILE} absent")]
    model, data = rb.load()
    bnd = rb.bounds_smu()
    lo = np.array([bnd[n][0] for n in rb.NAMES])
    hi = np.array([bnd[n][1] for n in rb.NAMES])
    from scipy.io import loadmat
    b = loadmat(str(rb.MODEL_FILE))
    parts = [sp.csr_matrix(b[n]).astype(float) for n in rb.NAMES]
    M0 = sp.csc_matrix(b["M0"]).astype(float)
    idx = data.resolve(model)
    fm = np.asarray(data.frequencies_hz)
    phim = data.shapes
    r = fm.size

    def modes(a, k):
        K = sum((1 + ai) * Ki for ai, Ki in zip(a, parts)).tocsc()
        w, V = spla.eigsh(K, k=k, M=M0, sigma=0, which="LM")
        o = np.argsort(w)
        return np.sqrt(np.abs(w[o])) / (2 * np.pi), V[:, o]

    def paired(a, k=r + 4):
        f, V = modes(a, k)
        A = V[idx]
        mac = (B := phim).T @ A
        mac = mac ** 2 / np.outer(np.sum(B * B, 0), np.sum(A * A, 0))
        ri, ci = linear_sum_assignment(-mac)
        o = np.argsort(ri)
        ci = ci[o]
        return f[ci] / fm - 1, mac[np.arange(r), ci]

    def evaluate(a):
        e, mac = paired(a)
        return float(np.abs(e).max()), float(mac.mean())

    e0 = evaluate(np.zeros(len(parts)))
    t0 = time.perf_counter()
    res = su.update(model, data, rb.NAMES, bounds=bnd)
    t_def = time.perf_counter() - t0
    a_def = np.array([res.changes[n][0] for n in rb.NAMES])
    s = res.summary()
    e_def = evaluate(a_def)
    fe = np.asarray(s["frequency_error_after"], dtype=float)
    rows = [dict(problem="SMU bridge 946 DOF, 17 factors", peer=f"default su.update ({res.method})", wall=t_def,
                 ratio=1.0, err_before=e0[0], mac_before=e0[1], err=e_def[0], mac=e_def[1],
                 err_summary=float(np.nanmax(np.abs(fe))), mac_summary=float(np.mean(s["mac_after"])),
                 evals=None, msg=str(s.get("message")), changes=dict(zip(rb.NAMES, a_def.tolist())))]
    print(f"  bridge default: {t_def:.1f} s, err {e_def[0]:.4%}, MAC {e_def[1]:.4f}", flush=True)
    # the earlier configuration of examples/real_bridge.py (explicit shape_weight 0.05)
    t0 = time.perf_counter()
    res2 = su.update(model, data, rb.NAMES, method="modal", bounds=bnd, max_iter=100,
                     options=dict(shape_weight=rb.SHAPE_WEIGHT, tol=1e-6))
    t_ex = time.perf_counter() - t0
    a_ex = np.array([res2.changes[n][0] for n in rb.NAMES])
    e_ex = evaluate(a_ex)
    rows.append(dict(problem="SMU bridge 946 DOF, 17 factors", peer=f"su.update modal, shape_weight {rb.SHAPE_WEIGHT}",
                     wall=t_ex, ratio=t_ex / t_def, err_before=e0[0], mac_before=e0[1], err=e_ex[0], mac=e_ex[1],
                     evals=None, msg=str(res2.summary().get("message")), changes=dict(zip(rb.NAMES, a_ex.tolist()))))
    print(f"  bridge example config: {t_ex:.1f} s, err {e_ex[0]:.4%}, MAC {e_ex[1]:.4f}", flush=True)
    nev = [0]

    def resid(a):
        nev[0] += 1
        e, mac = paired(a)
        return np.concatenate([e, 1 - mac])

    t0 = time.perf_counter()
    out = least_squares(resid, np.zeros(len(parts)), jac="2-point", bounds=(lo, hi), method="trf")
    t_lsq = time.perf_counter() - t0
    e_l = evaluate(out.x)
    rows.append(dict(problem="SMU bridge 946 DOF, 17 factors", peer="least_squares FD (freq + 1-MAC)", wall=t_lsq,
                     ratio=t_lsq / t_def, err_before=e0[0], mac_before=e0[1], err=e_l[0], mac=e_l[1], evals=nev[0],
                     msg=out.message, changes=dict(zip(rb.NAMES, out.x.tolist()))))
    print(f"  bridge least_squares: {t_lsq:.1f} s, err {e_l[0]:.4%}, MAC {e_l[1]:.4f}", flush=True)
    # the classical eigen-sensitivity updater: Fox derivatives d lam_i / d a_j = phi_i^T K_j phi_i
    # of the MAC-paired modes, Tikhonov Gauss-Newton on the relative eigenvalue errors, clipped to
    # the bounds, until the default call's max frequency error is reached (or 30 iterations)
    t0 = time.perf_counter()
    a, nev_f, msg = np.zeros(len(parts)), 0, "max_iter=30"
    lam_m = (2 * np.pi * fm) ** 2
    for it in range(30):
        f, V = modes(a, r + 4)
        nev_f += 1
        A = V[idx]
        mac = phim.T @ A
        mac = mac ** 2 / np.outer(np.sum(phim * phim, 0), np.sum(A * A, 0))
        ri, ci = linear_sum_assignment(-mac)
        ci = ci[np.argsort(ri)]
        if np.abs(f[ci] / fm - 1).max() <= e_def[0]:
            msg = f"reached the default call's accuracy at iteration {it}"
            break
        P = V[:, ci] / np.sqrt(np.einsum("ij,ij->j", V[:, ci], M0 @ V[:, ci]))   # mass-normalized
        J = np.column_stack([np.einsum("ij,ij->j", P, Kj @ P) for Kj in parts]) / lam_m[:, None]
        res_l = (2 * np.pi * f[ci]) ** 2 / lam_m - 1
        alpha2 = (1e-3 * np.linalg.norm(J, 2)) ** 2
        a = np.clip(a + J.T @ np.linalg.solve(J @ J.T + alpha2 * np.eye(r), -res_l), lo, hi)
    t_fox = time.perf_counter() - t0
    e_f = evaluate(a)
    rows.append(dict(problem="SMU bridge 946 DOF, 17 factors", peer="Fox + Tikhonov GN (eigenvalues)", wall=t_fox,
                     ratio=t_fox / t_def, err_before=e0[0], mac_before=e0[1], err=e_f[0], mac=e_f[1], evals=nev_f,
                     msg=msg, changes=dict(zip(rb.NAMES, a.tolist()))))
    print(f"  bridge Fox + Tikhonov: {t_fox:.1f} s, err {e_f[0]:.4%}, MAC {e_f[1]:.4f}", flush=True)
    return rows


def fmt(rows):
    h = f"{'problem':<38}{'peer':<36}{'wall s':>8}{'x default':>10}{'#evals':>8}{'max err':>10}{'mean MAC':>9}{'share':>7}  note"
    out = [h, "-" * len(h)]
    for r in rows:
        if "wall" not in r:
            out.append(f"{r['problem']:<38}{r['peer']:<36} {r['msg']}")
            continue
        sh = f"{r['share']:7.2f}" if r.get("share") is not None else f"{'-':>7}"
        ev = f"{r['evals']:8d}" if r.get("evals") is not None else f"{'-':>8}"
        out.append(f"{r['problem']:<38}{r['peer']:<36}{r['wall']:8.1f}{r['ratio']:10.2f}{ev}{100 * r['err']:9.4f}%"
                   f"{r['mac']:9.4f}{sh}  {r['msg'][:70]}")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--parts", default="plate,bridge")
    p.add_argument("--budget", type=float, default=420.0, help="wall-clock budget per plate peer [s]")
    p.add_argument("--json", default=str(ROOT / "reports" / "bench_peers.json"))
    a = p.parse_args(argv)
    up0 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print("uptime before:", up0, flush=True)
    rows = []
    for part in a.parts.split(","):
        rows += {"plate": plate_part, "bridge": bridge_part}[part](a.budget)
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(dict(uptime_before=up0, rows=rows), indent=1, default=str))
    up1 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(fmt(rows))
    print("ratio = peer wall / default call wall (same problem, same run); err = max |relative frequency "
          "error| (plate: index pairing; bridge: MAC pairing over modes(r + 4)); share = sum |dE| in the "
          "truth patch + 1 ring / sum |dE|")
    print("uptime after: ", up1)
    Path(a.json).write_text(json.dumps(dict(uptime_before=up0, uptime_after=up1, rows=rows), indent=1, default=str))


if __name__ == "__main__":
    main()
