"""Measured modal data, its readers and writers, and sensor placement.

Modules: :mod:`.modal` (:class:`ModalData`; imports no reader: readers register through
:func:`register_reader`), :mod:`.io` (UFF, MATLAB, CSV, complex shapes; imports :mod:`.modal`, never
the other way; imported here, so ``ModalData.from_uff`` and the other readers are always registered),
:mod:`.sensors` (effective independence).
"""
from .modal import DofLabel, ModalData, register_reader, rigid_body_shapes
from . import io  # noqa: F401  (registers the readers behind ModalData.from_uff / from_mat / from_csv)
from .sensors import effective_independence, place_sensors

__all__ = ["ModalData", "DofLabel", "rigid_body_shapes", "register_reader", "place_sensors",
           "effective_independence"]
