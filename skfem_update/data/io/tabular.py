"""CSV reader and writer of modal data (one row per measured DOF, one column per mode)."""
from __future__ import annotations

import csv
import os
from collections.abc import Sequence

import numpy as np

from ..modal import ModalData
from ._common import build_modal_data, existing_file
from ...errors import DataFileError
from .labels import parse_direction

__all__ = ["read_csv", "write_csv"]

_STD = "std:"
_BOM = b"\xef\xbb\xbf"


def write_csv(path, data: ModalData) -> str:
    """Write modal data as CSV (layout: see :func:`read_csv`); values are written exactly (repr).

    Parameters
    ----------
    path : str or path-like
    data : ModalData

    Returns
    -------
    str
        The path written.

    Examples
    --------
    >>> import os, tempfile, numpy as np
    >>> from skfem_update import ModalData
    >>> from skfem_update.data.io import write_csv, read_csv
    >>> d = ModalData(frequencies_hz=[1.5, 3.0], shapes=[[1.0, 0.2], [0.5, -1.0]], dofs=[(0, "uy"), 7])
    >>> p = write_csv(os.path.join(tempfile.mkdtemp(), "d.csv"), d)
    >>> print(open(p).read().strip())
    node,dof,mode 1,mode 2
    frequency_hz,,1.5,3.0
    0,uy,1.0,0.2
    ,7,0.5,-1.0
    >>> read_csv(p).dofs
    ((0, 'uy'), 7)
    """
    if not isinstance(data, ModalData):
        raise ValueError(f"write_csv needs a ModalData, got {type(data).__name__}")
    for n in data.names:
        if n.startswith(_STD) or n in ("node", "dof") or any(c in n for c in "\r\n\x00") or n != n.strip() or not n:
            raise ValueError(f"mode name {n!r} cannot be a CSV column name here (it would not read back)")
    for d in data.dofs:
        if isinstance(d, tuple) and (d[1] != d[1].strip() or not d[1] or any(c in d[1] for c in "\r\n\x00")):
            raise ValueError(f"DOF name {d[1]!r} of {d!r} would not read back from CSV")
    r = data.n_modes
    has_s = data.shape_std is not None
    head = ["node", "dof", *data.names] + ([_STD + n for n in data.names] if has_s else [])
    pad = [""] * (r if has_s else 0)
    path = os.fspath(path)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(head)
        w.writerow(["frequency_hz", "", *[repr(float(x)) for x in data.frequencies_hz]] + pad)
        if data.frequency_std is not None:
            w.writerow(["frequency_std", "", *[repr(float(x)) for x in data.frequency_std]] + pad)
        for j, d in enumerate(data.dofs):
            lead = [str(d[0]), d[1]] if isinstance(d, tuple) else ["", str(d)]
            row = lead + [repr(float(x)) for x in data.shapes[j]]
            if has_s:
                row += [repr(float(x)) for x in data.shape_std[j]]
            w.writerow(row)
    return path


# ------------------------------------------------------------------------------ reading steps
def _data_lines(path: str) -> list:
    """(line number, text) of the non-blank, non-comment lines; comments are never decoded."""
    with open(path, "rb") as fh:
        raw = fh.read()
    if raw.startswith(_BOM):
        raw = raw[len(_BOM):]
    elif raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise DataFileError(path, "line 1", "the file is UTF-16 text; save it as UTF-8 (or 'CSV UTF-8')")
    out = []
    for k, line in enumerate(raw.split(b"\n")):
        line = line[:-1] if line.endswith(b"\r") else line
        if not line.strip() or line.lstrip().startswith(b"#"):
            continue
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError as e:
            bad = line[e.start:e.end]
            raise DataFileError(path, f"line {k + 1}", f"bytes {bad!r} at column {e.start + 1} are not UTF-8 "
                                "text (only comment lines may hold other bytes)") from e
        out.append((k + 1, text))
    return out


def _cells(path: str, lines: list) -> list:
    """(line number, stripped cells) of every line holding a non-empty cell."""
    rows = []
    for ln, text in lines:
        try:
            cells = next(csv.reader([text], strict=True), [])
        except csv.Error as e:
            raise DataFileError(path, f"line {ln}", f"not a CSV record ({e})") from e
        cells = [c.strip() for c in cells]
        if any(cells):
            rows.append((ln, cells))
    return rows


def _header(path: str, ln: int, head: list):
    """Mode names, whether std columns follow, and the number of cells of every row."""
    if head[:2] != ["node", "dof"]:
        raise DataFileError(path, f"line {ln}", f"the header must start with 'node,dof', got {head[:2]}")
    rest = head[2:]
    stds = [c for c in rest if c.startswith(_STD)]
    mnames = [c for c in rest if not c.startswith(_STD)]
    r = len(mnames)
    if r == 0:
        raise DataFileError(path, f"line {ln}", "no mode columns in the header")
    if rest[:r] != mnames or (stds and stds != [_STD + n for n in mnames]):
        raise DataFileError(path, f"line {ln}", "header must list the modes, then (optionally) 'std:<mode>' for "
                            f"every mode in the same order; got {rest}")
    return mnames, bool(stds), 2 + r * (2 if stds else 1)


def _number(path: str, ln: int, cell: str, what: str, nonnegative: bool = False) -> float:
    try:
        v = float(cell)
    except ValueError as e:
        raise DataFileError(path, f"line {ln}", f"{what} {cell!r} is not a number") from e
    if not np.isfinite(v):
        raise DataFileError(path, f"line {ln}", f"{what} {cell!r} is not finite")
    if nonnegative and v < 0:
        raise DataFileError(path, f"line {ln}", f"{what} {cell!r} is negative")
    return v


def _dof(path: str, ln: int, row: list):
    """The DOF of a data row, ``(node, name)`` or an int index, and the sign of its direction.

    A dof cell naming a signed axis as test software writes it (``+Z``, ``-Y``, ``RX-``, or an
    upper-case ``X``) becomes ``ux`` ... ``rz``; a negative one has sign -1 (its row is negated).
    """
    if row[0] == "":
        try:
            i = int(row[1])
        except ValueError as e:
            raise DataFileError(path, f"line {ln}", "with an empty node cell the dof cell must be an int index, "
                                f"got {row[1]!r}") from e
        if i < 0:
            raise DataFileError(path, f"line {ln}", f"DOF index {i} is negative")
        return i, 1
    try:
        node = int(row[0])
    except ValueError as e:
        raise DataFileError(path, f"line {ln}", f"node {row[0]!r} is not an integer (or 'frequency_hz', "
                            "'frequency_std')") from e
    if node < 0:
        raise DataFileError(path, f"line {ln}", f"node {node} is negative")
    if not row[1]:
        raise DataFileError(path, f"line {ln}", f"missing dof name for node {node}")
    d = parse_direction(row[1], bare=False)
    return ((node, row[1]), 1) if d is None else ((node, d[0]), d[1])


def _frequency_row(path, ln, row, r, has_s, store):
    key = row[0]
    if row[1]:
        raise DataFileError(path, f"line {ln}", f"the dof cell of a {key} row must be empty")
    if has_s and any(row[2 + r:]):
        raise DataFileError(path, f"line {ln}", f"std cells of the {key} row must be empty")
    if key in store:
        raise DataFileError(path, f"line {ln}", f"second {key} row (the first is line {store[key][0]})")
    store[key] = (ln, [_number(path, ln, c, key, nonnegative=True) for c in row[2:2 + r]])


def _body(path: str, rows: list, r: int, has_s: bool, ncol: int):
    """Frequencies, frequency std, DOF, shapes and shape std of the rows after the header."""
    freq_rows: dict = {}
    dofs, S, SD, seen, renamed = [], [], [], {}, []
    for ln, row in rows:
        if len(row) != ncol:
            raise DataFileError(path, f"line {ln}", f"{len(row)} cells, the header has {ncol}")
        if row[0] in ("frequency_hz", "frequency_std"):
            _frequency_row(path, ln, row, r, has_s, freq_rows)
            continue
        d, sign = _dof(path, ln, row)
        if d in seen:
            raise DataFileError(path, f"line {ln}", f"DOF {d!r} is listed twice (also on line {seen[d]})")
        seen[d] = ln
        dofs.append(d)
        S.append([sign * _number(path, ln, c, "shape value") + 0.0 for c in row[2:2 + r]])
        if isinstance(d, tuple) and d[1] != row[1]:
            renamed.append((row[1], d[1], sign))
        if has_s:
            SD.append([_number(path, ln, c, "shape std", nonnegative=True) for c in row[2 + r:]])
    return freq_rows, dofs, S, SD, renamed


def _rename_note(renamed) -> tuple:
    if not renamed:
        return ()
    shown = ", ".join(dict.fromkeys(f"{a!r} -> {b}" for a, b, _ in renamed))
    neg = sum(1 for *_, s in renamed if s < 0)
    return (f"dof names of test software read as model DOF: {shown}" +
            (f"; {neg} rows measured along a negative axis are negated" if neg else ""),)


def read_csv(path, modes: Sequence[int] | None = None) -> ModalData:
    """Read modal data from CSV.

    Layout (comma separated; lines starting with ``#`` are comments)::

        node,dof,<mode name 1>,...,<mode name r>[,std:<mode name 1>,...,std:<mode name r>]
        frequency_hz,,f_1,...,f_r
        frequency_std,,s_1,...,s_r                    (optional row)
        <node>,<dof name>,phi_1,...,phi_r[,std_1,...,std_r]   (one row per measured DOF)
        ,<free-DOF index>,phi_1,...                   (DOF given as an int index)

    The header names the modes; ``std:`` columns (all or none, same order as the modes)
    hold shape standard deviations. A dof name written as test software writes a
    direction, with a sign (``+Z``, ``-Y``, ``RX-``) or as an upper-case axis (``X``, ``RZ``),
    is read as ``ux`` ... ``rz``; the row of a negative direction is negated (``data.notes``
    lists the renaming). Frequencies are in Hz. Every row must have the
    header's number of cells; ``std:`` cells of the frequency rows are left empty.
    The text is UTF-8, with or without a byte-order mark (Excel writes one); comment
    lines may hold any bytes (they are not decoded).

    Parameters
    ----------
    path : str or path-like
    modes : sequence of int, optional
        0-based positions of the modes to keep.

    Returns
    -------
    ModalData

    Raises
    ------
    FileNotFoundError
        No such file.
    DataFileError
        (a ValueError) naming the file, the line and the problem: a cell that is not a
        number (or not finite), a wrong number of cells, bytes that are not UTF-8 in a data
        line, a DOF listed twice, a missing ``frequency_hz`` row, ...
    """
    path = existing_file(path, "CSV")
    rows = _cells(path, _data_lines(path))
    if not rows:
        raise DataFileError(path, "", "empty CSV (no header)")
    ln, head = rows[0]
    mnames, has_s, ncol = _header(path, ln, head)
    freq_rows, dofs, S, SD, renamed = _body(path, rows[1:], len(mnames), has_s, ncol)
    if "frequency_hz" not in freq_rows:
        raise DataFileError(path, "", "no frequency_hz row")
    if not S:
        raise DataFileError(path, "", "no measured DOF rows")
    fstd = freq_rows["frequency_std"][1] if "frequency_std" in freq_rows else None
    data = build_modal_data(path, "", frequencies_hz=freq_rows["frequency_hz"][1], shapes=np.array(S), dofs=dofs,
                            shape_std=np.array(SD) if has_s else None, frequency_std=fstd, names=tuple(mnames),
                            notes=_rename_note(renamed))
    if modes is not None:
        data = data.select([int(m) for m in modes])
    return data
