"""The mode-shape records of a universal file, in one form for datasets 55 and 2414, and what was skipped.

A file may hold any mix of datasets. The mode shapes are taken from the ASCII datasets 55
(data at nodes) or 2414 (analysis data at nodes) of a modal analysis (types 2, 3, 7) with 3
or 6 values per node; node coordinates from 15 and 2411. Everything else (functions at a
DOF 58 / 58b, static or frequency-response results, element data, binary datasets, ...)
is skipped, and each skipped dataset is reported with its number, lines and the reason.
"""
from __future__ import annotations

import numpy as np

from ...errors import DataFileError
from .uff_2414 import ANALYSIS_TYPES, header2414, not_a_shape2414, parse_record2414
from .uff_parse import Block, header55, parse_record55

__all__ = ["DATASET_NAMES", "SUPPORTED", "check_records", "collect_modes", "skipped_notes"]

DATASET_NAMES = {15: "nodes", 18: "coordinate systems", 55: "data at nodes", 58: "function at a DOF: FRF, time or "
                 "spectrum data", 82: "trace lines", 151: "header", 164: "units", 780: "elements", 781: "nodes",
                 1858: "dataset 58 qualifiers", 2400: "model header", 2411: "nodes", 2412: "elements",
                 2414: "analysis data", 2420: "coordinate systems", 2429: "groups", 2430: "groups", 2435: "groups",
                 2467: "groups", 2477: "groups"}
#: geometry and bookkeeping: reported in ``data.notes`` only; other skipped datasets are warned about too
_QUIET = {18, 82, 151, 164, 780, 781, 1858, 2400, 2412, 2420, 2429, 2430, 2435, 2467, 2477}
_NONE = "holds no mode shapes"
SUPPORTED = ("mode shapes are read from ASCII datasets 55 (data at nodes) and 2414 (analysis data at nodes) of "
             "analysis type 2 (normal modes), 3 or 7 (complex modes) with 3 or 6 values per node; node coordinates "
             "from datasets 15 and 2411")


def _name(b: Block) -> str:
    return f"dataset {b.type}{'b' if b.binary else ''} ({DATASET_NAMES.get(b.type, 'not a dataset read here')})"


def _from55(path, b: Block):
    """The normalized mode record of a dataset 55, or the reason it holds no mode shape."""
    ids, r6, iv, rv, _ = header55(path, b)
    at, dt, npn = r6[1], r6[4], r6[5]
    if at not in (2, 3, 7):
        return f"analysis type {at} ({ANALYSIS_TYPES.get(at, 'not defined')}), not modes (2, 3 or 7)"
    if dt not in (2, 5) or npn not in (3, 6):
        return f"data type {dt} with {npn} values per node, not real (2) or complex (5) with 3 or 6 values"
    if len(iv) < 2 or len(rv) < (1 if at == 2 else 2):
        raise DataFileError(path, b.where, "records 7-8 lack the load case, mode number or frequency / eigenvalue")
    r = parse_record55(path, b)
    out = {"block": b, "dataset": 55, "analysis_type": at, "nodes": r["nodes"], "values": r["values"],
           "n_per_node": npn, "complex": dt == 5, "ids": ids, "name": ids[0], "mode_n": int(iv[1]),
           "key": (int(iv[0]), int(iv[1])), "key_text": f"mode {iv[1]} of load case {iv[0]}", "freq": None,
           "damping": None, "eig": None, "modal_a": None, "modal_b": None, "eigenvalue": None}
    if at == 2:
        out.update(freq=rv[0], damping=rv[2] if len(rv) > 2 else None)
    else:
        out["eig"] = complex(rv[0], rv[1])
        if len(rv) >= 4:
            out["modal_a"] = complex(rv[2], rv[3])
        if len(rv) >= 6:
            out["modal_b"] = complex(rv[4], rv[5])
    return out


def _from2414(path, b: Block):
    """The normalized mode record of a dataset 2414, or the reason it holds no mode shape."""
    h = header2414(path, b)
    why = not_a_shape2414(h)
    if why is not None:
        return why
    r = parse_record2414(path, b, h)
    r10, r12, r13, at = h["r10"], h["r12"], h["r13"], h["analysis_type"]
    out = {"block": b, "dataset": 2414, "analysis_type": at, "nodes": r["nodes"], "values": r["values"],
           "n_per_node": h["n_per_node"], "complex": h["data_type"] in (5, 6), "ids": h["ids"], "name": h["name"],
           "mode_n": int(r10[5]), "key": tuple(int(x) for x in r10[:6]),
           "key_text": f"mode {r10[5]} of design set {r10[0]}, solution set {r10[2]}", "freq": None, "damping": None,
           "eig": None, "modal_a": None, "modal_b": None, "eigenvalue": None}
    if at == 2:
        out.update(freq=r12[1], eigenvalue=r12[2], damping=r12[4])
    else:
        out["eig"] = complex(r13[0], r13[1])
        if at == 3:
            out.update(modal_a=complex(r13[2], r13[3]), modal_b=complex(r13[4], r13[5]))
    return out


def _parse_all(path, blocks):
    """Mode records by dataset, and (block, reason) of every dataset that holds none."""
    recs, skipped = {55: [], 2414: []}, []
    for b in blocks:
        if b.binary:
            skipped.append((b, "binary; mode shapes are read from ASCII datasets 55 and 2414 only" if b.type in
                            (55, 2414) else f"binary, and it {_NONE}"))
        elif b.type in (15, 2411):
            continue
        elif b.type in (55, 2414):
            r = (_from55 if b.type == 55 else _from2414)(path, b)
            (skipped.append((b, r)) if isinstance(r, str) else recs[b.type].append(r))
        else:
            skipped.append((b, _NONE))
    return recs, skipped


def collect_modes(path: str, blocks: list, dataset: int | None = None) -> tuple:
    """The mode records of one dataset type and the datasets skipped.

    Parameters
    ----------
    path : str
    blocks : list of Block
    dataset : {55, 2414}, optional
        Which dataset holds the modes to read; default 55 if the file has usable ones,
        else 2414.

    Returns
    -------
    (records, skipped, dataset)
        ``records``: normalized dicts in file order; ``skipped``: ``(Block, reason)``.
    """
    if dataset not in (None, 55, 2414):
        raise ValueError(f"dataset must be 55, 2414 or None (the file's), got {dataset!r}")
    recs, skipped = _parse_all(path, blocks)
    use = dataset if dataset is not None else (55 if recs[55] else 2414)
    other = 2414 if use == 55 else 55
    for r in recs[other]:
        why = f"mode shapes not read: dataset {use} holds the ones read (pass dataset={other} to read these)"
        skipped.append((r["block"], why))
    skipped.sort(key=lambda t: t[0].first)
    if not recs[use]:
        nodes = [(b, _NONE) for b in blocks if b.type in (15, 2411) and not b.binary]
        every = sorted(skipped + nodes, key=lambda t: t[0].first)
        held = "; ".join(skipped_notes(every, short=True)[0])
        raise DataFileError(path, "", f"no mode shapes{f' in dataset {dataset}' if dataset else ''}: "
                            f"{SUPPORTED}. The file holds {held or 'no datasets'}")
    return recs[use], skipped, use


def _layout(r) -> str:
    return f"{r['n_per_node']} {'complex' if r['complex'] else 'real'} values per node"


def check_records(path: str, recs: list) -> None:
    """One node set and one layout for all records, no node twice in a record, no mode held twice."""
    for k, r in enumerate(recs):
        vals, cnt = np.unique(r["nodes"], return_counts=True)
        if np.any(cnt > 1):
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"lists nodes {vals[cnt > 1].tolist()} "
                                "more than once")
    first = recs[0]
    for k, r in enumerate(recs[1:], 1):
        a, b = set(first["nodes"].tolist()), set(r["nodes"].tolist())
        if a != b:
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"has nodes {sorted(b)[:20]} but mode "
                                f"record 0 ({first['block'].where}) has {sorted(a)[:20]}: missing "
                                f"{sorted(a - b)[:20]}, extra {sorted(b - a)[:20]}")
        if r["n_per_node"] != first["n_per_node"] or r["complex"] != first["complex"]:
            raise DataFileError(path, f"mode record {k} ({r['block'].where})", f"holds {_layout(r)}, mode record 0 "
                                f"holds {_layout(first)}")
    seen = {}
    for k, r in enumerate(recs):
        if r["key"] in seen:
            j = seen[r["key"]]
            raise DataFileError(path, f"mode records {j} and {k} ({recs[j]['block'].where} and {r['block'].where})",
                                f"both hold {r['key_text']} (a duplicated record?)")
        seen[r["key"]] = k


def _ranges(blocks, most: int = 4) -> str:
    shown = ", ".join(f"{b.first}-{b.last}" for b in blocks[:most])
    return shown + (f", ... ({len(blocks)} datasets)" if len(blocks) > most else "")


def skipped_notes(skipped: list, short: bool = False) -> tuple:
    """(notes, warning text or None) of the skipped datasets, grouped by kind and reason.

    Geometry and bookkeeping datasets (coordinate systems, elements, trace lines, header,
    units, groups) go to the notes only; a skipped dataset that holds data is warned about.
    """
    groups: dict = {}
    for b, why in skipped:
        groups.setdefault((_name(b), why, b.type in _QUIET and not b.binary), []).append(b)
    notes, loud = [], []
    for (name, why, quiet), bl in groups.items():
        where = f"{name} at lines {_ranges(bl)}"
        notes.append((where + ("" if why == _NONE else f": {why}")) if short else f"{where}: skipped ({why})")
        if not quiet:
            loud.append(f"{where} ({why})")
    return notes, ("; ".join(loud) if loud else None)
