"""Ready-made parameterized scikit-fem forms for :meth:`ParametricModel.from_forms`.

The forms read their parameters as per-element fields ``w.E``, ``w.rho`` (and ``w.t`` for the
thickness), as ``from_forms`` passes them: E and rho enter linearly, so their sensitivities are
exact without complex evaluation.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from skfem import BilinearForm

__all__ = ["plane_stress_forms", "plate_forms", "solid_forms"]


def plane_stress_forms(nu: float = 0.3, thickness: bool = False) -> tuple[BilinearForm, BilinearForm]:
    """Plane-stress elasticity: (stiffness, mass) bilinear forms for a vector H1 basis.

    sigma = E / (1 + nu) eps + E nu / (1 - nu^2) tr(eps) I; mass rho u.v; both times ``w.t`` when
    ``thickness`` is True.

    Examples
    --------
    >>> import skfem, skfem_update as su
    >>> k, m = plane_stress_forms(nu=0.3)
    >>> basis = skfem.Basis(skfem.MeshTri().refined(2), skfem.ElementVector(skfem.ElementTriP1()))
    >>> model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
    ...                                       fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())
    >>> sorted(model.enters("E")), sorted(model.enters("rho"))
    (['K'], ['M'])
    """
    from skfem import BilinearForm
    from skfem.helpers import ddot, dot, eye, sym_grad, trace

    if not -1.0 < nu < 0.5:
        raise ValueError(f"Poisson's ratio must be in (-1, 0.5), got {nu}")

    def t(w):
        return w.t if thickness else 1.0

    @BilinearForm
    def stiffness(u, v, w):
        eps = sym_grad(u)
        sig = w.E / (1 + nu) * eps + w.E * nu / (1 - nu ** 2) * eye(trace(eps), 2)
        return t(w) * ddot(sig, sym_grad(v))

    @BilinearForm
    def mass(u, v, w):
        return t(w) * w.rho * dot(u, v)

    return stiffness, mass


def solid_forms(nu: float = 0.3) -> tuple[BilinearForm, BilinearForm]:
    """3D isotropic elasticity: (stiffness, mass) for a vector H1 basis on a 3D mesh (any order).

    sigma = E / (1 + nu) eps + E nu / ((1 + nu)(1 - 2 nu)) tr(eps) I; mass rho u.v.

    Examples
    --------
    >>> import skfem, skfem_update as su
    >>> k, m = solid_forms()
    >>> basis = skfem.Basis(skfem.MeshTet(), skfem.ElementVector(skfem.ElementTetP2()))
    >>> model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0})
    >>> model.dof_names, bool(model.nnodes > basis.mesh.nvertices)      # edge midpoints get nodes too
    (('ux', 'uy', 'uz'), True)
    """
    from skfem import BilinearForm
    from skfem.helpers import ddot, dot, eye, sym_grad, trace

    if not -1.0 < nu < 0.5:
        raise ValueError(f"Poisson's ratio must be in (-1, 0.5), got {nu}")

    @BilinearForm
    def stiffness(u, v, w):
        eps = sym_grad(u)
        sig = w.E / (1 + nu) * eps + w.E * nu / ((1 + nu) * (1 - 2 * nu)) * eye(trace(eps), 3)
        return ddot(sig, sym_grad(v))

    @BilinearForm
    def mass(u, v, w):
        return w.rho * dot(u, v)

    return stiffness, mass


def plate_forms(thickness: float, nu: float = 0.3) -> tuple[BilinearForm, BilinearForm]:
    """Kirchhoff plate bending: (stiffness, mass) for a C1-type scalar basis (``ElementTriMorley``,
    ``ElementTriArgyris``), as in scikit-fem's plate-bending example.

    Stiffness d^3 / 12 C(dd u) : dd v with C(T) = E / (1 + nu) (T + nu / (1 - nu) tr(T) I) (bending
    moments from curvatures); mass rho d u v (translational inertia; rotary inertia neglected).

    Examples
    --------
    >>> import skfem, skfem_update as su
    >>> k, m = plate_forms(thickness=0.01)
    >>> basis = skfem.Basis(skfem.MeshTri().refined(2), skfem.ElementTriMorley())
    >>> model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2e11, "rho": 7850.0},
    ...                                       fixed_dofs=basis.get_dofs().all(), units="SI")
    >>> model.dof_names                       # deflections at the vertices, normal slopes at edge midpoints
    ('uz', 'duz/dn')
    """
    from skfem import BilinearForm
    from skfem.helpers import dd, ddot, eye, trace

    if not thickness > 0:
        raise ValueError(f"thickness must be > 0, got {thickness}")
    if not -1.0 < nu < 0.5:
        raise ValueError(f"Poisson's ratio must be in (-1, 0.5), got {nu}")
    d = float(thickness)

    @BilinearForm
    def stiffness(u, v, w):
        T = dd(u)
        M = w.E / (1 + nu) * (T + nu / (1 - nu) * eye(trace(T), 2))
        return d ** 3 / 12.0 * ddot(M, dd(v))

    @BilinearForm
    def mass(u, v, w):
        return w.rho * d * u * v

    return stiffness, mass
