"""A strict parser of universal files: datasets delimited, and datasets 15, 2411 and 55 parsed.

Every line of a dataset that is read is accounted for: a missing ``    -1`` delimiter, a
truncated or shortened record, a value that is not a number or not finite, a node line
where values are expected (or the reverse) ends in a :class:`~skfem_update.data.io.DataFileError`
naming the line. Other dataset types are delimited but not parsed (their type and lines
are reported); binary datasets (``58b``) are skipped by the byte count of their type
line. Dataset 2414 is parsed in :mod:`~skfem_update.data.io.uff_2414`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import DataFileError

__all__ = ["Block", "float_field", "header55", "ints", "parse_nodes", "parse_record55", "read_blocks", "reals"]

_W = 13          # E13.5 field width of dataset 55 (and record 8)


@dataclass(frozen=True)
class Block:
    """One dataset: its type, the line numbers of its two delimiters and its body lines.

    A binary dataset (``58b``: a type line ending in ``b``) keeps only its ASCII header
    lines in ``lines``; its binary data are skipped by the byte count of its type line.
    """

    type: int
    first: int            # 1-based line of the opening "    -1"
    last: int             # 1-based line of the closing "    -1"
    lines: tuple          # body lines (after the type line); the ASCII header of a binary dataset
    binary: bool = False

    @property
    def body_first(self) -> int:
        """1-based line number of ``lines[0]``."""
        return self.first + 2

    @property
    def where(self) -> str:
        return f"dataset {self.type} (lines {self.first}-{self.last})"


def _is_delimiter(line: str) -> bool:
    return line.strip() == "-1" and len(line.rstrip()) <= 6


def _type_line(path, t: str, ln: int):
    """(dataset number, binary header fields or None) of the type line ``t`` (line ``ln``)."""
    if not t.strip():
        raise DataFileError(path, f"line {ln}", "a dataset delimiter '    -1' must be followed by the dataset number")
    if _is_delimiter(t):
        raise DataFileError(path, f"line {ln}", "two '    -1' delimiters in a row: an empty dataset, or a "
                            "delimiter was duplicated")
    try:
        typ = int(t[:6])
    except ValueError as e:
        raise DataFileError(path, f"line {ln}", f"dataset number {t[:6].strip()!r} is not an integer") from e
    if typ <= 0:
        raise DataFileError(path, f"line {ln}", f"dataset number {typ} is not positive")
    rest = t[6:].strip()
    if rest[:1].lower() == "b":
        try:
            fields = [int(x) for x in rest[1:].split()]
            if len(fields) < 4 or fields[2] < 0 or fields[3] < 0:
                raise ValueError("too few fields")
        except ValueError as e:
            raise DataFileError(path, f"line {ln}", f"binary dataset {typ}: the type line must give the byte "
                                "order, number format, number of ASCII header lines and number of bytes "
                                f"(got {rest[:60]!r})") from e
        return typ, fields
    if rest and typ in (15, 55, 2411, 2414):
        raise DataFileError(path, f"line {ln}", f"unexpected text {rest[:20]!r} after the dataset number {typ}")
    return typ, None


class _Text:
    """The bytes of a file read line by line, with 1-based line numbers (CR LF or LF endings)."""

    def __init__(self, raw: bytes):
        self.raw, self.pos, self.ln = raw, 0, 1

    def more(self) -> bool:
        return self.pos < len(self.raw)

    def line(self) -> str:
        """The next line (without its ending), decoded; advances past it."""
        j = self.raw.find(b"\n", self.pos)
        end = len(self.raw) if j < 0 else j
        s = self.raw[self.pos:end]
        self.pos = end + 1 if j >= 0 else end
        self.ln += 1 if j >= 0 else 0
        return s[:-1].decode("utf-8", errors="replace") if s.endswith(b"\r") else s.decode("utf-8", errors="replace")

    def skip_bytes(self, n: int) -> None:
        self.ln += self.raw.count(b"\n", self.pos, self.pos + n)
        self.pos += n


def _binary_block(path, text: _Text, typ: int, fields, first: int) -> Block:
    """A binary dataset: its ASCII header lines, the binary data skipped by their byte count."""
    n_lines, n_bytes = fields[2], fields[3]
    head = []
    for _ in range(n_lines):
        if not text.more():
            break
        head.append(text.line())
    if len(head) < n_lines or text.pos + n_bytes > len(text.raw):
        raise DataFileError(path, f"binary dataset {typ} starting at line {first}", f"its type line announces "
                            f"{n_lines} header lines and {n_bytes} bytes of data, the file ends before (truncated)")
    text.skip_bytes(n_bytes)
    while text.more():
        ln = text.ln
        s = text.line()
        if _is_delimiter(s):
            return Block(typ, first, ln, tuple(head), binary=True)
        if s.strip():
            raise DataFileError(path, f"line {ln}", f"binary dataset {typ} starting at line {first}: after its "
                                f"{n_bytes} bytes of data comes {s.strip()[:40]!r}, not the closing '    -1' (the "
                                "byte count of its type line is wrong, or the file is damaged)")
    raise DataFileError(path, f"binary dataset {typ} starting at line {first}", "has no closing '    -1' line "
                        "(the file is truncated or the delimiter was deleted)")


def read_blocks(path: str) -> list:
    """All datasets of a universal file, in file order.

    ASCII datasets keep all their lines; binary ones (type line ``<n>b ...``, as dataset
    58b) keep their ASCII header, their data are skipped by the byte count the type
    line gives.

    Parameters
    ----------
    path : str

    Returns
    -------
    list of Block

    Raises
    ------
    DataFileError
        Text outside a dataset, a dataset without its closing delimiter, a bad dataset
        number, a binary dataset whose byte count does not end at a delimiter.
    """
    with open(path, "rb") as fh:
        text = _Text(fh.read())
    blocks = []
    while text.more():
        ln = text.ln
        s = text.line()
        if not s.strip():
            continue
        if not _is_delimiter(s):
            raise DataFileError(path, f"line {ln}", f"text outside a dataset: {s[:40]!r} (a dataset "
                                "starts with a line '    -1')")
        tl = text.ln
        typ, binary = _type_line(path, text.line() if text.more() else "", tl)
        if binary is not None:
            blocks.append(_binary_block(path, text, typ, binary, ln))
            continue
        body = []
        while True:
            if not text.more():
                raise DataFileError(path, f"dataset {typ} starting at line {ln}", "has no closing '    -1' line "
                                    "(the file is truncated or the delimiter was deleted)")
            k = text.ln
            s = text.line()
            if _is_delimiter(s):
                blocks.append(Block(typ, ln, k, tuple(body)))
                break
            body.append(s)
    return blocks


# --------------------------------------------------------------------------------- fields
def float_field(s: str) -> float:
    """A finite real from a text field (Fortran ``D`` exponents accepted); ValueError otherwise."""
    try:
        v = float(s)
    except ValueError:
        v = float(s.strip().replace("D", "E").replace("d", "e"))
    if not math.isfinite(v):
        raise ValueError(f"{s.strip()!r} is not finite")
    return v


def reals(path, line: str, k: int, ln: int, what: str, width: int | None = _W) -> list:
    """``k`` finite reals of a fixed-width (E13.5) line, or exactly ``k`` blank-separated ones.

    ``width=None``: blank-separated only.
    """
    try:
        if width is None:
            raise ValueError("no fixed width")
        fields = [line[width * i:width * (i + 1)] for i in range(k)]
        if line[width * k:].strip() or any(not f.strip() for f in fields):
            raise ValueError("field layout")
        return [float_field(f) for f in fields]
    except ValueError:
        pass
    parts = line.split()
    if len(parts) != k:
        raise DataFileError(path, f"line {ln}", f"{what}: expected {k} numbers, found {len(parts)} fields "
                            f"in {line.strip()[:60]!r}")
    try:
        return [float_field(p) for p in parts]
    except ValueError as e:
        raise DataFileError(path, f"line {ln}", f"{what}: {e}" if "finite" in str(e) else
                            f"{what}: {line.strip()[:60]!r} holds a field that is not a number") from e


def ints(path, line: str, k: int | None, ln: int, what: str) -> list:
    """Blank-separated integers of a line (exactly ``k`` of them unless None)."""
    parts = line.split()
    if k is not None and len(parts) != k:
        raise DataFileError(path, f"line {ln}", f"{what}: expected {k} integers, found {len(parts)} fields in "
                            f"{line.strip()[:60]!r}")
    try:
        return [int(p) for p in parts]
    except ValueError as e:
        raise DataFileError(path, f"line {ln}", f"{what}: {line.strip()[:60]!r} holds a field that is not an "
                            "integer") from e


# --------------------------------------------------------------------------- datasets 15/2411
def _nodes15(path, block: Block) -> list:
    out = []
    for k, line in enumerate(block.lines):
        ln = block.body_first + k
        if not line.strip():
            raise DataFileError(path, f"line {ln}", f"blank line inside {block.where}")
        parts = line.split()
        if len(parts) != 7 and len(line.rstrip()) > 40:     # fixed 4I10, 3E13.5 with touching fields
            parts = [line[10 * i:10 * (i + 1)] for i in range(4)] + [line[40 + 13 * i:53 + 13 * i] for i in range(3)]
        if len(parts) != 7:
            raise DataFileError(path, f"line {ln}", f"a node of dataset 15 needs 7 fields (label, 3 coordinate "
                                f"systems/colour, x, y, z), found {len(parts)}")
        lab, cs = ints(path, " ".join(parts[:4]), 4, ln, "node label and systems")[:2]
        xyz = reals(path, " ".join(parts[4:]), 3, ln, "node coordinates", width=None)
        out.append((lab, tuple(xyz), ln, cs))
    return out


def _nodes2411(path, block: Block) -> list:
    if len(block.lines) % 2:
        raise DataFileError(path, block.where, f"dataset 2411 holds two lines per node; it has {len(block.lines)} "
                            "lines (a line was deleted or added)")
    out = []
    for k in range(0, len(block.lines), 2):
        ln = block.body_first + k
        lab = ints(path, block.lines[k], 4, ln, "node label and systems")[0]
        xyz = reals(path, block.lines[k + 1], 3, ln + 1, "node coordinates", width=25)
        out.append((lab, tuple(xyz), ln, 0))
    return out


def parse_nodes(path: str, block: Block, systems: bool = False) -> list:
    """``[(label, (x, y, z), line), ...]`` of a dataset 15 or 2411, as written.

    With ``systems=True`` each tuple also holds the definition coordinate system of a
    dataset 15 node (field 2; 0 for dataset 2411, whose coordinates are in the part system).
    """
    out = _nodes15(path, block) if block.type == 15 else _nodes2411(path, block)
    for lab, _, ln, _ in out:
        if lab < 0:
            raise DataFileError(path, f"line {ln}", f"node label {lab} is negative")
    return out if systems else [t[:3] for t in out]


# ------------------------------------------------------------------------------- dataset 55
def header55(path: str, block: Block) -> tuple:
    """Records 1-8 of a dataset 55: ID lines, record 6 (6 ints), the analysis-specific integers
    (record 7 after the counts) and reals (record 8), and the index of the first data line."""
    L, b = block.lines, block.body_first
    if len(L) < 8:
        raise DataFileError(path, block.where, f"the header needs 8 lines (5 ID lines, records 6-8), the dataset "
                            f"has {len(L)} lines")
    ids = tuple(L[k].strip() for k in range(5))
    r6 = ints(path, L[5], 6, b + 5, "record 6 (model type, analysis type, data characteristic, specific data "
              "type, data type, values per node)")
    head = ints(path, L[6], None, b + 6, "record 7")
    if len(head) < 2 or head[0] < 0 or head[1] < 0 or head[0] > 100 or head[1] > 100:
        raise DataFileError(path, f"line {b + 6}", "record 7 must start with the numbers of integer and real "
                            f"values, got {L[6].strip()[:40]!r}")
    n_int, n_real = head[:2]
    i7 = -(-(2 + n_int) // 8)
    vals = ints(path, " ".join(L[6:6 + i7]), 2 + n_int, b + 6, "record 7")[2:]
    i8 = max(1, -(-n_real // 6))
    if len(L) < 6 + i7 + i8:
        raise DataFileError(path, block.where, "the header is cut short (record 8 is missing)")
    rv = []
    for k in range(i8):
        m = min(6, n_real - 6 * k)
        rv += reals(path, L[6 + i7 + k], m, b + 6 + i7 + k, "record 8") if m > 0 else []
    return ids, r6, vals, rv, 6 + i7 + i8


def parse_record55(path: str, block: Block) -> dict:
    """A dataset 55 as a dict: ``ids``, ``model_type``, ``analysis_type``, ``data_ch``, ``data_type``,
    ``n_per_node``, ``ints`` (record 7 after the counts), ``reals`` (record 8), ``nodes`` (int
    array) and ``values`` (``(n_nodes, n_per_node)``, complex for data type 5)."""
    ids, r6, iv, rv, start = header55(path, block)
    model_type, analysis_type, data_ch, _, data_type, npn = r6
    b = block.body_first
    if data_type not in (2, 5):
        raise DataFileError(path, f"line {b + 5}", f"data type {data_type} is not real (2) or complex (5) single "
                            "precision")
    if npn not in (3, 6):
        raise DataFileError(path, f"line {b + 5}", f"{npn} values per node; only 3 (translations) or 6 "
                            "(translations and rotations) are read")
    nv = npn * (2 if data_type == 5 else 1)
    per = 1 + -(-nv // 6)
    body = block.lines[start:]
    if len(body) % per:
        raise DataFileError(path, block.where, f"the data hold {len(body)} lines, not a multiple of {per} (a node "
                            "label line and its value lines): a line was deleted, added or cut")
    nodes, values = [], []
    for k in range(0, len(body), per):
        ln = b + start + k
        nodes.append(ints(path, body[k], 1, ln, "node label")[0])
        row = []
        for q in range(per - 1):
            row += reals(path, body[k + 1 + q], min(6, nv - 6 * q), ln + 1 + q, f"values of node {nodes[-1]}")
        values.append(row)
    V = np.asarray(values, dtype=float).reshape(len(nodes), nv)
    if data_type == 5:
        V = V[:, 0::2] + 1j * V[:, 1::2]
    return {"ids": ids, "model_type": model_type, "analysis_type": analysis_type, "data_ch": data_ch,
            "data_type": data_type, "n_per_node": npn, "ints": iv, "reals": rv,
            "nodes": np.asarray(nodes, dtype=np.int64), "values": V, "block": block}
