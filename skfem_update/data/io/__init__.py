"""Readers and writers of modal test data: UFF (universal files), MATLAB .mat and CSV.

All readers return :class:`skfem_update.ModalData` (real normal modes; complex shapes
are converted with :func:`complex_to_real`, which reports how much was discarded) and
reject a bad file with a :class:`DataFileError` (a ``ValueError``) naming the file, the
place (line, record, variable) and the problem; nothing is silently dropped or invented.

Modules: :mod:`~skfem_update.data.io.uff` (mode shapes from datasets 55 or 2414, nodes from 15 / 2411,
other datasets skipped and listed; the strict parsers are :mod:`~skfem_update.data.io.uff_parse` and
:mod:`~skfem_update.data.io.uff_2414`, the record collection :mod:`~skfem_update.data.io.uff_modes`, the
eigenvalue-unit check :mod:`~skfem_update.data.io.uff_units`, the writer
:mod:`~skfem_update.data.io.uff_write`), :mod:`~skfem_update.data.io.mat` (scipy.io, after the structure check
of :mod:`~skfem_update.data.io.mat_check`), :mod:`~skfem_update.data.io.tabular` (CSV),
:mod:`~skfem_update.data.io.complex` (complex modes), :mod:`~skfem_update.data.io.arrays` (FE matrices
from .npz / .mat for ``ParametricModel.from_matrices``).
Importing this package registers the readers behind ``ModalData.from_uff``,
``from_mat`` and ``from_csv``.
"""
from __future__ import annotations

from ..modal import register_reader
from .arrays import read_arrays
from .complex import complex_to_real, mode_complexity
from ...errors import DataFileError
from .mat import read_mat
from .tabular import read_csv, write_csv
from .uff import UffInfo, read_uff, write_uff, write_uff_shapes

__all__ = ["DataFileError", "UffInfo", "complex_to_real", "mode_complexity", "read_arrays", "read_csv", "read_mat",
           "read_uff", "write_csv", "write_uff", "write_uff_shapes"]

register_reader("uff", read_uff)
register_reader("mat", read_mat)
register_reader("csv", read_csv)
