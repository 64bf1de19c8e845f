"""skfem-update: finite element model updating from measured modal data.

The sensitivity-based element-by-element (SB-EBE) method of Farhat & Hemez (AIAA J. 1993)
on scikit-fem models, skeletal structures and FE matrices from other codes.

>>> import skfem_update as su
>>> sorted(n for n in ("ParametricModel", "ModalData", "update", "truss2d") if n in su.__all__)
['ModalData', 'ParametricModel', 'truss2d', 'update']
"""
from .data import ModalData, rigid_body_shapes
from .forms import plane_stress_forms
from .model import (DOF_NAMES, ElementGroup, FormGroup, MatrixGroup, ModesNotConverged, ParametricModel,
                    Term, TermGroup)
from .skeletal import frame2d, frame3d, mass_group, spring_group, truss2d, unit_member_matrices
from .meshio_io import paper_cantilever2d, paper_cantilever3d, paper_truss, read_skeletal, write_skeletal
from .correlation import Pairing, auto_mac, comac, frequency_errors, mac, mode_weights, pair_modes
from .updating import UpdateResult, UpdateNotConverged, update
from .sensors import place_sensors
from .discover import discover, DiscoveryReport, Effect, KINDS, EFFECT_KINDS
from .report import report

__version__ = "0.1.0"


def __getattr__(name):
    # the readers stay unimported until used (``ModalData`` imports none of them)
    if name == "DataFileError":
        from .io import DataFileError
        return DataFileError
    raise AttributeError(f"module 'skfem_update' has no attribute {name!r}")

__all__ = [
    "ParametricModel", "ElementGroup", "TermGroup", "Term", "FormGroup", "MatrixGroup", "ModesNotConverged",
    "DOF_NAMES", "truss2d", "frame2d", "frame3d", "spring_group", "mass_group", "unit_member_matrices",
    "read_skeletal", "write_skeletal", "paper_truss", "paper_cantilever2d", "paper_cantilever3d",
    "ModalData", "rigid_body_shapes", "plane_stress_forms", "Pairing", "mode_weights", "mac", "auto_mac", "comac", "pair_modes",
    "frequency_errors", "update", "UpdateResult", "UpdateNotConverged", "place_sensors", "discover",
    "DiscoveryReport", "Effect", "KINDS", "EFFECT_KINDS", "report", "DataFileError",
]
