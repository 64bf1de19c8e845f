"""Seconds of ``su.report`` for plane-stress plate results of 2e4 and 1e5 DOF, per figure.

The case is ``examples/localize_plate.py``'s: a P1 plate clamped at x = 0 with E -40 % in a disk of
elements, 6 modes at 38 sensors, updated by the default ``su.update`` call (``method="regions"``);
the report gets the truth model too (its patch outlined). Printed per size: the build and update
seconds (for scale, same process), the report's total and the seconds of every figure as recorded
in ``summary.json`` (``report_seconds``), the report / update ratio, the located regions and the
words of the map caption and page headline (they name the region, not the largest element).

With ``--compare``, the same process also draws the per-element bar charts the report drew for
every model before (``plots.plot_parameter_changes``; ``plots.plot_strain_energy`` for the first
flexible mode only, it takes minutes per mode) next to their summaries, on the same result: the
ratios are side by side.

Run: ``python benchmarks/bench_report.py [ndofs ...] [--noise 0.01] [--keep DIR] [--compare]``
(default sizes 20400 and 100000; about 5 minutes on 2 cores at load 1, plus ~3 with --compare).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import localize_plate as lp
import numpy as np

import skfem_update as su


def compare(res, out: Path) -> str:
    """Seconds of the per-element bar charts against the summaries, on one result, side by side."""
    from skfem_update.reporting import plots
    dE = res.changes["E"]
    S = res.strain_energy_share()
    flex = [i for i in range(S.shape[1]) if S[:, i].sum() > 0]
    regions = [g["elements"] for g in res.regions]
    t = [time.perf_counter()]
    plots.plot_parameter_changes({"E": dE}, out / "bars_changes.png")
    t.append(time.perf_counter())
    plots.plot_change_summary({"E": dE}, out / "summary_changes.png", regions=regions)
    t.append(time.perf_counter())
    plots.plot_strain_energy(S[:, flex[:1]], out / "bars_strain_energy_1mode.png")
    t.append(time.perf_counter())
    plots.plot_strain_energy_summary(S[:, flex], out / "summary_strain_energy.png", {"R1": regions[0]} if regions
                                     else {})
    t.append(time.perf_counter())
    d = np.diff(t)
    return (f"bars per element: changes {d[0]:.1f} s, strain energy of ONE mode {d[2]:.1f} s; summaries: changes "
            f"{d[1]:.1f} s ({d[0] / d[1]:.0f}x less), strain energy of all {len(flex)} modes {d[3]:.1f} s "
            f"({len(flex) * d[2] / d[3]:.0f}x less than {len(flex)} modes of bars, extrapolated)")


def one(ndofs: int, noise: float, out: Path, with_compare=False) -> dict:
    t0 = time.perf_counter()
    case = lp.build_case(ndofs, noise=noise)
    t1 = time.perf_counter()
    res = lp.run(case)
    t2 = time.perf_counter()
    su.report(res, out, truth=case.truth, title=f"Plate {case.model.ndofs} DOF")
    t3 = time.perf_counter()
    s = json.loads((out / "summary.json").read_text())
    page = (out / "index.html").read_text()
    row = page.split("change in the located regions</th><td>")[1].split("</td>")[0] if \
        "change in the located regions" in page else "(no regions row)"
    cmp = compare(res, out) if with_compare else None
    return {"compare": cmp, "ndofs": case.model.ndofs, "nelements": case.model.nelements, "build": t1 - t0,
            "update": t2 - t1,
            "report": t3 - t2, "figures": s["report_seconds"], "status": res.status, "regions": len(res.regions),
            "page_row": row, "rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ndofs", nargs="*", type=int, default=[20400, 100000])
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--keep", type=Path, default=None, help="write the reports there (default: a temp folder)")
    ap.add_argument("--compare", action="store_true", help="also time the per-element bar charts (minutes)")
    args = ap.parse_args()
    print("load:", subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip(), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        for n in args.ndofs:
            r = one(n, args.noise, base / f"plate_{n}", args.compare)
            figs = ", ".join(f"{k} {v:.2f}" for k, v in r["figures"].items() if k != "total")
            print(f"{r['ndofs']} DOF ({r['nelements']} elements, noise {args.noise:g}): build {r['build']:.1f} s, "
                  f"update {r['update']:.1f} s ({r['status']}, {r['regions']} regions), report {r['report']:.1f} s "
                  f"= {r['report'] / r['update']:.2f} x the update; peak RSS {r['rss_gb']:.2f} GB", flush=True)
            print(f"    per figure [s]: {figs}", flush=True)
            print(f"    page: {r['page_row']}", flush=True)
            if r["compare"]:
                print(f"    side by side: {r['compare']}", flush=True)


if __name__ == "__main__":
    main()
