"""The same large update in process and on a dask ``LocalCluster`` of 1 and of 2 workers (issue #18 item 6).

Cases (the updater sees the analytical model and the data; the truth patch is used for scoring only):

* ``plate:NDOF`` -- the plane-stress plate of ``benchmarks/bench_regions.py`` (``plate:NDOF:interior``:
  E -40 % in a compact patch of 1.5 % of the elements, 6 exact modes at 38 sensors), the default call
  ``su.update(model, data, ["E"])`` (auto -> "regions": its per-mode Nelson adjoints are the tasks);
* ``frame:NDOF`` -- a skeletal structure: a planar frame grid (``su.frame2d``, 3 DOF per node,
  horizontal and vertical members, base clamped), E -40 % in the members within a radius of one
  point (about 30 members), 5 exact modes at 40 sensors (20 random nodes, ux and uy),
  ``su.update(model, data, ["E"], method="sbebe", max_iter=--sbebe-iter)`` (zoom on: its per-mode
  expansions of Eq. 15 are the tasks).

Routes, for each case one after the other (side by side, the load printed before each):

* ``in-process``: ``scheduler=None`` (MKL / OpenBLAS use their default threads in this process);
* ``1 worker``, ``2 workers``: a fresh ``LocalCluster(n_workers=w, threads_per_worker=1,
  processes=True)`` per run, started and warmed up (package imported on the workers) before the
  clock; distributed's nanny runs each worker with 1 BLAS / MKL thread.

Printed per run: wall seconds, status, the share of sum |dE| inside the truth patch (grown by one
ring for the plate, the patch members for the frame), the scheduler calls and tasks, what moved
between processes (``skfem_update.parallel.record``: the shared objects sent once per worker and
call, the bytes per task sent and returned, pickle protocol-5 sizes), the seconds spent inside
``map_tasks`` calls (the distributed fraction), and the peak RSS of each worker (VmHWM in
the worker, its value after warm-up) and of this process (VmHWM: peak resident set).

    python benchmarks/bench_dask.py [--cases plate:100000,frame:100000] [--sbebe-iter 3] [--routes ...]
"""
from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "examples"))


def _peak_mb() -> float:
    """Peak resident memory of this process (VmHWM; ``ru_maxrss`` would carry the parent's peak
    over the exec of a spawned worker)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _warm() -> float:
    """Run on each worker before the clock: import what the tasks use."""
    import skfem_update.linalg.expansion  # noqa: F401
    import skfem_update.linalg.sensitivity  # noqa: F401
    import skfem_update.methods.greedy  # noqa: F401
    return _peak_mb()


def frame_case(ndofs: int, seed: int = 0, n_patch: int = 30, loss: float = 0.4):
    """(model, data, patch members) of a planar frame grid with ~ndofs free DOF."""
    import skfem_update as su

    n = max(3, int(round(np.sqrt(ndofs / 3.0))))          # n x n nodes, 3 DOF each, base row clamped
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n + 1, dtype=float))
    nodes = np.c_[xs.ravel(), ys.ravel()]
    idx = np.arange(nodes.shape[0]).reshape(n + 1, n)
    horiz = np.c_[idx[1:, :-1].ravel(), idx[1:, 1:].ravel()]       # beams on the floors above the base
    vert = np.c_[idx[:-1, :].ravel(), idx[1:, :].ravel()]           # columns
    members = np.vstack([horiz, vert])
    fixed = idx[0].tolist()
    kw = dict(E=2.1e11, A=0.01, I=8.0e-6, rho=7850.0, fixed=fixed)
    model = su.frame2d(nodes, members, **kw)
    mid = 0.5 * (nodes[members[:, 0]] + nodes[members[:, 1]])
    centre = np.array([0.3 * (n - 1), 0.7 * n])
    patch = np.sort(np.argsort(np.linalg.norm(mid - centre, axis=1))[:n_patch])
    E = np.full(members.shape[0], kw["E"])
    E[patch] *= 1.0 - loss
    truth = model.with_parameters(E=E)
    rng = np.random.default_rng(seed)
    free_nodes = np.setdiff1d(np.arange(nodes.shape[0]), fixed)
    sensor_nodes = rng.choice(free_nodes, 20, replace=False)
    dofs = [(int(q), d) for q in sensor_nodes for d in ("ux", "uy")]
    data = su.ModalData.from_model(truth, modes=range(5), dofs=dofs)
    return model, data, patch


def build(spec: str):
    """(model, data, run(scheduler) -> result, score(result) -> share) of a case spec."""
    import skfem_update as su

    kind, n = spec.split(":")[0], int(spec.split(":")[1])
    if kind == "plate":
        import bench_regions
        case, mod = bench_regions.build(f"plate:{n}:interior")

        def run(scheduler):
            return su.update(case.model, case.data, parameters=["E"], scheduler=scheduler)

        return case.model, case.data, run, lambda res: mod.patch_share(case.model, res.changes["E"], case.patch)
    if kind == "frame":
        model, data, patch = frame_case(n)

        def run(scheduler):
            return su.update(model, data, parameters=["E"], method="sbebe", max_iter=ARGS.sbebe_iter,
                             scheduler=scheduler)

        def score(res):
            dE = np.abs(res.changes["E"])
            return float(dE[patch].sum() / dE.sum()) if dE.sum() > 0 else 0.0

        return model, data, run, score
    raise ValueError(f"unknown case kind {kind!r}")


def one_run(run, score, route: str) -> dict:
    from skfem_update.parallel import record

    out = dict(route=route, load=os.getloadavg()[0])
    cluster = client = None
    try:
        if route == "in-process":
            sched = None
        else:
            from distributed import Client, LocalCluster
            w = int(route.split()[0])
            cluster = LocalCluster(n_workers=w, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None)
            client = Client(cluster, set_as_default=False)
            out["warm_mb"] = sorted(client.run(_warm).values())
            sched = client
        with record() as log, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t0 = time.perf_counter()
            res = run(sched)
            out["seconds"] = time.perf_counter() - t0
        out.update(status=res.status, share=score(res), calls=len(log), tasks=sum(e["tasks"] for e in log),
                   task_seconds=sum(e["seconds"] for e in log),
                   shared_mb=sum(e["moved_shared_bytes"] for e in log) / 1e6,
                   per_task_in_kb=(sum(e["item_bytes"] for e in log) / max(1, sum(e["tasks"] for e in log))) / 1e3,
                   per_task_out_mb=(sum(e["result_bytes"] for e in log) / max(1, sum(e["tasks"] for e in log))) / 1e6,
                   per_call_shared_mb=(max((e["shared_bytes"] for e in log), default=0)) / 1e6,
                   fns=sorted({e["fn"] for e in log}),
                   warnings=[str(c.message)[:100] for c in caught if "scheduler" in str(c.message)])
        if client is not None:
            out["worker_peak_mb"] = sorted(client.run(_peak_mb).values())
        out["main_peak_mb"] = _peak_mb()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return out


def show(spec, r):
    w = (f" workers peak {', '.join(f'{v:.0f}' for v in r['worker_peak_mb'])} MB "
         f"(after warm-up {', '.join(f'{v:.0f}' for v in r['warm_mb'])})" if "worker_peak_mb" in r else "")
    print(f"  {spec:14s} {r['route']:11s} load {r['load']:4.1f}  {r['seconds']:8.1f} s  {r['status']:10s} "
          f"share {r['share']:.2f}  calls {r['calls']:3d} tasks {r['tasks']:4d} in tasks {r['task_seconds']:7.1f} s  "
          f"shared {r['shared_mb']:8.1f} MB (one copy {r['per_call_shared_mb']:.1f} MB/call)  "
          f"per task in {r['per_task_in_kb']:.1f} kB out {r['per_task_out_mb']:.2f} MB{w}  "
          f"main peak {r['main_peak_mb']:.0f} MB", flush=True)
    for m in r["warnings"]:
        print(f"      warning: {m}")


def main():
    global ARGS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="plate:100000,frame:100000")
    ap.add_argument("--routes", default="in-process,1 worker,2 workers")
    ap.add_argument("--sbebe-iter", type=int, default=3)
    ARGS = ap.parse_args()
    print(f"{os.cpu_count()} cores; uptime: {os.popen('uptime').read().strip()}", flush=True)
    rows = []
    for spec in ARGS.cases.split(","):
        t0 = time.perf_counter()
        model, data, run, score = build(spec)
        print(f"\n{spec}: {model.ndofs} free DOF, {model.nelements} elements, {data.n_modes} modes at "
              f"{data.n_measured} sensors; build {time.perf_counter() - t0:.1f} s", flush=True)
        for route in ARGS.routes.split(","):
            r = one_run(run, score, route)
            show(spec, r)
            rows.append((spec, r))
    print(f"\nuptime: {os.popen('uptime').read().strip()}")
    print("\ncase | route | s | ratio to 1 worker | ratio to in-process | status | share | tasks | s in tasks | "
          "shared MB | per task in kB / out MB | worker peak MB")
    for spec in dict.fromkeys(s for s, _ in rows):
        rs = {r["route"]: r for s, r in rows if s == spec}
        one, ref = rs.get("1 worker"), rs.get("in-process")
        for route, r in rs.items():
            a = f"{one['seconds'] / r['seconds']:.2f}" if one else "-"
            b = f"{ref['seconds'] / r['seconds']:.2f}" if ref else "-"
            print(f"{spec} | {route} | {r['seconds']:.1f} | {a} | {b} | {r['status']} | {r['share']:.2f} | "
                  f"{r['tasks']} | {r['task_seconds']:.1f} | {r['shared_mb']:.1f} | "
                  f"{r['per_task_in_kb']:.1f} / {r['per_task_out_mb']:.2f} | "
                  f"{', '.join(f'{v:.0f}' for v in r.get('worker_peak_mb', [])) or '-'}")


ARGS = None

if __name__ == "__main__":
    main()
