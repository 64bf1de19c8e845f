"""Paper Table 2 on V.A: correction cost with and without zooming, measured side by side.

Builds the V.A case (E of two members perturbed, 7 random sensors, 8 modes) on a truss of ``bays``
bays and runs the paper's algorithm with zooming, without it, and with the greedy selection, repeated ``--repeat`` times, and prints per-iteration expansion and
correction times, parameters per iteration and their ratios. Also a larger truss (``--bays``) where
the O(l_p^2) / O(l_p^3) terms of Eq. 33/34 start to matter.

Run: ``python benchmarks/bench_zoom.py [--repeat 3] [--bays 10 40]``
"""
import argparse
import time

import numpy as np

import skfem_update as su


def truss(bays):
    nodes = [(10.0 * i, 0.0) for i in range(bays + 1)] + [(10.0 * i, 10.0) for i in range(bays + 1)]
    t = bays + 1
    mem = []
    for k in range(1, bays + 1):
        mem += [(k - 1, k), (t + k - 1, t + k), (k - 1, t + k - 1), (k - 1, t + k), (t + k - 1, k)]
    mem.append((bays, 2 * bays + 1))
    return su.truss2d(np.array(nodes), np.array(mem), E=4.0e7, A=1.0, rho=2.588e-4)


def case(bays, seed=0):
    truth = truss(bays)
    ne = truth.nelements
    E = truth.parameters["E"].copy()
    a, b = int(0.47 * ne), ne - 6
    E[a], E[b] = 6.0e7, 2.0e7
    nodes = np.random.default_rng(seed).choice(truth.nnodes, 7, replace=False)
    dofs = [(int(n), "ux") for n in nodes[:3]] + [(int(n), "uy") for n in nodes[3:]]
    return truth.with_parameters(E=E), su.ModalData.from_model(truth, modes=range(8), dofs=dofs)


def measure(model, data, repeat, **kw):
    rows = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = su.update(model, data, parameters=["A", "E"], **kw)
        wall = time.perf_counter() - t0
        s = res.summary()["seconds_per_phase"]
        it = max(res.iterations, 1)
        rows.append((s["expansion"] / it, s["correction"] / it, wall, res.iterations,
                     max(len(h["corrected"]) for h in res.history[1:])))
    return np.median(np.array(rows, dtype=float), axis=0)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--bays", type=int, nargs="+", default=[10, 40])
    a = ap.parse_args(argv)
    print(f"{'bays':>5} {'run':<16} {'expansion/it [ms]':>18} {'correction/it [ms]':>19} {'total [s]':>10} "
          f"{'iters':>6} {'max params/it':>14}")
    for bays in a.bays:
        model, data = case(bays)
        runs = {"sbebe no zoom": dict(method="sbebe", zoom=False, max_iter=100),
                "sbebe + zoom": dict(method="sbebe", zoom=True, max_iter=100),
                "greedy": dict(method="greedy")}
        out = {}
        for name, kw in runs.items():
            out[name] = measure(model, data, a.repeat, **kw)
            e, c, w, it, p = out[name]
            print(f"{bays:>5} {name:<16} {1e3 * e:>18.2f} {1e3 * c:>19.2f} {w:>10.2f} {int(it):>6} {int(p):>14}")
        r = out["sbebe no zoom"][1] / out["sbebe + zoom"][1]
        print(f"{bays:>5} correction per iteration, no zoom / zoom = {r:.2f}")


if __name__ == "__main__":
    main()
