"""Regions that finish (issue #20 items 3-4): the default ``su.update`` call on compact soft patches.

Cases (builders in ``examples/localize_plate.py`` and ``examples/localize_bracket.py``; the updater
sees the analytical model and the data only, the truth patch is used for scoring after the run):

* ``plate:NDOF:WHERE[:SEED[:ASPECT[:ORDER]]]`` -- plane-stress cantilever plate, E -40 % in a patch
  of 1.5 % of the elements (300 at 20,400 DOF, 29 at 2,000), 6 modes at 38 sensors; WHERE =
  interior | edge | corner | root | two (two disjoint patches of half the elements each); ASPECT =
  length / height (default 2); ORDER 2: P2 triangles;
* ``solid:NDOF[:SEED]`` -- 3D tet block 4 x 1 x 0.6 clamped at x = 0, E -40 % in a ball of 1.5 % of
  the tets, 6 modes at 42 sensors on the top face;
* ``beam:NEL[:SEED]`` -- the slender tet beam of issue #20 (576 or 1,080 tets, 15 soft tets, 8 modes
  at 30 sensors);
* ``quad:NDOF:WHERE[:SEED]`` -- the plate of ``plate`` on bilinear quadrilaterals (E -40 % in 1.5 %
  of the cells);
* ``hex:NDOF[:SEED]`` -- the block of ``solid`` on trilinear hexahedra (E -40 % in a ball of 1.5 %);
* a ``+noise`` suffix (e.g. ``plate:20400:edge:0+noise``): 1 % shape and 0.1 % frequency noise with
  the standard deviations in the data;
* a ``+grad`` suffix (noise-free cases): the change graded across the patch, -20 % to -60 % along x
  (no piecewise-constant region fits it: the honest status is short of ``converged``); ``+mixed``: the
  patch elements right of its mean x at -20 % (with ``two``: two patches of different strength).

For each case, in one fresh subprocess (peak memory and timings of that case alone):

1. the **floor reference**: one iteration of any sensitivity method = one eigen-solution of the
   analytical model (``model.modes(r + 4)``, the count the region search computes) + ``r``
   factorizations of ``K - lam_i M`` (SuperLU ``splu`` and, when pypardiso imports, PARDISO), timed
   before and after the update (their mean is used: the machine is shared);
2. the default call ``su.update(model, data, parameters=["E"])``;
3. scores: ``share`` = sum |dE| inside the truth patch grown by one ring / sum |dE|; ``patch mean``
   = area-weighted mean change over the truth patch; ``region`` = elements and mean change of the
   largest connected region reported (``res.regions[0]``); ``err x`` = max relative paired
   frequency error before / after; ``resid`` = weighted residual norm after / before; ``x floor``
   = update seconds / reference seconds (splu and PARDISO references).

Run: ``python benchmarks/bench_regions.py [--cases plate:20400:edge,...] [--json PATH] [--no-finish]
[--no-relax] [--reduced | --ab]`` (``--reduced``: the trials of the relaxation and the boundary
moves screened on the reduced model first, ``refine.REDUCED_TRIALS``, off by default; ``--ab``: each
case run without (A) and with (B) the reduced trials, back to back)
(``uptime`` is printed before and after: the ratios are measured side by side, the seconds depend
on the load).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

DEFAULT_CASES = ("plate:20400:interior,plate:20400:edge,plate:20400:interior+noise,plate:20400:edge+noise,"
                 "solid:2600,solid:2600+noise,solid:20280,solid:20280+noise,beam:576,beam:1080,beam:576+noise")


#: extra keywords of the update (``--method``: e.g. the balls alone for comparison)
UPDATE_KW: dict = {}


def build(spec: str):
    """(case, scoring module) for a case spec (see module doc)."""
    if "+grad" in spec:
        return graded(*build(spec.replace("+grad", "")))
    if "+mixed" in spec:
        return mixed(*build(spec.replace("+mixed", "")))
    noisy = spec.endswith("+noise")
    parts = spec.replace("+noise", "").split(":")
    kind = parts[0]
    noise = {"noise": 0.01, "frequency_noise": 0.001} if noisy else {}
    if kind == "plate":
        import localize_plate as mod
        n, where = int(parts[1]), (parts[2] if len(parts) > 2 else "interior")
        seed = int(parts[3]) if len(parts) > 3 else 0
        aspect = float(parts[4]) if len(parts) > 4 else None
        order = int(parts[5]) if len(parts) > 5 else 1
        # the patch: 1.5 % of the elements (300 of the 20,160 of the 20,400-DOF plate of issue #20)
        n_el = 20160 * n / 20400 if aspect is None and order == 1 else 2 * np.prod(mod.grid_for(n // order ** 2))
        return mod.build_case(n, patch_elements=max(6, round(0.015 * n_el * 300 / 302.4)), where=where, seed=seed,
                              aspect=aspect, order=order, **noise), mod
    if kind == "quad":
        return quad_case(int(parts[1]), parts[2] if len(parts) > 2 else "interior",
                         int(parts[3]) if len(parts) > 3 else 0, **noise)
    import localize_bracket as mod
    seed = int(parts[2]) if len(parts) > 2 else 0
    if kind == "hex":
        return hex_case(int(parts[1]), seed, **noise)
    if kind == "solid":
        return mod.build_case(int(parts[1]), seed=seed, **noise), mod
    if kind == "beam":
        return mod.tet_beam(int(parts[1]), seed=seed, noise=noise.get("noise", 0.0)), mod
    raise ValueError(f"unknown case kind {kind!r} in {spec!r}")


def _data_case(mod, model, patch, seed, n_modes, sensors, noise=0.0, frequency_noise=0.0, change=-0.4):
    import skfem_update as su

    E = model.parameters["E"].copy()
    E[patch] *= 1.0 + change
    truth = model.with_parameters(E=E)
    data = su.ModalData.from_model(truth, modes=range(n_modes), dofs=sensors, noise=noise,
                                   frequency_noise=frequency_noise, seed=seed)
    return mod.Case(truth=truth, model=model, data=data, patch=patch, change=change), mod


def graded(case, mod):
    """The case with the change graded across its patch (``+grad``): -20 % at its smallest x to
    -60 % at its largest (mean about -40 %), a field no piecewise-constant region fits exactly."""
    import skfem_update as su

    model, patch = case.model, case.patch
    cx = model.points[model.cells[patch]].mean(axis=1)[:, 0]
    t = (cx - cx.min()) / max(cx.max() - cx.min(), 1e-12)
    E = model.parameters["E"].copy()
    E[patch] *= 1.0 - 0.2 - 0.4 * t
    truth = model.with_parameters(E=E)
    d = case.data
    data = su.ModalData.from_model(truth, modes=range(d.n_modes), dofs=d.dofs)
    return mod.Case(truth=truth, model=model, data=data, patch=patch, change=float(np.mean(-0.2 - 0.4 * t))), mod


def mixed(case, mod):
    """The case with its patch elements right of the patch's mean x at -20 % instead of -40 %
    (``+mixed``; with ``where=two``: two patches of different strength)."""
    import skfem_update as su

    model, patch = case.model, case.patch
    cx = model.points[model.cells[patch]].mean(axis=1)[:, 0]
    ch = np.where(cx > cx.mean(), -0.2, -0.4)
    E = model.parameters["E"].copy()
    E[patch] *= 1.0 + ch
    truth = model.with_parameters(E=E)
    d = case.data
    data = su.ModalData.from_model(truth, modes=range(d.n_modes), dofs=d.dofs)
    return mod.Case(truth=truth, model=model, data=data, patch=patch, change=float(np.mean(ch))), mod


def quad_case(ndofs: int, where: str = "interior", seed: int = 0, noise=0.0, frequency_noise=0.0):
    """The plane-stress cantilever of ``localize_plate`` on bilinear quadrilaterals (cells twice
    the size of the triangle pairs, so the same DOF count), E -40 % in 1.5 % of the cells."""
    import skfem

    import localize_plate as mod
    import skfem_update as su

    rng = np.random.default_rng(seed)
    nx, ny = mod.grid_for(ndofs)
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0, 2.0, nx + 1), np.linspace(0, 1.0, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementQuad1()))
    k, m = su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    patch = mod.disk_patch(model, max(6, round(0.015 * model.nelements)), rng, where)
    return _data_case(mod, model, patch, seed, 6, mod.sensor_grid(model, 38), noise, frequency_noise)


def hex_case(ndofs: int, seed: int = 0, noise=0.0, frequency_noise=0.0):
    """The clamped block of ``localize_bracket`` on trilinear hexahedra, E -40 % in a ball of 1.5 %
    of the cells in its clamped half."""
    import skfem

    import localize_bracket as mod
    import skfem_update as su

    rng = np.random.default_rng(seed)
    nx, ny, nz = mod.grid_for(ndofs)
    lx, ly, lz = mod.SIZE
    mesh = skfem.MeshHex.init_tensor(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1),
                                     np.linspace(0, lz, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementHex1()))
    k, m = mod.solid_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    patch = mod.ball_patch(model, max(6, round(0.015 * model.nelements)), rng)
    return _data_case(mod, model, patch, seed, 6, mod.sensor_grid(model, 42), noise, frequency_noise)


def reference(model, r: int, k: int, route: str) -> float:
    """Seconds of one iteration's floor: one eigen-solution of k modes (fresh model, no cache) and
    r factorizations of K - lam_i M at its r lowest eigenvalues."""
    import scipy.sparse.linalg as spla

    from skfem_update.linalg.factor import Factorization

    fresh = model.with_parameters(E=model.parameters["E"])
    fresh.K(), fresh.M()                                 # assembly is not part of the floor
    t0 = time.perf_counter()
    f, _ = fresh.modes(k)
    t = time.perf_counter() - t0
    K, M = model.K(), model.M()
    for li in (2 * np.pi * np.asarray(f[:r])) ** 2:
        A = (K - li * M).tocsc()
        t0 = time.perf_counter()
        if route == "splu":
            lu = spla.splu(A, permc_spec="COLAMD")
            del lu
        else:
            Factorization(A, "pardiso").free()
        t += time.perf_counter() - t0
    return t


def score(case, mod, res) -> dict:
    from skfem_update.model.geometry import element_measures

    model = case.model
    ch = res.changes["E"]
    meas = element_measures(model)
    s = res.summary()
    e0, e1 = s["max_frequency_error_before"], s["max_frequency_error_after"]
    reg = res.regions[0] if res.regions else None
    return {"share": mod.patch_share(model, ch, case.patch),
                "patch_mean": float(np.sum(ch[case.patch] * meas[case.patch]) / meas[case.patch].sum()),
                "region_elements": len(reg["elements"]) if reg else 0,
                "region_mean": float(reg["mean_change"]) if reg else 0.0, "n_regions": len(res.regions),
                "err_before": e0, "err_after": e1, "err_factor": e0 / e1 if e1 > 0 else float("inf"),
                "residual_ratio": float(res.cost.get("residual_ratio", np.nan)), "status": res.status,
                "stop": res.cost.get("stop"), "message": res.message}


def one(spec: str) -> dict:
    import skfem_update as su

    t0 = time.perf_counter()
    case, mod = build(spec)
    t_build = time.perf_counter() - t0
    r, k = len(case.data.frequencies_hz), min(case.model.ndofs - 1, len(case.data.frequencies_hz) + 4)
    try:
        import pypardiso  # noqa: F401
        routes = ["splu", "pardiso"]
    except ImportError:
        routes = ["splu"]
    ref = {rt: [reference(case.model, r, k, rt)] for rt in routes}
    t0 = time.perf_counter()
    res = su.update(case.model, case.data, parameters=["E"], **UPDATE_KW)
    wall = time.perf_counter() - t0
    for rt in routes:
        ref[rt].append(reference(case.model, r, k, rt))
    row = {"case": spec, "ndofs": int(case.model.ndofs), "nelements": int(case.model.nelements),
           "patch": int(case.patch.size), "truth": float(case.change), "method": res.method, "wall": wall,
           "build": t_build, "ref": {rt: float(np.mean(v)) for rt, v in ref.items()},
           "ratio": {rt: wall / float(np.mean(v)) for rt, v in ref.items()},
           "jacobians": int(res.cost.get("jacobians", 0)), "eigensolutions": int(res.cost.get("eigensolutions", 0)),
           "factorizations": int(res.cost.get("factorizations", 0)),
           "reduced_trials": int(res.cost.get("reduced_trials", 0)),
           "reduced_misses": int(res.cost.get("reduced_misses", 0)),
           "reduced_skips": int(res.cost.get("reduced_skips", 0)),
           "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    row.update(score(case, mod, res))
    return row


def fmt(rows) -> str:
    h = (f"{'case':<28}{'DOF':>7}{'elems':>7}{'patch':>6} {'method':<8}{'share':>6}{'p.mean':>7}{'region':>12}"
         f"{'err0 %':>7}{'err x':>8}{'resid':>9}{'sec':>7}{'x splu':>7}{'x pard':>7}{'#jac':>5}{'#eig':>5}"
         " status / stop")
    out = [h, "-" * len(h)]
    for w in rows:
        if "error" in w:
            out.append(f"{w['case']:<28} FAILED: {w['error'][-300:]}")
            continue
        reg = f"{w['region_elements']}@{100 * w['region_mean']:+.1f}%"
        out.append(f"{w['case']:<28}{w['ndofs']:>7}{w['nelements']:>7}{w['patch']:>6} {w['method']:<8}"
                   f"{w['share']:6.2f}{100 * w['patch_mean']:+6.1f}%{reg:>12}{100 * w['err_before']:7.3f}"
                   f"{w['err_factor']:8.0f}"
                   f"{w['residual_ratio']:9.1e}{w['wall']:7.1f}{w['ratio'].get('splu', np.nan):7.1f}"
                   f"{w['ratio'].get('pardiso', np.nan):7.1f}{w['jacobians']:5d}{w['eigensolutions']:5d} "
                   f"{w['status']} / {w['stop']}"
                   + (f" [reduced {w['reduced_trials']}, skipped {w.get('reduced_skips', 0)}, "
                      f"misses {w.get('reduced_misses', 0)}]"
                      if w.get("reduced_trials") else ""))
    out.append("share: sum |dE| in the truth patch + 1 ring / sum |dE|; p.mean: mean change over the truth patch "
               "(truth -40 %); region: elements@mean change of the largest reported region; err0: max relative "
               "frequency error of the analytical model; err x: max frequency error before / after; resid: "
               "weighted residual after / before; x splu, x pard: update seconds / "
               "(1 eigen-solution + r factorizations), measured before and after the update in the same process.")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=DEFAULT_CASES)
    p.add_argument("--json", default=str(ROOT / "reports" / "bench_regions.json"))
    p.add_argument("--method", default="auto", help="update method (default: the auto choice)")
    p.add_argument("--balls-only", action="store_true",
                   help="regions without the boundary refinement (the search before it), for comparison")
    p.add_argument("--no-finish", action="store_true",
                   help="regions and boundary moves without the element-level finish (the whole budget for the moves)")
    p.add_argument("--no-relax", action="store_true",
                   help="regions, boundary moves and the element finish without the boundary relaxation")
    p.add_argument("--reduced", action="store_true",
                   help="screen the trials of the relaxation and the boundary moves on the reduced model first")
    p.add_argument("--no-reduced", action="store_true",
                   help="every trial of the relaxation and the boundary moves evaluated in full (no reduced model)")
    p.add_argument("--ab", action="store_true",
                   help="each case twice back to back: --no-reduced (A), then --reduced (B)")
    p.add_argument("--one", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    UPDATE_KW.update(method=a.method)
    if a.balls_only:
        import functools

        import skfem_update.methods.regions as loc
        loc.localize_regions = functools.partial(loc.localize_regions, refine=False)
    if a.no_finish:
        import functools

        import skfem_update.methods.regions as loc
        loc.localize_regions = functools.partial(loc.localize_regions, polish_rings=-1, polish_budget=(0, 0))
    if a.no_relax:
        import functools

        import skfem_update.methods.regions as loc
        loc.localize_regions = functools.partial(loc.localize_regions, relax=False)
    if a.reduced or a.no_reduced:
        import skfem_update.methods.refine as rf
        rf.REDUCED_TRIALS = bool(a.reduced and not a.no_reduced)
    if a.one:
        print("ROW " + json.dumps(one(a.one), default=float))
        return
    up0 = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print("uptime before:", up0, flush=True)
    rows = []
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    extra = (["--method", a.method] + (["--balls-only"] if a.balls_only else [])
             + (["--no-finish"] if a.no_finish else []) + (["--no-relax"] if a.no_relax else []))
    runs = [(spec, ab) for spec in a.cases.split(",") for ab in ((["--no-reduced"], ["A"]), (["--reduced"], ["B"]))] \
        if a.ab else [(spec, ((["--reduced"] if a.reduced else []), [])) for spec in a.cases.split(",")]
    for spec, (flag, tag) in runs:
        pr = subprocess.run([sys.executable, __file__, "--one", spec] + extra + flag, capture_output=True, text=True,
                            env=env, check=False)
        line = [x for x in pr.stdout.splitlines() if x.startswith("ROW ")]
        row = json.loads(line[-1][4:]) if line else {"case": spec, "error": pr.stderr}
        if tag:
            row["case"] = f"{tag[0]} {row['case']}"
        rows.append(row)
        print(fmt([row]).splitlines()[-2] if "error" not in row else row["error"][-300:], flush=True)
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"uptime_before": up0, "rows": rows}, indent=1, default=float))
    up1 = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print(fmt(rows))
    print("uptime after: ", up1)
    Path(a.json).write_text(json.dumps({"uptime_before": up0, "uptime_after": up1, "rows": rows}, indent=1,
                                       default=float))


if __name__ == "__main__":
    main()
