"""Several fields per element (issue #20 items 4-5): ``parameters=["E", "rho"]`` on continua, the default call.

Cases ``KIND:NDOF:WHAT[:SEED][+noise]``:

* KIND ``plate`` -- the plane-stress cantilever of ``examples/localize_plate.py`` (P1 triangles, 6 modes
  at 38 sensors); ``solid`` -- the tet block of ``examples/localize_bracket.py`` clamped at x = 0 (6
  modes at 42 sensors on the top face);
* WHAT ``two`` -- E -40 % in one patch (1.5 % of the elements) and rho +30 % in another, disjoint
  patch, ``parameters=["E", "rho"]``; ``eonly`` -- the E patch alone, ``["E", "rho"]`` (rho must stay
  about 0); ``eone`` -- the E patch alone with ``["E"]`` (the one-field reference of ``eonly``);
  ``global`` -- E x 0.9 in every element, ``["E", "rho"]`` (only E/rho is determined: the honest
  status is ``not_identifiable``);
* ``+noise``: 1 % shape and 0.1 % frequency noise with the standard deviations in the data.

Each case runs in a fresh subprocess. Scores per wrong field: ``share`` = sum |d| in the truth patch
grown by one ring / sum |d| of that field, ``mean`` = area-weighted mean change over the patch; for a
field that is right as it is: ``other`` = its area-weighted sum |d| / that of the wrong field(s);
``err x`` = max relative paired frequency error before / after; seconds (wall), Jacobians and
eigen-solutions of the update.

Run: ``python benchmarks/bench_fields.py [--cases plate:2000:two,...] [--max-seconds S]``
(``uptime`` is printed before and after; the seconds depend on the load, compare runs side by side).
"""
import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))

DEFAULT_CASES = ("plate:2000:two,plate:2000:two+noise,plate:2000:eonly,plate:2000:eone,plate:2000:global,"
                 "solid:2000:two,solid:2000:two+noise,solid:2000:eonly,solid:2000:eone,"
                 "plate:20400:two,plate:20400:two+noise,plate:20400:eonly,plate:20400:eone")


def _patches(mod, model, kind, rng, n):
    """Two disjoint patches of ``n`` elements (E's first; in a solid E's in the clamped half, where the
    low modes store their strain energy, rho's anywhere)."""
    def pick(span):
        return mod.disk_patch(model, n, rng, "interior") if kind == "plate" else mod.ball_patch(model, n, rng, span)
    pe = pick(0.5)
    for _ in range(50):
        pr = pick(1.0)
        if not np.intersect1d(mod.ring(model, pe, 1), pr).size:
            return pe, pr
    raise RuntimeError("no disjoint second patch")


def build(spec: str):
    """(model, data, {field: (patch, change)}, parameters) of a case spec (see the module doc)."""
    import skfem_update as su

    noisy = spec.endswith("+noise")
    parts = spec.replace("+noise", "").split(":")
    kind, ndofs, what = parts[0], int(parts[1]), parts[2]
    seed = int(parts[3]) if len(parts) > 3 else 0
    rng = np.random.default_rng(seed)
    if kind == "plate":
        import localize_plate as mod
        nx, ny = (120, 84) if ndofs == 20400 else mod.grid_for(ndofs)
        model, n_modes = mod.plate(nx, ny), 6
        sensors = mod.sensor_grid(model, 38)
    else:
        import localize_bracket as mod
        model = mod.block(*mod.grid_for(ndofs))
        sensors = mod.sensor_grid(model, 42)
        n_modes = 6
    n = max(6, round(0.015 * model.nelements))
    pe, pr = _patches(mod, model, kind, rng, n)
    every = np.arange(model.nelements)
    wrong = {"two": {"E": (pe, -0.4), "rho": (pr, 0.3)}, "eonly": {"E": (pe, -0.4)}, "eone": {"E": (pe, -0.4)},
             "global": {"E": (every, -0.1)}}[what]
    params = ["E"] if what == "eone" else ["E", "rho"]
    values = {}
    for nm, (patch, change) in wrong.items():
        v = model.parameters[nm].copy()
        v[patch] *= 1.0 + change
        values[nm] = v
    truth = model.with_parameters(**values)
    noise = {"noise": 0.01, "frequency_noise": 0.001} if noisy else {}
    data = su.ModalData.from_model(truth, modes=range(n_modes), dofs=sensors, seed=seed, **noise)
    return model, data, wrong, params, mod


def one(spec: str, max_seconds: float | None) -> dict:
    import skfem_update as su
    from skfem_update.model.geometry import element_measures

    model, data, wrong, params, mod = build(spec)
    t0 = time.perf_counter()
    res = su.update(model, data, parameters=params, mass="rho" in params, max_seconds=max_seconds)
    wall = time.perf_counter() - t0
    w = element_measures(model)
    row = {"case": spec, "ndofs": int(model.ndofs), "nelements": int(model.nelements), "parameters": params,
           "method": res.method, "status": res.status, "wall": wall, "jacobians": int(res.cost.get("jacobians", 0)),
           "eigensolutions": int(res.cost.get("eigensolutions", 0)), "fields": {}}
    ref = sum(float(np.sum(w * np.abs(res.changes[p]))) for p in wrong) or 1.0
    for p in params:
        d = res.changes[p]
        if p in wrong:
            patch, change = wrong[p]
            row["fields"][p] = {"share": float(mod.patch_share(model, d, patch)) if np.any(d) else 0.0,
                                "mean": float(np.sum(d[patch] * w[patch]) / np.sum(w[patch])), "truth": change}
        else:
            row["fields"][p] = {"other": float(np.sum(w * np.abs(d))) / ref}
    s = res.summary()
    row.update(err_before=s["max_frequency_error_before"], err_after=s["max_frequency_error_after"],
               reason=res.status_reason[:400])
    return row


def fmt(row) -> str:
    if "error" in row:
        return f"{row['case']:<26} FAILED: {row['error'][-300:]}"
    fields = "; ".join(f"{p}: share {v['share']:.2f} mean {100 * v['mean']:+.1f} % (truth {100 * v['truth']:+.0f} %)"
                       if "share" in v else f"{p}: other {v['other']:.3f}" for p, v in row["fields"].items())
    e0, e1 = row["err_before"], row["err_after"]
    return (f"{row['case']:<26}{row['ndofs']:>7} {row['method']:<15}{row['status']:<17}{fields}; err "
            f"{100 * e0:.3g} % -> {100 * e1:.3g} % ({e0 / e1 if e1 > 0 else float('inf'):.3g}x); {row['wall']:.1f} s, "
            f"{row['jacobians']} jac, {row['eigensolutions']} eig")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=DEFAULT_CASES)
    p.add_argument("--max-seconds", type=float, default=None, help="wall-clock budget of each update")
    p.add_argument("--json", default=str(ROOT / "reports" / "bench_fields.json"))
    p.add_argument("--one", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.one:
        print("ROW " + json.dumps(one(a.one, a.max_seconds), default=float))
        return
    up0 = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print("uptime before:", up0, flush=True)
    rows = []
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    for spec in a.cases.split(","):
        extra = ["--max-seconds", str(a.max_seconds)] if a.max_seconds else []
        pr = subprocess.run([sys.executable, __file__, "--one", spec] + extra, capture_output=True, text=True,
                            env=env, check=False)
        line = [x for x in pr.stdout.splitlines() if x.startswith("ROW ")]
        row = json.loads(line[-1][4:]) if line else {"case": spec, "error": pr.stderr}
        rows.append(row)
        print(fmt(row), flush=True)
        if "reason" in row:
            print("    " + row["reason"][:300], flush=True)
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"uptime_before": up0, "rows": rows}, indent=1, default=float))
    up1 = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print("uptime after: ", up1)
    Path(a.json).write_text(json.dumps({"uptime_before": up0, "uptime_after": up1, "rows": rows}, indent=1,
                                       default=float))


if __name__ == "__main__":
    main()
