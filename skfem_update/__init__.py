"""skfem-update: finite element model updating from measured modal data.

The sensitivity-based element-by-element (SB-EBE) method of Farhat & Hemez (AIAA J. 1993)
on scikit-fem models, skeletal structures and FE matrices from other codes.

>>> import skfem_update as su
>>> sorted(n for n in ("ParametricModel", "ModalData", "update", "truss2d") if n in su.__all__)
['ModalData', 'ParametricModel', 'truss2d', 'update']
"""
from . import gallery
from .correlation import Pairing, auto_mac, comac, frequency_errors, mac, pair_modes
from .data import ModalData, place_sensors, rigid_body_shapes
from .discovery import EFFECT_KINDS, DiscoveryReport, Effect, discover
from .gallery import paper_cantilever2d, paper_cantilever3d, paper_truss
from .model import (DOF_NAMES, ElementGroup, FormGroup, MatrixGroup, ModesNotConverged, ParametricModel, Term,
                    TermGroup, frame2d, frame3d, mass_group, plane_stress_forms, read_skeletal, spring_group, truss2d,
                    unit_member_matrices, write_skeletal)
from .reporting.report import report
from .updating import UpdateNotConverged, UpdateResult, update
from .weights import mode_weights

__version__ = "0.1.0"


def __getattr__(name):
    # (the error class of the readers, from skfem_update.data.io)
    if name == "DataFileError":
        from .data.io import DataFileError
        return DataFileError
    raise AttributeError(f"module 'skfem_update' has no attribute {name!r}")

__all__ = [
    "ParametricModel", "ElementGroup", "TermGroup", "Term", "FormGroup", "MatrixGroup", "ModesNotConverged",
    "DOF_NAMES", "truss2d", "frame2d", "frame3d", "spring_group", "mass_group", "unit_member_matrices",
    "read_skeletal", "write_skeletal", "paper_truss", "paper_cantilever2d", "paper_cantilever3d",
    "ModalData", "rigid_body_shapes", "plane_stress_forms", "Pairing", "mode_weights", "mac", "auto_mac", "comac",
    "pair_modes",
    "frequency_errors", "update", "UpdateResult", "UpdateNotConverged", "place_sensors", "discover",
    "DiscoveryReport", "Effect", "EFFECT_KINDS", "report", "DataFileError", "gallery",
]
