"""Build the paper's structures (Farhat & Hemez 1993, Sec. V) and write them to this folder.

Run from anywhere: ``python meshes/make_meshes.py``. Writes

- ``truss_10bay.vtu``: the free-free 10-bay planar truss of V.A / V.D (44 DOF, 51 members);
- ``cantilever2d_20.vtu``: the 2D cantilever of V.B (20 beams, clamped at node 0, 60 DOF);
- ``cantilever3d_20.vtu``: the 3D cantilever of V.C (20 beams, clamped at node 0, 120 DOF).

Units inch, lbf, s. Member numbering of the truss (element e = paper member e + 1): bay k
(k = 1..10) holds 5k-4 bottom chord (k-1 -> k), 5k-3 top chord (10+k -> 11+k), 5k-2 left
vertical (k-1 -> 10+k), 5k-1 rising diagonal (k-1 -> 11+k), 5k falling diagonal (10+k -> k);
51 is the right end vertical (10 -> 21). Bottom nodes 0-10 at y = 0, top nodes 11-21 at y = 10.
tests/test_meshio_io.py checks that the committed files equal what :func:`build` returns.
"""
from pathlib import Path

import numpy as np

import skfem_update as su

HERE = Path(__file__).resolve().parent


def truss_10bay():
    x = 10.0 * np.arange(11)
    nodes = np.vstack([np.c_[x, np.zeros(11)], np.c_[x, np.full(11, 10.0)]])
    members = []
    for k in range(1, 11):
        members += [[k - 1, k], [10 + k, 11 + k], [k - 1, 10 + k], [k - 1, 11 + k], [10 + k, k]]
    members.append([10, 21])
    return su.truss2d(nodes, np.array(members), E=4.0e7, A=1.0, rho=2.588e-4, mass="lumped")


def cantilever2d_20():
    A = 2.5
    x = np.linspace(0.0, 100.0, 21)
    return su.frame2d(np.c_[x, np.zeros(21)], np.c_[np.arange(20), np.arange(1, 21)], E=1.0e5, A=A,
                      I=A ** 2 / 12, rho=2.588e-4, mass="lumped", fixed=[0])


def cantilever3d_20():
    A = 2.5
    x = np.linspace(0.0, 100.0, 21)
    return su.frame3d(np.c_[x, np.zeros(21), np.zeros(21)], np.c_[np.arange(20), np.arange(1, 21)], E=1.0e5,
                      A=A, Iy=A ** 2 / 12, Iz=A ** 2 / 12, nu=0.3, rho=2.588e-4, mass="lumped", fixed=[0])


def build():
    """File name -> model."""
    return {"truss_10bay.vtu": truss_10bay(), "cantilever2d_20.vtu": cantilever2d_20(),
            "cantilever3d_20.vtu": cantilever3d_20()}


def main(out_dir=HERE):
    for name, model in build().items():
        path = su.write_skeletal(Path(out_dir) / name, model)
        print(f"wrote {path} ({model.meta['kind']}, {model.nelements} members, {model.ndofs} DOF)")


if __name__ == "__main__":
    main()
