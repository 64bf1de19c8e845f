"""Can SMU's bridge model reach max |frequency error| <= 0.25 % together with mean MAC >= 0.935?

Issue #8 asks the default call on the real bridge (17 stiffness factors, SMU's bounds) for both.
The default reaches 0.262 % / 0.931. This script asks the model itself, independently of the
updater: a global search (``scipy.optimize.differential_evolution``, Sobol start, then SLSQP
polish) over the 17 factors inside SMU's bounds, for the two constrained optima

* ``mac``: the largest mean MAC with max |paired frequency error| <= 0.25 %;
* ``err``: the smallest max |paired frequency error| with mean MAC >= 0.935.

If the pair is reachable, ``mac`` ends >= 0.935 and ``err`` <= 0.25 %. The evaluation is the one
of ``bench_peers.py``: ``eigsh`` shift-invert (sigma = -1) of the 946-DOF model for r + 4 modes,
MAC pairing by linear assignment, MAC over the 58 measured DOF. It also prints the front the
modal fit traces with its shape weight (``update(method="modal", options={"shape_weight": w})``).

Run: ``PYTHONPATH=.:examples python benchmarks/bench_bridge_front.py [--maxiter 250] [--seed 1]
[--parts front,mac,err]``; one global search of 250 generations is ~40,000 eigen-solutions and
the polish ~25,000 more: 23-31 min on one core.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import NonlinearConstraint, differential_evolution, linear_sum_assignment, minimize

import skfem_update as su

ERR_CAP, MAC_MIN = 0.0025, 0.935


class Bridge:
    """Max |paired frequency error| and mean MAC of the bridge at factors ``a`` (memoized)."""

    def __init__(self):
        import real_bridge as rb
        from scipy.io import loadmat

        self.rb = rb
        self.model, self.data = rb.load()
        b = loadmat(str(rb.MODEL_FILE))
        self.parts = [sp.csr_matrix(b[n]).astype(float) for n in rb.NAMES]
        self.M0 = sp.csc_matrix(b["M0"]).astype(float)
        bnd = rb.bounds_smu()
        self.lo = np.array([bnd[n][0] for n in rb.NAMES])
        self.hi = np.array([bnd[n][1] for n in rb.NAMES])
        self.idx = self.data.resolve(self.model)
        self.fm = np.asarray(self.data.frequencies_hz)
        self.phim = self.data.shapes
        self.n_eval = 0
        self._memo = {}

    def paired(self, a):
        key = tuple(np.round(a, 14))
        if key not in self._memo:
            if len(self._memo) > 20000:
                self._memo.clear()
            K = sum((1 + ai) * Ki for ai, Ki in zip(a, self.parts)).tocsc()
            w, V = spla.eigsh(K, k=self.fm.size + 4, M=self.M0, sigma=-1.0, which="LM")
            o = np.argsort(w)
            f = np.sqrt(np.abs(w[o])) / (2 * np.pi)
            A = V[:, o][self.idx]
            mac = self.phim.T @ A
            mac = mac ** 2 / np.outer(np.sum(self.phim ** 2, 0), np.sum(A * A, 0))
            ri, ci = linear_sum_assignment(-mac)
            ci = ci[np.argsort(ri)]
            self._memo[key] = (float(np.abs(f[ci] / self.fm - 1).max()), float(mac[np.arange(ci.size), ci].mean()))
            self.n_eval += 1
        return self._memo[key]

    def err(self, a):
        return self.paired(a)[0]

    def mac(self, a):
        return self.paired(a)[1]


def front(br):
    rows = []
    t0 = time.perf_counter()
    res = su.update(br.model, br.data, br.rb.NAMES, bounds=br.rb.bounds_smu())
    a = np.array([res.changes[n][0] for n in br.rb.NAMES])
    rows.append(("default call", time.perf_counter() - t0, *br.paired(a)))
    for w in (0.005, 0.01, 0.05, 0.1, 0.2, 1.0):
        t0 = time.perf_counter()
        res = su.update(br.model, br.data, br.rb.NAMES, method="modal", bounds=br.rb.bounds_smu(),
                        max_iter=100, options=dict(shape_weight=w, tol=1e-8))
        a = np.array([res.changes[n][0] for n in br.rb.NAMES])
        rows.append((f"modal, shape_weight {w:g}", time.perf_counter() - t0, *br.paired(a)))
    return rows


def global_search(br, which, seed, maxiter):
    """(DE result (err, MAC), polished (err, MAC), evaluations, seconds) of one constrained optimum."""
    t0 = time.perf_counter()
    n0 = br.n_eval
    bounds = list(zip(br.lo, br.hi))
    if which == "mac":
        f, con = (lambda a: -br.mac(a)), NonlinearConstraint(br.err, -np.inf, ERR_CAP)
        slsqp = {"type": "ineq", "fun": lambda a: ERR_CAP - br.err(a)}
    else:
        f, con = br.err, NonlinearConstraint(br.mac, MAC_MIN, np.inf)
        slsqp = {"type": "ineq", "fun": lambda a: br.mac(a) - MAC_MIN}
    de = differential_evolution(f, bounds, constraints=con, seed=seed, maxiter=maxiter, popsize=12, tol=1e-8,
                                polish=False, init="sobol")
    p = minimize(f, de.x, method="SLSQP", bounds=bounds, constraints=[slsqp], options=dict(maxiter=200))
    return br.paired(de.x), br.paired(p.x), br.n_eval - n0, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxiter", type=int, default=250)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--parts", default="front,mac,err")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    br = Bridge()
    if not br.rb.MODEL_FILE.is_file():
        print(f"skipped: {br.rb.MODEL_FILE} absent")
        return 0
    print(f"load average: {' / '.join(f'{v:.1f}' for v in os.getloadavg())}; target: max err <= "
          f"{100 * ERR_CAP:.2f} % and mean MAC >= {MAC_MIN}")
    print(f"nominal: max err {100 * br.err(np.zeros(17)):.3f} %, mean MAC {br.mac(np.zeros(17)):.4f}")
    if "front" in parts:
        print(f"\n{'run':30s} {'s':>6s} {'max err %':>10s} {'mean MAC':>9s}")
        for name, s, e, m in front(br):
            print(f"{name:30s} {s:6.1f} {100 * e:10.3f} {m:9.4f}", flush=True)
    for which in ("mac", "err"):
        if which not in parts:
            continue
        de, pol, nev, s = global_search(br, which, args.seed, args.maxiter)
        goal = (f"max mean MAC s.t. max err <= {100 * ERR_CAP:.2f} %" if which == "mac"
                else f"min max err s.t. mean MAC >= {MAC_MIN}")
        print(f"\n{goal} (DE seed {args.seed}, {args.maxiter} generations, {nev} eigen-solutions, {s:.0f} s):")
        print(f"  DE        max err {100 * de[0]:.4f} %, mean MAC {de[1]:.5f}")
        print(f"  polished  max err {100 * pol[0]:.4f} %, mean MAC {pol[1]:.5f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
