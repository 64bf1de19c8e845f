"""Parametric models: element groups, K(p), M(p) and their element-level sensitivities.

Modules: :mod:`.parametric` (:class:`ParametricModel`, the element groups ``FormGroup`` for
scikit-fem forms, ``TermGroup``, ``MatrixGroup``, the eigen-solutions), :mod:`.skeletal` (truss and
frame members, springs, point masses, joint releases), :mod:`.forms` (ready-made scikit-fem forms),
:mod:`.meshio` (skeletal models as meshio files).
"""
from .forms import plane_stress_forms
from .meshio import read_skeletal, write_skeletal
from .parametric import (DOF_NAMES, ElementGroup, FormGroup, MatrixGroup, ModesNotConverged, ParametricModel, Term,
                         TermGroup)
from .skeletal import frame2d, frame3d, mass_group, spring_group, truss2d, unit_member_matrices, with_joint_release

__all__ = ["ParametricModel", "ElementGroup", "TermGroup", "Term", "FormGroup", "MatrixGroup", "ModesNotConverged",
           "DOF_NAMES", "truss2d", "frame2d", "frame3d", "spring_group", "mass_group", "unit_member_matrices",
           "with_joint_release", "plane_stress_forms", "read_skeletal", "write_skeletal"]
