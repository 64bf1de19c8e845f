"""Coordinate systems of dataset 18, and the dataset 15 node coordinates given in them.

Dataset 15 gives each node's coordinates in its *definition* coordinate system (field 2);
dataset 18 defines such systems by an origin, a point on the +x axis and a point in the +xz
plane, all in a reference system (0: global). Test software writes components with their
own systems this way (LMS Test.Lab). Dataset 2411 coordinates are in the part (global)
system already, and the shape components of datasets 55 and 2414 are global vectors (the
formats' "global translation vector"): only dataset 15 coordinates are transformed.
"""
from __future__ import annotations

import numpy as np

from ...errors import DataFileError
from .uff_parse import Block, ints, reals

__all__ = ["global_coordinates", "parse_systems18"]

_TYPES = {0: "cartesian", 1: "cylindrical", 2: "spherical"}


def parse_systems18(path: str, block: Block) -> dict:
    """``{number: {"type", "ref", "points" (3, 3): origin, +x point, +xz point, "line"}}`` of a dataset 18."""
    L, b = block.lines, block.body_first
    if len(L) % 4:
        raise DataFileError(path, block.where, f"dataset 18 holds four lines per coordinate system; it has {len(L)} "
                            "lines (a line was deleted or added)")
    out = {}
    for k in range(0, len(L), 4):
        r1 = ints(path, L[k], 5, b + k, "record 1 (system number, type, reference system, colour, method)")
        p = reals(path, L[k + 2], 6, b + k + 2, "record 3 (origin and +x axis point)") + \
            reals(path, L[k + 3], 3, b + k + 3, "record 3 (+xz plane point)")
        out[r1[0]] = {"type": r1[1], "ref": r1[2], "points": np.reshape(p, (3, 3)), "line": b + k}
    return out


def _axes(path, num, s):
    """Rows = the system's x, y, z axes in its reference system, from its three definition points."""
    o, px, pxz = s["points"]
    ex = px - o
    v = pxz - o
    ez = v - (v @ ex) / (ex @ ex) * ex if ex @ ex > 0 else v
    if np.linalg.norm(ex) == 0 or np.linalg.norm(ez) == 0:
        raise DataFileError(path, f"line {s['line']}", f"coordinate system {num}: its origin, +x point and +xz "
                            "point do not define axes (coincident or collinear points)")
    ex, ez = ex / np.linalg.norm(ex), ez / np.linalg.norm(ez)
    return np.vstack([ex, np.cross(ez, ex), ez]), o


def _frame(path, num, systems, depth=0):
    """(rows = axes in global, origin in global) of system ``num`` (0: global)."""
    if num == 0:
        return np.eye(3), np.zeros(3)
    s = systems[num]
    if s["type"] != 0:
        kind = _TYPES.get(s["type"], f"of type {s['type']}")
        raise DataFileError(path, f"line {s['line']}", f"coordinate system {num} is {kind}; node coordinates are "
                            "read in cartesian systems only")
    if depth > len(systems) or (s["ref"] != 0 and s["ref"] not in systems):
        raise DataFileError(path, f"line {s['line']}", f"coordinate system {num} refers to system {s['ref']}, "
                            "which is not defined (or the references form a loop)")
    R, o = _axes(path, num, s)
    Rr, orr = _frame(path, s["ref"], systems, depth + 1)
    return R @ Rr, orr + o @ Rr


def global_coordinates(path: str, nodes15: list, systems: dict) -> tuple:
    """``[(label, xyz, line), ...]`` in global coordinates of dataset 15 nodes ``[(label, xyz, line, def_cs)]``,
    and notes on what was done.

    A node in a system the file defines (dataset 18) is transformed; a node in an undefined
    system other than 0 is read as global and said in a note (write_uff and pyuff write 1
    without defining it).
    """
    out, moved, unknown = [], set(), set()
    for lab, xyz, ln, cs in nodes15:
        x = np.asarray(xyz, dtype=float)
        if cs != 0 and cs in systems:
            R, o = _frame(path, cs, systems)
            x = o + x @ R
            moved.add(cs)
        elif cs != 0:
            unknown.add(cs)
        out.append((lab, tuple(float(v) for v in x), ln))
    notes = []
    if moved:
        notes.append(f"dataset 15 node coordinates given in coordinate systems {sorted(moved)[:10]} (dataset 18) "
                     "transformed to global")
    if unknown:
        notes.append(f"dataset 15 nodes refer to coordinate systems {sorted(unknown)[:10]} that the file does not "
                     "define: their coordinates are read as global")
    return out, notes
