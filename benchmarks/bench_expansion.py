"""Benchmark: assembly, modes, mode expansion (augmented LS vs. Woodbury vs. pypardiso), columns.

Plane-stress cantilever (ElementVector(ElementTriP1()) on a structured MeshTri of the
unit square, clamped on the left edge), built with ``ParametricModel.from_forms``.
Everything below is measured in one run and printed as a table with ratios.

    /tmp/venv/bin/python benchmarks/bench_expansion.py            # ~1e5 DOF
    /tmp/venv/bin/python benchmarks/bench_expansion.py --ndofs 20000

Expansion of one "measured" mode (mode 3 of the model sampled at n_M random translational
DOF, seeded) at two frequencies:

* w^2 = 0.9 * lambda_3 (between modes; Z = K - w^2 M indefinite, Z_NN regular);
* w^2 = an eigenvalue of the model with the sensors clamped (closest to 0.9 lambda_3),
  so Z_NN is singular to round-off.

Routes: ``expand_mode`` (augmented system, splu, want_Q=True: 1 + n_M right-hand sides),
the paper's Woodbury route (splu of Z_NN; A = Z_NN^T Z_NN + Z_MN^T Z_MN inverted with the
Woodbury identity, n_M + 1 solve pairs), and pypardiso on the same augmented system (same
1 + n_M right-hand sides) if importable.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import skfem

import skfem_update as su
from skfem_update.model.forms import plane_stress_forms
from skfem_update.linalg.expansion import expand_mode
from skfem_update.updating import ParameterSpace

NU = 0.3
stiffness, mass = plane_stress_forms(NU)


def build(ndofs):
    nside = max(3, int(round(np.sqrt(ndofs / 2.0))))
    x = np.linspace(0.0, 1.0, nside)
    mesh = skfem.MeshTri.init_tensor(x, x).with_boundaries({"left": lambda p: np.isclose(p[0], 0.0)})
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    model = su.ParametricModel.from_forms(basis, stiffness=stiffness, mass=mass,
                                          parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs("left").all())
    return mesh, basis, model


def tic():
    return time.perf_counter()


def augmented(Z, measured):
    n = Z.shape[0]
    mask = np.ones(n, bool)
    mask[measured] = False
    un = np.flatnonzero(mask)
    ZN = Z[:, un]
    a = float(abs(Z).max()) or 1.0
    Aug = sp.bmat([[a * sp.identity(n, format="csc"), ZN], [ZN.T, None]], format="csc")
    return Aug, un, a


def woodbury(Z, measured, vM):
    """Paper route: v_N = -A^{-1} b, A = Z_NN^T Z_NN + U U^T, U = Z_MN^T, via Woodbury."""
    n = Z.shape[0]
    mask = np.ones(n, bool)
    mask[measured] = False
    un = np.flatnonzero(mask)
    Zr = sp.csr_matrix(Z)
    ZNN = sp.csc_matrix(Zr[un][:, un])
    ZMN = Zr[measured][:, un]
    ZN = sp.csc_matrix(Z)[:, un]
    ZM = sp.csc_matrix(Z)[:, measured]
    out = {}
    t0 = tic()
    lu = spla.splu(ZNN, permc_spec="COLAMD")
    t_f = tic() - t0
    out["fill"] = (lu.L.nnz + lu.U.nnz)
    def Binv(X):                     # (Z_NN^T Z_NN)^{-1} X = Z_NN^{-1} Z_NN^{-T} X
        return lu.solve(lu.solve(X, trans="T"))
    U = ZMN.T.toarray()              # (nN, nM)
    b = ZN.T @ (ZM @ vM)
    W = Binv(U)                      # n_M solve pairs
    C = np.eye(U.shape[1]) + U.T @ W
    y = Binv(b)                      # 1 more pair
    vN = -(y - W @ np.linalg.solve(C, U.T @ y))
    out["time"] = tic() - t0
    out["t_factor"] = t_f
    v = np.zeros(n)
    v[measured] = vM
    v[un] = vN
    out["v"] = v
    # conditioning of Z_NN: ||Z_NN||_1 * ||Z_NN^{-1}||_1 (Hager/Higham estimate)
    inv = spla.LinearOperator(ZNN.shape, matvec=lambda x: lu.solve(x), rmatvec=lambda x: lu.solve(x, trans="T"),
                              dtype=float)
    try:
        out["cond"] = spla.onenormest(ZNN) * spla.onenormest(inv)
    except Exception:                # noqa: BLE001
        out["cond"] = np.nan
    out["condC"] = np.linalg.cond(C)
    return out


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def run_case(label, Z, measured, vM, Knnz, rows, have_pardiso, measure_fill=True):
    n = Z.shape[0]
    # augmented route (the library)
    t0 = tic()
    e = expand_mode(Z, measured, vM, want_Q=True)
    t_aug = tic() - t0
    Aug, un, a = augmented(Z, measured)
    if measure_fill:                 # expand_mode does not expose its LU: factor the same matrix again
        t0 = tic()
        lu = spla.splu(Aug, permc_spec="COLAMD")
        t_auglu = tic() - t0
        fill = f"{(lu.L.nnz + lu.U.nnz) / Knnz:.2f}"
        note = f"LU alone {t_auglu:.2f}s"
        del lu
    else:
        fill, note = "as (a)", "same pattern as (a); not refactored (time)"
    res_aug = np.linalg.norm(Z @ e.v) / np.linalg.norm(Z @ np.where(np.isin(np.arange(n), measured), e.v, 0))
    rows.append((label, "augmented splu (expand_mode)", t_aug, fill, "ref", f"{res_aug:.3e}", note))
    # Woodbury
    try:
        with np.errstate(all="ignore"):
            w = woodbury(Z, measured, vM)
        ok = np.all(np.isfinite(w["v"]))
        d = rel(w["v"], e.v) if ok else np.nan
        r = np.linalg.norm(Z @ w["v"]) / np.linalg.norm(Z @ np.where(np.isin(np.arange(n), measured), w["v"], 0)) \
            if ok else np.nan
        rows.append((label, "Woodbury (splu Z_NN)", w["time"], f"{w['fill'] / Knnz:.2f}", f"{d:.2e}", f"{r:.3e}",
                     f"cond1(Z_NN)~{w['cond']:.1e}, cond(C)={w['condC']:.1e}"))
        t_w = w["time"]
    except RuntimeError as ex:
        rows.append((label, "Woodbury (splu Z_NN)", np.nan, "-", "fail", "-", f"splu: {ex}"))
        t_w = np.nan
    # pypardiso
    if have_pardiso:
        import pypardiso
        rhs = np.zeros((Aug.shape[0], 1 + measured.size))
        rhs[:n, 0] = -(sp.csc_matrix(Z)[:, measured] @ vM)
        rhs[measured, 1 + np.arange(measured.size)] = 1.0
        A = sp.csr_matrix(Aug)
        solver = pypardiso.PyPardisoSolver()
        t0 = tic()
        sol = solver.solve(A, rhs)
        t_p = tic() - t0
        nnz_f = solver.get_iparm(18)     # iparm(18): nonzeros in the factors
        solver.free_memory(everything=True)
        v = e.v.copy()
        v[un] = sol[n:, 0]
        r = np.linalg.norm(Z @ v) / np.linalg.norm(Z @ np.where(np.isin(np.arange(n), measured), v, 0))
        rows.append((label, "pypardiso augmented", t_p, f"{nnz_f / Knnz:.2f}", f"{rel(v, e.v):.2e}", f"{r:.3e}",
                     "factor+solve, 1+n_M rhs"))
    else:
        rows.append((label, "pypardiso augmented", np.nan, "-", "-", "-", "skipped: pypardiso not importable"))
        t_p = np.nan
    return t_aug, t_w, t_p


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ndofs", type=int, default=100_000)
    ap.add_argument("--sensors", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        import pypardiso  # noqa: F401
        have_pardiso = True
    except Exception:        # noqa: BLE001
        have_pardiso = False

    t0 = tic()
    mesh, basis, model = build(args.ndofs)
    t_build = tic() - t0
    t0 = tic()
    K = model.K()
    t_K = tic() - t0
    t0 = tic()
    M = model.M()
    t_M = tic() - t0
    n = model.ndofs
    print(f"plane stress, P1 vector, {mesh.nelements} triangles, {n} free DOF, K.nnz={K.nnz}, "
          f"n_M={args.sensors}, seed={args.seed}")
    t0 = tic()
    f, V = model.modes(6)
    t_modes = tic() - t0
    lam = (2 * np.pi * f) ** 2

    rng = np.random.default_rng(args.seed)
    measured = np.sort(rng.choice(n, size=args.sensors, replace=False))   # every free DOF is ux or uy
    vM = V[measured, 2]

    rows = []
    w2a = 0.9 * lam[2]
    Za = sp.csc_matrix(K - w2a * M)
    ta = run_case("0.9*lam3", Za, measured, vM, K.nnz, rows, have_pardiso)

    mask = np.ones(n, bool)
    mask[measured] = False
    un = np.flatnonzero(mask)
    KNN = sp.csc_matrix(K[un][:, un])
    MNN = sp.csc_matrix(M[un][:, un])
    t0 = tic()
    mu, _ = spla.eigsh(KNN, k=1, M=MNN, sigma=w2a, which="LM")
    t_cl = tic() - t0
    w2b = float(mu[0])
    Zb = sp.csc_matrix(K - w2b * M)
    tb = run_case("clamped eig", Zb, measured, vM, K.nnz, rows, have_pardiso, measure_fill=False)

    E = ParameterSpace(model, ["E"])
    t0 = tic()
    cols = E.columns(model, V[:, :5], lam[:5], mass=False)
    t_cols = tic() - t0

    print()
    print(f"{'step':<46}{'time [s]':>10}")
    print("-" * 56)
    for name, t in [("build basis + model (from_forms)", t_build), ("assemble K (model.K())", t_K),
                    ("assemble M (model.M())", t_M), ("modes(6) (eigsh shift-invert)", t_modes),
                    (f"columns: {E.size} elements x 5 modes (E, mass=False)", t_cols)]:
        print(f"{name:<46}{t:>10.3f}")
    print(f"lambda_1..6 = {np.array2string(lam, precision=4)}")
    print(f"w^2 (a) = 0.9*lambda_3 = {w2a:.6g};  w^2 (b) = eigenvalue of sensors-clamped model = {w2b:.6g} "
          f"(eigsh {t_cl:.2f}s)")
    print(f"columns: {len(cols)} sparse matrices {cols[0].shape}, nnz/mode={cols[0].nnz}")
    print()
    hdr = f"{'case':<12}{'route':<30}{'time [s]':>9}{'fill/K':>8}{'rel diff':>10}{'||Zv||/||Z_M v_M||':>20}  note"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        tt = "n/a" if not np.isfinite(r[2]) else f"{r[2]:.3f}"
        print(f"{r[0]:<12}{r[1]:<30}{tt:>9}{r[3]:>8}{r[4]:>10}{r[5]:>20}  {r[6]}")
    print()
    for lab, (t_aug, t_w, t_p) in [("0.9*lam3", ta), ("clamped eig", tb)]:
        s = f"{lab:<12} augmented/Woodbury time = {t_aug / t_w:.2f}" if np.isfinite(t_w) else \
            f"{lab:<12} augmented/Woodbury time = n/a (Woodbury failed)"
        if np.isfinite(t_p):
            s += f";  augmented/pypardiso time = {t_aug / t_p:.2f}"
        print(s)
    print(f"expand_mode (0.9*lam3) / modes(6) time = {ta[0] / t_modes:.2f};  columns / assemble K = "
          f"{t_cols / t_K:.2f}")
    print("rel diff = ||v - v_aug|| / ||v_aug|| over the whole expanded shape; "
          "fill/K = nnz(L+U) / nnz(K) (pypardiso: iparm(18))")


if __name__ == "__main__":
    main()
