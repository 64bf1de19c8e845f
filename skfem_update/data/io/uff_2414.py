"""A strict parser of dataset 2414 (analysis data: NX / Simcenter, I-DEAS, Permas results).

Records 1-13 (label, name, dataset location, 5 ID lines, record 9 with the analysis, result
and data types, the analysis-specific integers of records 10-11 and reals of records 12-13)
are read for every dataset 2414; the data at nodes (records 14-15) only for the ones that
hold mode shapes. Every line of those is accounted for, as in
:mod:`~skfem_update.data.io.uff_parse`: a node with too few or too many values, a value that is
not a finite number, a missing line, end in a :class:`~skfem_update.data.io.DataFileError`
naming the line.
"""
from __future__ import annotations

import numpy as np

from ...errors import DataFileError
from .uff_parse import Block, float_field, ints, reals

__all__ = ["ANALYSIS_TYPES", "header2414", "not_a_shape2414", "parse_record2414"]

#: analysis types of datasets 55 and 2414 (record 6 / record 9, field 2)
ANALYSIS_TYPES = {0: "unknown", 1: "static", 2: "normal mode", 3: "complex eigenvalue first order", 4: "transient",
                  5: "frequency response", 6: "buckling", 7: "complex eigenvalue second order", 9: "static non-linear"}
_LOCATIONS = {1: "data at nodes", 2: "data on elements", 3: "data at nodes on elements", 5: "data at points"}
_RESULTS = {1: "general", 2: "stress", 3: "strain", 4: "element force", 5: "temperature", 6: "heat flux",
            7: "strain energy", 8: "displacement", 9: "reaction force", 10: "kinetic energy", 11: "velocity",
            12: "acceleration", 13: "strain energy density", 14: "kinetic energy density", 15: "hydro-static pressure",
            16: "heat gradient", 94: "unknown scalar", 95: "unknown 3DOF vector", 96: "unknown 6DOF vector",
            301: "sound pressure", 302: "sound power", 303: "sound intensity"}
#: result types read as mode shapes: displacement, velocity, acceleration, unknown 3/6-DOF vectors
SHAPE_RESULTS = (8, 11, 12, 95, 96)
_DATA_TYPES = {1: "integer", 2: "real single precision", 4: "real double precision", 5: "complex single precision",
               6: "complex double precision"}


def header2414(path: str, block: Block) -> dict:
    """Records 1-13 of a dataset 2414 as a dict.

    Keys: ``label``, ``name``, ``location``, ``ids`` (5 ID lines), ``model_type``,
    ``analysis_type``, ``data_ch``, ``result_type``, ``data_type``, ``n_per_node``
    (NVALDC), ``r10``, ``r11`` (integers), ``r12``, ``r13`` (6 reals each).
    """
    L, b = block.lines, block.body_first
    if len(L) < 13:
        raise DataFileError(path, block.where, f"the header needs 13 lines (records 1-13), the dataset has {len(L)} "
                            "lines")
    label = ints(path, L[0], 1, b, "record 1 (analysis dataset label)")[0]
    loc = ints(path, L[2], 1, b + 2, "record 3 (dataset location)")[0]
    r9 = ints(path, L[8], 6, b + 8, "record 9 (model type, analysis type, data characteristic, result type, data "
              "type, number of values)")
    r10 = ints(path, L[9], None, b + 9, "record 10 (integer analysis data 1-8)")
    r11 = ints(path, L[10], None, b + 10, "record 11 (integer analysis data 9-10)")
    if not 1 <= len(r10) <= 8 or len(r11) > 8:
        raise DataFileError(path, f"line {b + 9}", f"records 10-11 hold up to 8 integers each, got {len(r10)} and "
                            f"{len(r11)}")
    r12 = reals(path, L[11], 6, b + 11, "record 12 (real analysis data 1-6)")
    r13 = reals(path, L[12], 6, b + 12, "record 13 (real analysis data 7-12)")
    keys = ("model_type", "analysis_type", "data_ch", "result_type", "data_type", "n_per_node")
    return {"label": label, "name": L[1].strip(), "location": loc, "ids": tuple(s.strip() for s in L[3:8]),
            **dict(zip(keys, r9)), "r10": r10 + [0] * (8 - len(r10)), "r11": r11, "r12": r12, "r13": r13}


def not_a_shape2414(h: dict) -> str | None:
    """Why the dataset 2414 with header ``h`` holds no mode shape at nodes (None when it does)."""
    at, rt, dt, loc, n = h["analysis_type"], h["result_type"], h["data_type"], h["location"], h["n_per_node"]
    if at not in (2, 3, 7):
        return f"analysis type {at} ({ANALYSIS_TYPES.get(at, 'not defined')}), not modes (2, 3 or 7)"
    if loc != 1:
        return f"dataset location {loc} ({_LOCATIONS.get(loc, 'not defined')}), not data at nodes (1)"
    if rt not in SHAPE_RESULTS:
        return (f"result type {rt} ({_RESULTS.get(rt, 'user defined' if rt > 1000 else 'not defined')}), not a "
                "displacement, velocity or acceleration shape")
    if dt not in (2, 4, 5, 6):
        return f"data type {dt} ({_DATA_TYPES.get(dt, 'not defined')}), not real or complex floating point"
    if n not in (3, 6):
        return f"{n} values per node, not 3 (translations) or 6 (translations and rotations)"
    return None


def _is_label(line: str) -> bool:
    parts = line.split()
    return len(parts) == 1 and parts[0].lstrip("+-").isdigit()


def _value_line(path, line: str, ln: int, what: str) -> list:
    """The numbers of one value line: blank separated, or touching fields of width 13 or 25."""
    parts = line.split()
    try:
        return [float_field(p) for p in parts]
    except ValueError as e:
        err = e
    width = len(line.rstrip())
    for w in (13, 25):
        if width and width % w == 0:
            try:
                return [float_field(line[i:i + w]) for i in range(0, width, w)]
            except ValueError:
                continue
    if "finite" in str(err):
        raise DataFileError(path, f"line {ln}", f"{what}: {err}")
    raise DataFileError(path, f"line {ln}", f"{what}: {line.strip()[:60]!r} holds a field that is not a number")


def _regular(L, nv: int, per: int):
    """Nodes and values of data lines in which every node takes ``per`` lines (a label line, then values
    whose blank-separated numbers add up to ``nv``); None when they do not, or hold anything else."""
    body = L[13:]
    if per < 2 or not body or len(body) % per:
        return None
    try:
        nodes = np.array([int(s) for s in body[0::per]], dtype=np.int64)
        rows = [body[q::per] for q in range(1, per)]
        counts = np.array([[len(s.split()) for s in r] for r in rows]).sum(axis=0)
        text = " ".join(" ".join(r) for r in zip(*rows))
        V = np.array(text.replace("D", "E").replace("d", "e").split(), dtype=float)
    except ValueError:
        return None
    if np.any(counts != nv) or V.size != nodes.size * nv or not np.all(np.isfinite(V)):
        return None
    if any(_is_label(s) for r in rows for s in r):
        return None
    return nodes, V.reshape(nodes.size, nv)


def parse_record2414(path: str, block: Block, h: dict) -> dict:
    """Nodes and values of a dataset 2414 of mode shapes at nodes (``not_a_shape2414(h)`` is None).

    Returns ``h`` completed with ``nodes`` (int array) and ``values`` (``(n_nodes,
    n_per_node)``, complex for data types 5 and 6). Data in which every node takes the
    same number of lines are read in one pass; anything else line by line, which names
    the line of a problem.
    """
    cplx = h["data_type"] in (5, 6)
    nv = h["n_per_node"] * (2 if cplx else 1)
    L, b = block.lines, block.body_first
    per = next((q for q in range(1, min(len(L) - 13, nv + 2)) if _is_label(L[13 + q])), len(L) - 13)
    fast = _regular(L, nv, per)
    if fast is not None:
        V = fast[1][:, 0::2] + 1j * fast[1][:, 1::2] if cplx else fast[1]
        return {**h, "nodes": fast[0], "values": V}
    nodes, values, k = [], [], 13
    while k < len(L):
        if not L[k].strip():
            raise DataFileError(path, f"line {b + k}", f"blank line inside {block.where}")
        lab = ints(path, L[k], 1, b + k, "node label (record 14)")[0]
        row, k0 = [], k
        k += 1
        while len(row) < nv and k < len(L) and not _is_label(L[k]):
            row += _value_line(path, L[k], b + k, f"values of node {lab}")
            k += 1
        if len(row) != nv:
            raise DataFileError(path, f"line {b + k0}", f"node {lab} has {len(row)} values, {block.where} holds "
                                f"{nv} per node ({h['n_per_node']} {'complex ' if cplx else ''}components): a "
                                "line was deleted, added or cut")
        nodes.append(lab)
        values.append(row)
    if not nodes:
        raise DataFileError(path, block.where, "holds no node data (records 14-15)")
    V = np.asarray(values, dtype=float)
    if cplx:
        V = V[:, 0::2] + 1j * V[:, 1::2]
    return {**h, "nodes": np.asarray(nodes, dtype=np.int64), "values": V}
