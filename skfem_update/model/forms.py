"""Ready-made parameterized scikit-fem forms for :meth:`ParametricModel.from_forms`.

The forms read their parameters as per-element fields ``w.E``, ``w.rho`` (and ``w.t`` for the
thickness), as ``from_forms`` passes them.
"""
from __future__ import annotations

__all__ = ["plane_stress_forms"]


def plane_stress_forms(nu: float = 0.3, thickness: bool = False):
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
