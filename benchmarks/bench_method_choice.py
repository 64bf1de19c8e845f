"""The measurement behind ``choose_method``'s continuum threshold (``REGIONS_MIN_PARAMETERS``).

On small plane-stress plates (``examples/localize_plate.py``: P1 triangles, clamped at x = 0,
E -40 % in a patch of 1.5 % of the elements, at least 2; 6 exact modes at 38 sensors, fewer on the
smallest plates) and on the tet beam of issue #20, the same input is updated with
``method="greedy"`` (sparse SB-EBE selection, candidate by candidate) and ``method="regions"``;
printed: seconds, share of sum |dE| inside the truth patch + 1 ring, mean change over the patch
(truth -40 %), max frequency error before / after, status.

Run: ``python benchmarks/bench_method_choice.py [--cases 30,56,126,280,560,beam576] [--skip-greedy-above N]``
(``uptime`` is printed: seconds depend on the load, the ratios between the methods do not much).
"""
import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples"))


def case_for(spec: str):
    """A plate of about ``spec`` elements, or ``beam576`` / ``beam1080``."""
    if spec.startswith("beam"):
        import localize_bracket as lb
        return lb.tet_beam(int(spec[4:]))
    import localize_plate as lp
    n_el = int(spec)
    ndofs, n_patch = {30: (40, 2), 56: (70, 3), 126: (150, 4), 280: (300, 6), 560: (600, 9)}.get(
        n_el, (int(1.07 * n_el), max(2, round(0.015 * n_el))))
    return lp.build_case(ndofs, patch_elements=n_patch, seed=0)


def run(case, method: str) -> dict:
    import skfem_update as su
    from skfem_update.methods.regions import share_inside
    from skfem_update.model.geometry import element_measures

    t0 = time.perf_counter()
    res = su.update(case.model, case.data, parameters=["E"], method=method)
    t = time.perf_counter() - t0
    ch, s = res.changes["E"], res.summary()
    meas = element_measures(case.model)
    return {"seconds": t, "status": res.status, "share": share_inside(case.model, ch, case.patch, 1),
                "patch_mean": float(np.sum(ch[case.patch] * meas[case.patch]) / meas[case.patch].sum()),
                "err": s["max_frequency_error_before"] / max(s["max_frequency_error_after"], 1e-300)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default="30,56,126,280,560,beam576")
    p.add_argument("--skip-greedy-above", type=int, default=10 ** 9, help="elements above which greedy is not run")
    a = p.parse_args(argv)
    print("uptime before:", subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip(),
          flush=True)
    print(f"{'case':<10}{'elements':>9}{'patch':>6}  {'method':<8}{'seconds':>9}{'share':>7}{'p.mean':>8}{'err x':>12}"
          "  status")
    for spec in a.cases.split(","):
        case = case_for(spec)
        for method in ("greedy", "regions"):
            if method == "greedy" and case.model.nelements > a.skip_greedy_above:
                continue
            w = run(case, method)
            print(f"{spec:<10}{case.model.nelements:>9}{case.patch.size:>6}  {method:<8}{w['seconds']:9.1f}"
                  f"{w['share']:7.2f}{100 * w['patch_mean']:+7.1f}%{w['err']:12.3g}  {w['status']}", flush=True)
    print("uptime after: ", subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip())


if __name__ == "__main__":
    main()
