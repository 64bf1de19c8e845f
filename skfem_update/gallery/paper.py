"""The paper's structures (Farhat & Hemez 1993, Sec. V), as DESIGN.md defines them.

Each loads from its VTU file, package data of :mod:`skfem_update.gallery.meshes` (the repository's
top-level ``meshes/`` folder, installed with the wheel), and is built in code when the files are
not installed (a source checkout on ``PYTHONPATH``): both give the same model
(``tests/test_meshio_io.py``). ``meshes/make_meshes.py`` writes the files from the builders here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..model.meshio import SKELETAL_KINDS, read_skeletal
from ..model.parametric import ParametricModel

__all__ = ["paper_truss", "paper_cantilever2d", "paper_cantilever3d", "build_paper_truss", "build_paper_cantilever2d",
           "build_paper_cantilever3d", "mesh_path", "PAPER_MESHES",
           "paper_truss_geometry"]

#: the VTU files of the paper's structures
PAPER_MESHES = ("truss_10bay.vtu", "cantilever2d_20.vtu", "cantilever3d_20.vtu")


def mesh_path(fname: str) -> Path | None:
    """The installed package-data file ``fname`` of :mod:`skfem_update.gallery.meshes`, or None."""
    from importlib import resources

    try:
        p = resources.files("skfem_update.gallery.meshes") / fname
    except ModuleNotFoundError:
        return None
    return Path(str(p)) if p.is_file() else None


def paper_truss_geometry() -> tuple:
    """Nodes and members of the 10-bay truss (V.A, V.D), members numbered as DESIGN.md."""
    x = 10.0 * np.arange(11)
    nodes = np.vstack([np.c_[x, 0 * x], np.c_[x, 0 * x + 10.0]])
    members = []
    for k in range(1, 11):
        members += [[k - 1, k],          # 5k-4 bottom chord
                    [10 + k, 11 + k],    # 5k-3 top chord
                    [k - 1, 10 + k],     # 5k-2 left vertical
                    [k - 1, 11 + k],     # 5k-1 rising diagonal
                    [10 + k, k]]         # 5k   falling diagonal
    members.append([10, 21])             # 51 right end vertical
    return nodes, np.array(members, dtype=np.int64)


def build_paper_truss(mass="lumped", E=4.0e7, A=1.0, rho=2.588e-4, fixed=None):
    from ..model.skeletal import truss2d
    nodes, members = paper_truss_geometry()
    return truss2d(nodes, members, E=E, A=A, rho=rho, mass=mass, fixed=fixed)


def _beam_line(n, L, dim):
    x = np.linspace(0.0, L, n + 1)
    nodes = np.zeros((n + 1, dim))
    nodes[:, 0] = x
    return nodes, np.c_[np.arange(n), np.arange(1, n + 1)]


def build_paper_cantilever2d(mass="lumped", E=1.0e5, A=2.5, I=2.5 ** 2 / 12, rho=2.588e-4, fixed=(0,)):
    from ..model.skeletal import frame2d
    nodes, members = _beam_line(20, 100.0, 2)
    return frame2d(nodes, members, E=E, A=A, I=I, rho=rho, mass=mass, fixed=None if fixed is None else list(fixed))


def build_paper_cantilever3d(mass="lumped", E=1.0e5, A=2.5, Iy=2.5 ** 2 / 12, Iz=2.5 ** 2 / 12, nu=0.3,
                              rho=2.588e-4, fixed=(0,), orientation=None):
    from ..model.skeletal import frame3d
    nodes, members = _beam_line(20, 100.0, 3)
    return frame3d(nodes, members, E=E, A=A, Iy=Iy, Iz=Iz, nu=nu, rho=rho, mass=mass,
                   fixed=None if fixed is None else list(fixed), orientation=orientation)


def _paper(fname, builder, kind, mass, overrides):
    names = SKELETAL_KINDS[kind][0]
    allowed = set(names) | {"fixed"} | ({"orientation"} if kind == "frame3d" else set())
    unknown = set(overrides) - allowed
    if unknown:
        raise ValueError(f"unknown arguments {sorted(unknown)} for the paper's {kind} model; "
                         f"allowed: {sorted(allowed)}")
    path = mesh_path(fname)
    if path is not None:
        return read_skeletal(path, mass=mass, **overrides)
    return builder(mass=mass or "lumped", **overrides)


def paper_truss(mass: str | None = None, **overrides) -> ParametricModel:
    """The paper's free-free 10-bay planar truss (Sec. V.A, V.D), from ``meshes/truss_10bay.vtu``.

    Nodes 0-10 bottom (x = 0..100, y = 0), 11-21 top (y = 10); 51 members (element e is
    paper member e + 1): bay k holds 5k-4 bottom chord, 5k-3 top chord, 5k-2 left
    vertical, 5k-1 rising diagonal, 5k falling diagonal; 51 is the right end vertical.
    E = 4.0e7, A = 1.0, rho = 2.588e-4 (inch, lbf, s), lumped mass, no supports (44 DOF).
    ``mass`` and ``overrides`` (``E=``, ``A=``, ``rho=``, ``fixed=``) as in :func:`read_skeletal`.
    Built in code when the meshes folder is absent.

    Examples
    --------
    >>> import skfem_update as su
    >>> m = su.gallery.paper_truss()
    >>> m.ndofs, m.nelements, m.cells[23].tolist()     # member 24: rising diagonal of bay 5
    (44, 51, [4, 16])
    """
    return _paper("truss_10bay.vtu", build_paper_truss, "truss2d", mass, overrides)


def paper_cantilever2d(mass: str | None = None, **overrides) -> ParametricModel:
    """The paper's 2D cantilever (Sec. V.B), from ``meshes/cantilever2d_20.vtu``.

    20 Euler-Bernoulli elements along x, length 100, A = 2.5, I = A^2/12, E = 1.0e5,
    rho = 2.588e-4, clamped at node 0 (60 DOF), lumped mass (Eq. A4) unless ``mass`` says
    otherwise. Overrides as in :func:`read_skeletal`.

    Examples
    --------
    >>> import skfem_update as su
    >>> su.gallery.paper_cantilever2d().ndofs
    60
    """
    return _paper("cantilever2d_20.vtu", build_paper_cantilever2d, "frame2d", mass, overrides)


def paper_cantilever3d(mass: str | None = None, **overrides) -> ParametricModel:
    """The paper's 3D cantilever (Sec. V.C), from ``meshes/cantilever3d_20.vtu``.

    The beam of :func:`paper_cantilever2d` as 20 3D elements: nu = 0.3, Iy = Iz = A^2/12,
    torsion gamma = E A^2 / (4 pi L (1 + nu)), clamped at node 0 (120 DOF), lumped mass.

    Examples
    --------
    >>> import skfem_update as su
    >>> su.gallery.paper_cantilever3d().ndofs
    120
    """
    return _paper("cantilever3d_20.vtu", build_paper_cantilever3d, "frame3d", mass, overrides)
