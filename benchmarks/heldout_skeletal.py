"""The default call on skeletal structures built fresh (not the paper's): located or not, status, time.

A 3-bay 3-storey portal frame (21 members) and an 8-bay truss (33 members); per seed two random
members at E x 0.5-0.8, 8 random sensors (ux or uy), 6 modes; noise-free or with 1 % shape and 0.1 %
frequency noise (standard deviations given). ``su.update(model, data, parameters=["E"])``; "located":
the two largest changes are the two truth members; "relerr": their largest relative error.

    python benchmarks/heldout_skeletal.py [frame,truss] [n_seeds] [noise 0|1|2]   (2: noisy without std)
"""
import dataclasses
import sys
import time
import warnings
import numpy as np
import skfem_update as su

def portal(nb=3, ns=3, w=4.0, h=3.0):
    nodes, members = [], []
    idx = {}
    for j in range(ns + 1):
        for i in range(nb + 1):
            idx[i, j] = len(nodes)
            nodes.append([i * w, j * h])
    for j in range(1, ns + 1):
        for i in range(nb + 1):
            members.append([idx[i, j - 1], idx[i, j]])      # columns
        for i in range(nb):
            members.append([idx[i, j], idx[i + 1, j]])      # beams
    fixed = [idx[i, 0] for i in range(nb + 1)]
    return np.array(nodes), np.array(members), fixed

def truss(nbay=8, w=1.0, h=1.0):
    nodes = [[i * w, 0] for i in range(nbay + 1)] + [[i * w, h] for i in range(nbay + 1)]
    n = nbay + 1
    m = []
    for i in range(nbay):
        m += [[i, i + 1], [n + i, n + i + 1], [i, n + i + 1]]
    for i in range(n):
        m.append([i, n + i])
    return np.array(nodes, float), np.array(m), [0, (8, "uy")]

def case(kind, seed, noise):
    rng = np.random.default_rng(seed)
    if kind == "frame":
        X, m, fixed = portal()
        mk = lambda E: su.frame2d(X, m, E=E, A=0.01, I=8e-5, rho=7850.0, fixed=fixed)
        dofn = ["ux", "uy"]
    else:
        X, m, fixed = truss()
        mk = lambda E: su.truss2d(X, m, E=E, A=1e-3, rho=7850.0, fixed=fixed)
        dofn = ["ux", "uy"]
    ne = len(m)
    E0 = np.full(ne, 2.1e11)
    bad = rng.choice(ne, 2, replace=False)
    Et = E0.copy()
    Et[bad] *= rng.uniform(0.5, 0.8, 2)
    truth, model = mk(Et), mk(E0)
    free_nodes = [i for i in range(len(X)) if i not in [f for f in fixed if not isinstance(f, tuple)] and i != 8]
    nodes = rng.choice(free_nodes, 8, replace=False)
    dofs = [(int(n), str(rng.choice(dofn))) for n in nodes]
    kw = dict(noise=0.01, frequency_noise=0.001, seed=seed) if noise else {}
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **kw)
    if noise == 2:                                   # noisy, but no standard deviations given
        data = dataclasses.replace(data, shape_std=None, frequency_std=None)
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, parameters=["E"])
    dt = time.perf_counter() - t
    ch = res.changes["E"] if isinstance(res.changes, dict) else res.effective_changes["E"]
    truth_ch = Et / E0 - 1
    sm = res.summary()
    top = np.argsort(-np.abs(ch))[:2]
    ok = set(top) == set(bad)
    err = np.max(np.abs(ch[bad] - truth_ch[bad]) / np.abs(truth_ch[bad]))
    print(f"{kind:5s} seed {seed:2d} noise {int(noise)} {res.method:12s} {res.status:16s} "
          f"located {ok!s:5s} relerr {err:8.2e} ferr {sm['max_frequency_error_before']:.3g}->"
          f"{sm['max_frequency_error_after']:.3g} {dt:6.1f}s", flush=True)
    return ok, res.status

if __name__ == "__main__":
    kinds = sys.argv[1].split(",") if len(sys.argv) > 1 else ["frame", "truss"]
    seeds = range(int(sys.argv[2]) if len(sys.argv) > 2 else 8)
    noise = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    for k in kinds:
        for s in seeds:
            try:
                case(k, s, noise)
            except Exception as e:
                print(k, s, "ERROR", type(e).__name__, str(e)[:200], flush=True)
