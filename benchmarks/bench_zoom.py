"""The paper's zoom (Sec. IV.A, Eq. 28-31, Appendix B) on V.A: Table 1, Table 2 and the readings.

Sections (all printed by default; pick some with ``--only``):

``table1``
    Paper Table 1 beside ours: the parameters ``method="sbebe", zoom=True`` corrects at each of the
    first 30 iterations, for complete exact data (every free DOF measured) and for the paper's
    7-sensor case (``examples/paper_va.py``: 3 horizontal + 4 vertical DOF at distinct random
    nodes, seed ``SEED``), then the final EA changes, frequency errors and status. The paper's
    member numbers come from its Fig. 1, which we do not have: our numbering (DESIGN.md) need not
    match, so compare the sizes and the way the lists shrink, not the numbers.
``table2``
    Paper Table 2: parameters per iteration and time per iteration with and without zooming (and
    the greedy selection), measured side by side in this process (median of ``--repeat`` runs),
    on the V.A truss and on a larger one (``--bays``), with the machine load.
``readings``
    Where the paper is ambiguous, each alternative reading of Eq. 28-31 measured on V.A: complete
    data and 10 seeded random 7-sensor draws of the paper's rule (``skfem_update.updating.
    ZOOM_READING`` switched for the run).
``variants``
    Held-out structures the zoom was not tuned on: trusses of 6, 10 and 14 bays with 2 or 3
    damaged members drawn at random (E x 0.4-0.7 or x 1.3-1.7 in the analytical model), 6-10
    random sensors or complete data, the 20-element cantilever frame with 2 damaged elements, and
    V.A with 1 % shape noise; 10 seeds each (``--greedy`` adds method="greedy" as a reference).

Run: ``python benchmarks/bench_zoom.py [--only table1,table2,readings,variants] [--repeat 3]
[--bays 10 40] [--greedy] [--reading step=scaled,...]`` (``--reading``: every section with
ZOOM_READING changed, e.g. the held-out variants with the plain step control).
"""
import argparse
import contextlib
import importlib.util
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import skfem_update as su

try:                                   # the loop's module (after the package split: methods/sbebe.py)
    from skfem_update.methods import sbebe as U
except ImportError:
    from skfem_update import updating as U

ROOT = Path(__file__).resolve().parents[1]

#: Farhat & Hemez (1993) Table 1: parameters corrected in the first 30 iterations (their numbering)
PAPER_TABLE1 = [
    "A26 E26 A22 E22 A27 E27 A24 E24 A25 E25", "A46 E46 A43 E43 A49 E49 A44 E44 A45 E45",
    "A48 E48 A42 E42 A47 E47 A50 E50 A46 E46", "A46", "A29 E29 A28 E28 A30 E30 A24 A25 A26",
    "A23 E23 A24 A46 A26 A30 A42", "A14 E14 A16 E16 A46 A24 A42", "A18 E18 A13 E13 A25 A24",
    "A19 E19 A24 A13 A26 A23", "A21 E21 A20 E20 A13 A25 A23 A14 A28", "A24 A25 A13 A23",
    "A25 A42 A14 A23 A28", "A46 A24 A25", "A25 A13 A14 A23 A21 A28", "A24 A25", "A24 A25",
    "A25 A13 A14 A23", "A24 A25", "A44 A25 A42", "A24 A25", "A46 A25 A44", "A24 A25", "A24 A25",
    "A24 A25", "A24 A25", "A25 A24 A44 A23", "A41 E41 A25 A44 A23", "A25 A24 A44", "A46 A25 A41",
    "A24 A25"]

#: the readings measured by ``readings`` (overrides of ZOOM_READING); the first is the one used
READINGS = [
    ("chosen", {}),
    ("Eq. 31 threshold within each element", {"threshold": "element"}),
    ("Eq. 30 = sensitivity x |prev. increment| (1 where none)", {"factor": "sensitivity"}),
    ("corrected parameters not kept in the set", {"persist": False}),
    ("Eq. 28 DOF set from |R_i| (not from B^T R)", {"dofs": "residual"}),
    ("step scaled to max_step (not damped)", {"step": "scaled"}),
    ("all four as before (the earlier code)", {"dofs": "residual", "factor": "sensitivity", "persist": False,
                                               "step": "scaled"}),
]


def load_va():
    spec = importlib.util.spec_from_file_location("paper_va", ROOT / "examples" / "paper_va.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["paper_va"] = mod
    spec.loader.exec_module(mod)
    return mod


@contextlib.contextmanager
def reading(**kw):
    """Run with ZOOM_READING changed (restored afterwards)."""
    old = dict(U.ZOOM_READING)
    U.ZOOM_READING.update(kw)
    try:
        yield
    finally:
        U.ZOOM_READING.clear()
        U.ZOOM_READING.update(old)


def zoom(model, data, max_iter=100, **kw):
    return su.update(model, data, parameters=["A", "E"], mass=False, method="sbebe", zoom=True, max_iter=max_iter,
                     **kw)


def complete(truth, model):
    return su.ModalData.from_model(truth, modes=range(8), dofs=list(range(model.ndofs)))


def short(labels, n=14):
    return " ".join(labels[:n]) + (f" ... (+{len(labels) - n})" if len(labels) > n else "")


def outcome(res, truth_ea):
    """(localized, within 1 %, max error before, after, status) of a V.A-like result."""
    ea = res.effective_changes["EA"]
    k = len(truth_ea)
    top = set(np.argsort(-np.abs(ea))[:k].tolist())
    loc = top == set(truth_ea) and all(np.sign(ea[e]) == np.sign(v) for e, v in truth_ea.items())
    acc = loc and all(abs(ea[e] - v) <= 0.01 * abs(v) for e, v in truth_ea.items())
    s = res.summary()
    return loc, acc, s["max_frequency_error_before"], s["max_frequency_error_after"], res.status


# ------------------------------------------------------------------ Table 1
def table1(va):
    truth, model = va.models()
    for name, data in (("complete exact data (44 DOF)", complete(truth, model)),
                       (f"the paper's 7-sensor case (seed {va.SEED}: {va.sensors(va.SEED)})", va.data_for(truth))):
        res = zoom(model, data)
        print(f"\nTable 1, V.A, {name}")
        print(f"{'it':>3} {'ours: n':>7}  {'new this iteration / all corrected':<62} {'paper: n':>8}  paper")
        seen = set()
        for it in range(30):
            h = res.history[it + 1] if it + 1 < len(res.history) else None
            ours = "" if h is None else h["corrected"]
            new = [lab for lab in ours if lab not in seen]
            seen |= set(ours)
            txt = ("(stopped)" if it == res.iterations else "") if h is None else f"+{short(new, 8)} / {len(ours)}"
            n = "" if h is None else str(len(ours))
            print(f"{it + 1:>3} {n:>7}  {txt:<62} {len(PAPER_TABLE1[it].split()):>8}  {PAPER_TABLE1[it]}")
        ea = res.effective_changes["EA"]
        top = np.argsort(-np.abs(ea))[:4]
        loc, acc, e0, e1, _ = outcome(res, va.TRUE_EA)
        print(f"final: {res.status} after {res.iterations} iterations ({res.message}); largest EA changes "
              + ", ".join(f"{k + 1}: {100 * ea[k]:+.3f} %" for k in top)
              + f" (truth 24: -33.333 %, 46: +100 %); max flexible frequency error {100 * e0:.3f} % -> "
              f"{100 * e1:.2e} % ({e0 / max(e1, 1e-300):.3g}x); localized {loc}, within 1 % {acc}")


# ------------------------------------------------------------------ Table 2
def truss(bays):
    nodes = [(10.0 * i, 0.0) for i in range(bays + 1)] + [(10.0 * i, 10.0) for i in range(bays + 1)]
    t = bays + 1
    mem = []
    for k in range(1, bays + 1):
        mem += [(k - 1, k), (t + k - 1, t + k), (k - 1, t + k - 1), (k - 1, t + k), (t + k - 1, k)]
    mem.append((bays, 2 * bays + 1))
    return su.truss2d(np.array(nodes), np.array(mem), E=4.0e7, A=1.0, rho=2.588e-4)


def table2_case(bays, va):
    if bays == 10:
        truth, model = va.models()
        return model, va.data_for(truth), {23: -1 / 3, 45: 1.0}
    truth = truss(bays)
    ne = truth.nelements
    E = truth.parameters["E"].copy()
    a, b = int(0.47 * ne), ne - 6
    E[a], E[b] = 6.0e7, 2.0e7
    nodes = np.random.default_rng(0).choice(truth.nnodes, 7, replace=False)
    dofs = [(int(n), "ux") for n in nodes[:3]] + [(int(n), "uy") for n in nodes[3:]]
    return truth.with_parameters(E=E), su.ModalData.from_model(truth, modes=range(8), dofs=dofs), {a: -1 / 3, b: 1.0}


def table2(va, bays_list, repeat):
    print(f"\nTable 2 (per iteration, median of {repeat} runs in this process; load {os.getloadavg()[0]:.2f})")
    print(f"{'bays':>5} {'run':<15} {'max par/it':>10} {'mean par/it':>11} {'iters':>6} {'expansion [ms]':>15} "
          f"{'selection [ms]':>15} {'correction [ms]':>16} {'total/it [ms]':>14} {'localized':>9}")
    runs = {"sbebe no zoom": {"method": "sbebe", "zoom": False, "max_iter": 100},
            "sbebe + zoom": {"method": "sbebe", "zoom": True, "max_iter": 100},
            "greedy": {"method": "greedy"}}
    for bays in bays_list:
        model, data, truth_ea = table2_case(bays, va)
        out = {}
        for name, kw in runs.items():
            rows = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                res = su.update(model, data, parameters=["A", "E"], **kw)
                wall = time.perf_counter() - t0
                s = res.summary()["seconds_per_phase"]
                it = max(res.iterations, 1)
                per = [len(h["corrected"]) for h in res.history[1:]] or [0]
                rows.append((max(per), np.mean(per), res.iterations, s["expansion"] / it, s["selection"] / it,
                             s["correction"] / it, wall / it, outcome(res, truth_ea)[0]))
            m = np.median(np.array(rows, dtype=float), axis=0)
            out[name] = m
            print(f"{bays:>5} {name:<15} {int(m[0]):>10} {m[1]:>11.1f} {int(m[2]):>6} {1e3 * m[3]:>15.2f} "
                  f"{1e3 * m[4]:>15.2f} {1e3 * m[5]:>16.2f} {1e3 * m[6]:>14.2f} {bool(m[7])!s:>9}")
        r = out["sbebe no zoom"][5] / max(out["sbebe + zoom"][5], 1e-12)
        print(f"{bays:>5} correction per iteration, no zoom / zoom = {r:.2f}; total per iteration, no zoom / zoom = "
              f"{out['sbebe no zoom'][6] / max(out['sbebe + zoom'][6], 1e-12):.2f}")
    print("paper (Sun 4/260): max parameters per iteration 10 with zooming, 102 without; correction per iteration "
          "0.13 s vs 33.72 s; total 1.50 s vs 36.11 s")


# ------------------------------------------------------------------ readings
def draws_study(va, model, truth, seeds=range(10)):
    rows = []
    for seed in seeds:
        res = zoom(model, va.data_for(truth, seed))
        loc, acc, e0, e1, status = outcome(res, va.TRUE_EA)
        per = [len(h["corrected"]) for h in res.history[1:]] or [0]
        rows.append((loc, acc, e0 / max(e1, 1e-300), status == "converged", res.iterations, np.mean(per)))
    return np.array(rows, dtype=float)


def readings(va):
    truth, model = va.models()
    print(f"\nReadings of Eq. 28-31 on V.A (chosen: {U.ZOOM_READING}); load {os.getloadavg()[0]:.2f}")
    print(f"{'reading':<58} {'complete: EA24 / EA46 [%]':>26} {'drop':>8} {'it':>4} | {'10 draws: loc':>13} "
          f"{'<1%':>4} {'conv':>4} {'med drop':>9} {'med it':>6} {'par/it':>6} {'s':>5}")
    for name, over in READINGS:
        t0 = time.perf_counter()
        with reading(**over):
            res = zoom(model, complete(truth, model))
            _, _, e0, e1, _ = outcome(res, va.TRUE_EA)
            ea = res.effective_changes["EA"]
            r = draws_study(va, model, truth)
        print(f"{name:<58} {100 * ea[23]:>12.2f} / {100 * ea[45]:>+8.2f} {e0 / max(e1, 1e-300):>8.2g} "
              f"{res.iterations:>4} | {int(r[:, 0].sum()):>10}/10 {int(r[:, 1].sum()):>4} {int(r[:, 3].sum()):>4} "
              f"{np.median(r[:, 2]):>9.2g} {np.median(r[:, 4]):>6.0f} {r[:, 5].mean():>6.1f} "
              f"{time.perf_counter() - t0:>5.0f}")


# ------------------------------------------------------------------ held-out variants
def truss_variant(bays, seed, n_dam=2, nx=3, ny=4, full=False):
    rng = np.random.default_rng(1000 + seed)
    truth = truss(bays)
    dam = rng.choice(truth.nelements, n_dam, replace=False)
    fac = np.where(rng.random(n_dam) < 0.5, rng.uniform(1.3, 1.7, n_dam), rng.uniform(0.4, 0.7, n_dam))
    E = truth.parameters["E"].copy()
    E[dam] *= fac
    model = truth.with_parameters(E=E)
    nodes = rng.choice(truth.nnodes, nx + ny, replace=False)
    dofs = list(range(model.ndofs)) if full else \
        [(int(n), "ux") for n in nodes[:nx]] + [(int(n), "uy") for n in nodes[nx:]]
    truth_ch = {int(d): 1.0 / f - 1.0 for d, f in zip(dam, fac)}
    return model, su.ModalData.from_model(truth, modes=range(8), dofs=dofs), truth_ch, ["A", "E"], "EA"


def frame_variant(seed, full=False):
    rng = np.random.default_rng(2000 + seed)
    truth = su.paper_cantilever2d()
    dam = rng.choice(20, 2, replace=False)
    fac = np.where(rng.random(2) < 0.5, rng.uniform(1.3, 1.7, 2), rng.uniform(0.4, 0.7, 2))
    E = truth.parameters["E"].copy()
    E[dam] *= fac
    model = truth.with_parameters(E=E)
    nodes = rng.choice(np.arange(1, 21), 8, replace=False)
    dofs = list(range(model.ndofs)) if full else [(int(n), "uy") for n in nodes]
    truth_ch = {int(d): 1.0 / f - 1.0 for d, f in zip(dam, fac)}
    return model, su.ModalData.from_model(truth, modes=range(5), dofs=dofs), truth_ch, ["E", "A"], "EI"


def va_noisy(va, seed):
    truth, model = va.models()
    return model, va.data_for(truth, seed, noise=0.01, frequency_noise=0.001), dict(va.TRUE_EA), ["A", "E"], "EA"


def variants(va, greedy, only=""):
    cases = {
        "truss 10 bays, 2 damaged, 7 sensors": lambda s: truss_variant(10, s),
        "truss 10 bays, 2 damaged, complete": lambda s: truss_variant(10, s, full=True),
        "truss 10 bays, 3 damaged, 7 sensors": lambda s: truss_variant(10, s, n_dam=3),
        "truss 14 bays, 2 damaged, 7 sensors": lambda s: truss_variant(14, s),
        "truss 14 bays, 2 damaged, 10 sensors": lambda s: truss_variant(14, s, nx=4, ny=6),
        "truss 6 bays, 2 damaged, 6 sensors": lambda s: truss_variant(6, s, nx=3, ny=3),
        "frame 20 el., 2 damaged E, 8 sensors": lambda s: frame_variant(s),
        "frame 20 el., 2 damaged E, complete": lambda s: frame_variant(s, full=True),
        "V.A, 1 % shape + 0.1 % freq. noise": lambda s: va_noisy(va, s),
    }
    print(f"\nHeld-out variants, 10 seeds each (load {os.getloadavg()[0]:.2f}); localized = the damaged elements are "
          "the largest |changes| with the right signs")
    print(f"{'case':<38} {'method':<13} {'loc':>5} {'<1%':>4} {'conv':>4} {'med drop':>9} {'med it':>6} "
          f"{'par/it':>6} {'statuses':<40} {'s':>5}")
    for name, mk in cases.items():
        if only and not any(w in name for w in only.split(",")):
            continue
        for method in ("sbebe + zoom",) + (("greedy",) if greedy else ()):
            t0 = time.perf_counter()
            rows, statuses = [], {}
            for seed in range(10):
                model, data, truth_ch, params, eff = mk(seed)
                kw = {"method": "greedy"} if method == "greedy" else {"method": "sbebe", "zoom": True, "max_iter": 100}
                res = su.update(model, data, parameters=params, mass=False, **kw)
                ch = res.effective_changes[eff]
                top = set(np.argsort(-np.abs(ch))[:len(truth_ch)].tolist())
                loc = top == set(truth_ch) and all(np.sign(ch[e]) == np.sign(v) for e, v in truth_ch.items())
                acc = loc and all(abs(ch[e] - v) <= 0.01 * abs(v) for e, v in truth_ch.items())
                s = res.summary()
                per = [len(h["corrected"]) for h in res.history[1:]] or [0]
                rows.append((loc, acc, res.status == "converged", s["max_frequency_error_before"]
                             / max(s["max_frequency_error_after"], 1e-300), res.iterations, np.mean(per)))
                statuses[res.status] = statuses.get(res.status, 0) + 1
            r = np.array(rows, dtype=float)
            st = ", ".join(f"{k} {v}" for k, v in sorted(statuses.items()))
            print(f"{name:<38} {method:<13} {int(r[:, 0].sum()):>3}/10 {int(r[:, 1].sum()):>4} {int(r[:, 2].sum()):>4} "
                  f"{np.median(r[:, 3]):>9.2g} {np.median(r[:, 4]):>6.0f} {r[:, 5].mean():>6.1f} {st:<40} "
                  f"{time.perf_counter() - t0:>5.0f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="table1,table2,readings,variants")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--bays", type=int, nargs="+", default=[10, 40])
    ap.add_argument("--greedy", action="store_true", help="variants: also run method='greedy' (reference)")
    ap.add_argument("--cases", default="", help="variants: only cases whose name contains one of these (comma list)")
    ap.add_argument("--reading", default="", help="run with ZOOM_READING changed, e.g. step=scaled,persist=False")
    a = ap.parse_args(argv)
    over = {}
    for item in filter(None, a.reading.split(",")):
        key, val = item.split("=")
        if key not in U.ZOOM_READING:
            raise SystemExit(f"--reading: unknown key {key!r} (one of {sorted(U.ZOOM_READING)})")
        over[key] = {"True": True, "False": False}.get(val, val)
    U.ZOOM_READING.update(over)
    warnings.simplefilter("ignore")
    va = load_va()
    parts = a.only.split(",")
    print(f"bench_zoom: {', '.join(parts)}; reading {U.ZOOM_READING}; load {os.getloadavg()[0]:.2f}, "
          f"{os.cpu_count()} cores")
    if "table1" in parts:
        table1(va)
    if "table2" in parts:
        table2(va, a.bays, a.repeat)
    if "readings" in parts:
        readings(va)
    if "variants" in parts:
        variants(va, a.greedy, a.cases)


if __name__ == "__main__":
    main()
