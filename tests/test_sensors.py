"""Sensor placement: the fast effective-independence elimination keeps exactly the rows of the
definition (E_D recomputed from scratch before every removal)."""
import numpy as np
import pytest

import skfem_update as su
from skfem_update.data.sensors import effective_independence, eliminate


def by_definition(Phi, n, nodes=None):
    """Kammer's elimination as defined: recompute E_D over the rows left, drop the smallest (first,
    while a node holds several rows, among the rows at shared nodes)."""
    keep = list(range(len(Phi)))
    while len(keep) > n or (nodes is not None and len({nodes[k] for k in keep}) < len(keep)):
        ed = effective_independence(Phi[keep])
        if nodes is not None:
            at = [nodes[k] for k in keep]
            dup = {q for q in at if at.count(q) > 1}
            if dup:
                idx = [i for i, k in enumerate(keep) if nodes[k] in dup]
                keep.pop(min(idx, key=lambda i: ed[i]))
                continue
        keep.pop(int(np.argmin(ed)))
    return np.array(keep)


@pytest.mark.parametrize("seed", range(12))
def test_elimination_matches_definition(seed):
    rng = np.random.default_rng(seed)
    N, m = int(rng.integers(40, 600)), int(rng.integers(1, 9))
    n = int(rng.integers(1, 40))
    Phi = rng.standard_normal((N, m)) * rng.random(N)[:, None]      # rows of very different weight
    nodes = rng.integers(0, N // 2, N) if seed % 3 == 0 else None
    if nodes is not None:
        n = min(n, len(set(nodes.tolist())))
    got = eliminate(Phi, n, nodes)
    assert got.size == n
    np.testing.assert_array_equal(got, by_definition(Phi, n, None if nodes is None else nodes.tolist()))


def test_place_sensors_on_a_frame_matches_definition():
    x = np.linspace(0, 1, 41)
    m = su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(40), np.arange(1, 41)], E=1., A=1., I=1e-3, rho=1., fixed=[0])
    cand = [lab for lab in m.dof_labels() if lab[1] in ("ux", "uy")]
    _, V = m.modes(6)
    Phi = V[np.array([m.dof(*c) for c in cand])]
    for n in (3, 6, 12):           # fewer sensors than modes, as many, more
        got = su.place_sensors(m, n, modes=range(6))
        assert got == [cand[k] for k in by_definition(Phi, n)]


@pytest.mark.parametrize("N, m, n", [(12, 6, 10), (5, 3, 2), (8, 4, 1)])
def test_elimination_with_few_rows_from_the_start(N, m, n):
    """At most 2 m candidate rows: every step is E_D from scratch (the rank-one route never starts);
    it raised AttributeError on the first removal (a 2 x 2 portal frame, 18 DOF, 6 modes, 10 sensors)."""
    Phi = np.random.default_rng(N).standard_normal((N, m))
    np.testing.assert_array_equal(eliminate(Phi, n), by_definition(Phi, n))
