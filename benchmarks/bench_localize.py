"""Scale benchmark of the default ``su.update`` call (method "auto" -> "regions") on compact damage.

Cases (examples/localize_plate.py and examples/localize_bracket.py): the plane-stress plate at 2e4
and 1e5 DOF (and 5e5 with ``--large``), the 3D solid block at 2e4 and >= 5e4 DOF. Every case runs in
a fresh subprocess (so ``ru_maxrss`` is that case's peak) which

1. builds the case (analytical model, truth, data: 6 modes, ~40 sensors, E -40 % in a compact patch of
   1.5 % of the elements: the plate's patch is scaled with the mesh, 300 elements at 20,400 DOF);
2. times the **reference**: one iteration's r factorizations, r = number of measured modes:
   ``splu((K - lam_i M).tocsc(), permc_spec="COLAMD")`` at the analytical model's r lowest
   eigenvalues lam_i, and the same r matrices with MKL PARDISO (the library's
   ``expansion.Factorization(A, "pardiso")``: symmetric indefinite, matching + scaling) if pypardiso
   imports;
3. runs the default call ``su.update(case.model, case.data, parameters=["E"])`` (wall and CPU time,
   phases from ``res.cost``);
4. times the reference again (the machine is shared: the ratio uses the mean of the two references,
   both are printed).

Ratios are taken in the same process, minutes apart; absolute seconds depend on the load (``uptime``
is printed before and after).

Run: ``python benchmarks/bench_localize.py [--cases plate:20400,solid:20280] [--large] [--json PATH]``.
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

DEFAULT_CASES = "plate:20400,plate:100000,solid:20280,solid:55000"


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


_REF_CPU = {"splu": [], "pardiso": []}       # CPU seconds of each reference (process_time, all threads)


def _reference(model, lam, route):
    """Seconds to factor K - lam_i M for every lam_i (one at a time, freed after); the CPU seconds
    are appended to ``_REF_CPU[route]``."""
    import scipy.sparse.linalg as spla
    from skfem_update.linalg.factor import Factorization

    K, M = model.K(), model.M()
    t = c = 0.0
    for li in lam:
        A = (K - li * M).tocsc()
        t0, c0 = time.perf_counter(), time.process_time()
        if route == "splu":
            lu = spla.splu(A, permc_spec="COLAMD")
            t += time.perf_counter() - t0
            c += time.process_time() - c0
            del lu
        else:
            f = Factorization(A, "pardiso")
            t += time.perf_counter() - t0
            c += time.process_time() - c0
            f.free()
    _REF_CPU[route].append(c)
    return t


class _Progress:
    """Timestamped lines (wall since start, peak RSS) appended to a file as the case runs, so a case
    that is stopped before it ends still says how far it got and what each phase cost; also the
    time spent inside ``ParametricModel.modes`` (eigen-solutions) and in the Jacobians."""

    def __init__(self, path):
        self.path, self.t0 = path, time.perf_counter()
        self.eig_seconds, self.eig_calls = 0.0, 0

    def __call__(self, msg):
        if self.path:
            with open(self.path, "a") as fh:
                fh.write(f"{time.perf_counter() - self.t0:9.1f} s  {_maxrss_mb():8.0f} MB  {msg}\n")

    def wrap(self):
        """Time every eigen-solution and Jacobian of the update (monkeypatch, this process only)."""
        from skfem_update import model as model_mod
        from skfem_update import sensitivity

        orig_modes = model_mod.ParametricModel.modes
        orig_pd = sensitivity.ModalLinearization.parameter_derivatives
        prog = self

        def modes(self_, k, *a, **kw):
            t = time.perf_counter()
            out = orig_modes(self_, k, *a, **kw)
            dt = time.perf_counter() - t
            if dt > 1e-2:                      # a cache hit takes microseconds
                prog.eig_seconds += dt
                prog.eig_calls += 1
                prog(f"eigen-solution {prog.eig_calls} ({k} modes): {dt:.1f} s")
            return out

        def pd(self_, *a, **kw):
            t = time.perf_counter()
            out = orig_pd(self_, *a, **kw)
            prog(f"jacobian ({self_.modes.size} modes, {self_.n_factorizations} factorizations): "
                 f"{time.perf_counter() - t:.1f} s")
            return out

        model_mod.ParametricModel.modes = modes
        sensitivity.ModalLinearization.parameter_derivatives = pd


def one(spec: str, skip_splu: bool = False, progress: str | None = None) -> dict:
    """Run one case (in this process) and return its row."""
    import skfem_update as su

    prog = _Progress(progress)
    prog(f"start {spec}")
    kind, n = spec.split(":")
    mod = __import__("localize_plate" if kind == "plate" else "localize_bracket")
    t0 = time.perf_counter()
    # the same physical patch at every size: 1.5 % of the elements (the plate's 300 of 20,160)
    case = mod.build_case(int(n), patch_elements=max(6, round(300 * int(n) / 20400))) if kind == "plate" \
        else mod.build_case(int(n))
    t_build = time.perf_counter() - t0
    prog(f"built ({t_build:.1f} s)")
    model, data = case.model, case.data
    r = len(data.frequencies_hz)
    f_model, _ = model.modes(r)
    lam = (2 * np.pi * np.asarray(f_model)) ** 2
    try:
        import pypardiso  # noqa: F401
        have_pardiso = True
    except ImportError:
        have_pardiso = False
    rss_build = _maxrss_mb()
    ref = {"splu": [] if skip_splu else [_reference(model, lam, "splu")]}
    if have_pardiso:
        ref["pardiso"] = [_reference(model, lam, "pardiso")]
    rss_ref = _maxrss_mb()
    prog(f"reference done: splu {ref['splu']}, pardiso {ref.get('pardiso')}")
    prog.wrap()
    c0, t0 = time.process_time(), time.perf_counter()
    res = su.update(model, data, parameters=["E"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    prog(f"update done: {wall:.1f} s wall, {cpu:.1f} s cpu, {prog.eig_calls} eigen-solutions {prog.eig_seconds:.1f} s")
    rss_update = _maxrss_mb()
    if not skip_splu:
        ref["splu"].append(_reference(model, lam, "splu"))
    if have_pardiso:
        ref["pardiso"].append(_reference(model, lam, "pardiso"))
    s = res.summary()
    cost = dict(res.cost)
    share = mod.patch_share(model, res.changes["E"], case.patch)
    cen = model.points[model.cells].mean(axis=1)
    truth_c = cen[case.patch].mean(axis=0)
    dim = model.points.shape[1]
    lo, hi = model.points.min(axis=0), model.points.max(axis=0)
    unit = np.pi if dim == 2 else 4 * np.pi / 3
    r_patch = (case.patch.size / model.nelements * np.prod(hi - lo) / unit) ** (1 / dim)
    reg = res.regions[0] if res.regions else None
    e0, e1 = s["max_frequency_error_before"], s["max_frequency_error_after"]
    phases = {k: float(cost.get(k, 0.0)) for k in ("jacobian_seconds", "dictionary_seconds", "screen_seconds")}
    phases["eigen_seconds"] = prog.eig_seconds            # inside ParametricModel.modes (not cache hits)
    phases["other_seconds"] = wall - sum(phases.values())
    row = dict(
        case=spec, kind=kind, ndofs=int(model.ndofs), nelements=int(model.nelements), patch=int(case.patch.size),
        n_modes=r, n_sensors=len(data.dofs), method=res.method, status=getattr(res, "status", None),
        share=share, err_before=e0, err_after=e1, err_factor=(e0 / e1 if e1 > 0 else float("inf")),
        n_regions=len(res.regions),
        region_centroid_distance=(float(np.linalg.norm(np.asarray(reg["centroid"]) - truth_c)) if reg else None),
        patch_radius=float(r_patch), region_mean_change=(float(reg["mean_change"]) if reg else None),
        wall=wall, cpu=cpu, build=t_build, phases=phases,
        eigensolutions=int(cost.get("eigensolutions", 0)), eigen_calls=prog.eig_calls, jacobians=int(cost.get("jacobians", 0)),
        factorizations=int(cost.get("factorizations", 0)),
        ref_splu=ref["splu"], ref_pardiso=ref.get("pardiso"),
        ref_splu_cpu=list(_REF_CPU["splu"]), ref_pardiso_cpu=list(_REF_CPU["pardiso"]),
        cpu_ratio_splu=(cpu / float(np.mean(_REF_CPU["splu"])) if _REF_CPU["splu"] else None),
        ratio_splu=(wall / float(np.mean(ref["splu"])) if ref["splu"] else None),
        ratio_pardiso=(wall / float(np.mean(ref["pardiso"])) if have_pardiso else None),
        rss_build_mb=rss_build, rss_ref_mb=rss_ref, rss_peak_mb=rss_update,
        message=s.get("message"),
    )
    return row


def fmt_table(rows) -> str:
    h = (f"{'case':<14}{'DOF':>8}{'elems':>8} {'method':<8}{'share':>6} {'err before':>10} {'after':>9} "
         f"{'factor':>7}{'wall s':>8}{'cpu s':>7}{'jac':>6}{'dict':>6}{'scrn':>6}{'eig':>6}{'other':>7}{'#eig':>5}{'#jac':>5}"
         f"{'#fac':>5}{'6 splu':>8}{'x splu':>7}{'cpu x':>6}{'6 pard':>8}{'x pard':>7}{'peak MB':>8}{'ctr d/r':>8}")
    out = [h, "-" * len(h)]
    for w in rows:
        if "error" in w:
            out.append(f"{w['case']:<14} FAILED: {w['error'][-200:]}")
            continue
        ph = w["phases"]
        rs = f"{np.mean(w['ref_splu']):8.2f}" if w["ref_splu"] else f"{'-':>8}"
        xs = f"{w['ratio_splu']:7.1f}" if w["ratio_splu"] else f"{'-':>7}"
        xs += f"{w['cpu_ratio_splu']:6.1f}" if w.get("cpu_ratio_splu") else f"{'-':>6}"
        rp = f"{np.mean(w['ref_pardiso']):8.2f}" if w["ref_pardiso"] else f"{'-':>8}"
        xp = f"{w['ratio_pardiso']:7.1f}" if w["ratio_pardiso"] else f"{'-':>7}"
        d = (f"{w['region_centroid_distance'] / w['patch_radius']:8.2f}" if w["region_centroid_distance"] is not None
             else f"{'-':>8}")
        out.append(f"{w['case']:<14}{w['ndofs']:>8}{w['nelements']:>8} {w['method']:<8}{w['share']:6.2f} "
                   f"{100 * w['err_before']:9.3f}% {100 * w['err_after']:8.4f}% {w['err_factor']:7.1f}"
                   f"{w['wall']:8.1f}{w['cpu']:7.1f}{ph['jacobian_seconds']:6.1f}{ph['dictionary_seconds']:6.1f}"
                   f"{ph['screen_seconds']:6.1f}{ph.get('eigen_seconds', float('nan')):6.1f}{ph['other_seconds']:7.1f}"
                   f"{w.get('eigen_calls', w['eigensolutions']):5d}{w['jacobians']:5d}"
                   f"{w['factorizations']:5d}{rs}{xs}{rp}{xp}{w['rss_peak_mb']:8.0f}{d}")
    out.append("share = sum |dE| inside the truth patch + 1 ring / sum |dE|; err = max relative paired frequency "
               "error; 6 splu / 6 pard = mean of the reference timed before and after the update (r = 6 "
               "factorizations of K - lam_i M); x = update wall / reference; cpu x = update CPU / reference CPU "
               "(process_time, all threads: less sensitive to the load); ctr d/r = distance of the largest "
               "region's centroid to the truth patch centroid over the patch radius; eig = time inside "
               "model.modes (eigen-solutions of the update, pairing included; #eig counts them); other = wall - "
               "jacobian - dictionary - screening - eig (assembly, refits, bookkeeping).")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=DEFAULT_CASES)
    p.add_argument("--large", action="store_true", help="add the 5e5-DOF plate")
    p.add_argument("--json", default=str(ROOT / "reports" / "bench_localize.json"))
    p.add_argument("--skip-splu", action="store_true", help="PARDISO reference only (3D splu at 5e4 DOF is slow)")
    p.add_argument("--progress", help="append timestamped progress lines of each case to this file")
    p.add_argument("--one", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        print("ROW " + json.dumps(one(a.one, a.skip_splu, a.progress)))
        return
    cases = a.cases.split(",") + (["plate:500000"] if a.large else [])
    up0 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print("uptime before:", up0, flush=True)
    rows = []
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    for spec in cases:
        t0 = time.perf_counter()
        extra = (["--skip-splu"] if a.skip_splu else []) + (["--progress", a.progress] if a.progress else [])
        pr = subprocess.run([sys.executable, __file__, "--one", spec] + extra,
                            capture_output=True, text=True, env=env)
        line = [x for x in pr.stdout.splitlines() if x.startswith("ROW ")]
        row = json.loads(line[-1][4:]) if line else dict(case=spec, error=pr.stderr)
        row["subprocess_seconds"] = time.perf_counter() - t0
        rows.append(row)
        print(f"  {spec}: done in {row['subprocess_seconds']:.0f} s", flush=True)
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(dict(uptime_before=up0, rows=rows), indent=1, default=float))
    up1 = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(fmt_table(rows))
    print("uptime after: ", up1)
    Path(a.json).write_text(json.dumps(dict(uptime_before=up0, uptime_after=up1, rows=rows), indent=1, default=float))


if __name__ == "__main__":
    main()
