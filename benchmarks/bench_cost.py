"""Cost of every method against its floor, in factorizations / eigen-solutions per iteration.

The floor of one sensitivity-based iteration on ``r`` measured modes is: one eigen-solution of the
model (the modal objectives: frequencies and paired shapes at the current parameters) plus ``r``
sparse factorizations (SB-EBE: one expansion per mode, Eq. 15; the modal objectives: one
Nelson-adjoint factorization per paired mode for the exact Jacobian of *all* parameters). Finite
differences would pay one eigen-solution per parameter instead.

For each case the default call ``su.update(model, data, parameters)`` (plus the paper's
``method="sbebe"`` with zoom on V.B) is run once; the table gives the method ``auto`` chose, its
iterations, the counters of its objective (``res.cost``), those per iteration, and the wall time
against the floor's wall time measured in the same process: ``t_floor`` = one ``model.modes(k)``
+ ``r`` ``splu`` factorizations of ``K - lambda_i M`` on the analytical model. ``x floor`` =
wall / (iterations x t_floor) -- what an iteration costs in units of the cheapest possible one
(setup, the pairings before / after, line-search trials and the dense algebra are all inside).

Run: ``PYTHONPATH=. python benchmarks/bench_cost.py [--parts va,vb,vc,plate,bridge]``.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

import skfem_update as su

ROOT = Path(__file__).resolve().parent.parent


def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def floor_seconds(model, data, repeat: int = 3) -> float:
    """Best of ``repeat``: one eigen-solution (the pairing's k modes) + r splu factorizations."""
    k = min(model.ndofs - 1, data.n_modes + 4)
    K, M = model.K().tocsc(), model.M().tocsc()
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        model.with_parameters().modes(k)          # a fresh model: no cached eigen-solution
        for lam in data.eigenvalues:
            spla.splu((K - lam * M).tocsc())
        best = min(best, time.perf_counter() - t0)
    return best


def cases(parts):
    if "va" in parts:
        va = _example("paper_va")
        truth, model = va.models()
        yield "V.A truss (default)", model, va.data_for(truth), dict(parameters=["A", "E"])
        yield ("V.A 1 % noise + std (default)", model, va.data_for(truth, 0, noise=0.01, frequency_noise=0.001),
               dict(parameters=["A", "E"]))
    if "vb" in parts:
        vb = _example("paper_vb")
        truth, model = vb.models()
        data = su.ModalData.from_model(truth, modes=range(5), dofs=vb.sensors(model))
        yield "V.B cantilever (default)", model, data, dict(parameters=["E"])
        yield "V.B cantilever (sbebe + zoom)", model, data, dict(parameters=["E"], method="sbebe")
    if "vc" in parts:
        vc = _example("paper_vc")
        truth, model = vc.models(vc.CASES["minus70"])
        data = su.ModalData.from_model(truth, modes=range(5), dofs=vc.sensors(model))
        yield "V.C 3D cantilever (default)", model, data, dict(parameters=["A", "E", "rho", "Iy"], mass=True)
    if "plate" in parts:
        lp = _example("localize_plate")
        case = lp.build_case(2000, patch_elements=29)
        yield f"plate {case.model.ndofs} DOF (default)", case.model, case.data, dict(parameters=["E"])
    if "bridge" in parts:
        rb = _example("real_bridge")
        if not rb.MODEL_FILE.exists():
            print(f"bridge skipped: {rb.MODEL_FILE} not found")
            return
        model, data = rb.load()
        yield "SMU bridge (default, SMU bounds)", model, data, dict(parameters=rb.NAMES, bounds=rb.bounds_smu())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="va,vb,vc,plate,bridge")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    print(f"load average before: {' / '.join(f'{v:.1f}' for v in os.getloadavg())}")
    head = (f"{'case':34s} {'method':16s} {'DOF':>6s} {'r':>2s} {'it':>3s} {'fact':>5s} {'eig':>4s} "
            f"{'fact/it':>7s} {'eig/it':>6s} {'lowrk':>6s} {'wall s':>7s} {'floor s':>7s} {'x floor':>7s}")
    print(head)
    print("-" * len(head))
    for label, model, data, kw in cases(parts):
        t_floor = floor_seconds(model, data)
        t0 = time.perf_counter()
        res = su.update(model, data, **kw)
        wall = time.perf_counter() - t0
        c = res.cost
        it = max(c.get("iterations", res.iterations), 1)
        fact = c.get("factorizations", 0)
        eig = c.get("eigensolutions", 0)
        print(f"{label:34s} {res.method:16s} {model.ndofs:6d} {data.n_modes:2d} {it:3d} {fact:5d} {eig:4d} "
              f"{fact / it:7.1f} {eig / it:6.1f} {c.get('low_rank', 0):6d} {wall:7.2f} {t_floor:7.3f} "
              f"{wall / (it * t_floor):7.1f}",
              flush=True)
    print(f"load average after: {' / '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print("floor per iteration = 1 eigen-solution + r factorizations; fact, eig = the objective's counters "
          "(res.cost; 'regions' counts its trial eigen-solutions and Jacobian factorizations); lowrk = "
          "evaluations from low-rank updates of kept factorizations instead (greedy's trials and round states)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
