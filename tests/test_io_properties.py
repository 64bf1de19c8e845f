"""Property-based tests of the readers and writers (hypothesis; bounded budget, < 60 s in all).

1. Round trips: random valid ModalData written by write_uff / write_csv / scipy.io.savemat (in
   read_mat's layout) read back exactly (UFF: values with 6 significant digits, what E13.5 stores).
2. Mutations of valid files (byte flips, line deletions / duplications, truncations) end in a
   DataFileError or in a ModalData that is finite and holds as many modes and sensors as the
   mutated file does; never another exception type.
"""
import os
import tempfile
import warnings

import numpy as np
import pytest
import scipy.io as sio
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skfem_update import ModalData
from skfem_update.data.io import (
    DataFileError,
    read_csv,
    read_mat,
    read_uff,
    write_csv,
    write_uff,
)

pytest.importorskip("pyuff")

DIRS = ("ux", "uy", "uz", "rx", "ry", "rz")
BUDGET = settings(max_examples=100, deadline=None, derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def same(a, b):
    def eq(x, y):
        return (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
    return (a.dofs == b.dofs and a.names == b.names and eq(a.frequencies_hz, b.frequencies_hz)
            and eq(a.shapes, b.shapes) and eq(a.shape_std, b.shape_std) and eq(a.frequency_std, b.frequency_std))


def tmpfile(suffix):
    fd, p = tempfile.mkstemp(suffix=suffix)
    os.close(fd)
    return p


# ----------------------------------------------------------------------------------- strategies
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
nonneg = st.floats(min_value=0.0, max_value=1e300, allow_nan=False, width=64)
# what E13.5 stores exactly: d.ddddde+XX (3-digit exponents make fields touch: -1.23456e-100)
six = st.builds(lambda s, m, e: float(f"{s}{m // 100000}.{m % 100000:05d}e{e:+03d}"),
                st.sampled_from(["", "-"]), st.integers(100000, 999999), st.integers(-120, 120))
six_or_zero = st.one_of(six, st.just(0.0))


@st.composite
def modal_data(draw, values=finite, freqs=nonneg, labels_only=False, std=True, names=None, uff_order=False):
    n = draw(st.integers(1, 7))
    r = draw(st.integers(1, 4))
    if uff_order:                                 # nodes in any order, directions ascending within a node
        nodes = draw(st.lists(st.integers(0, 60), min_size=1, max_size=4, unique=True))
        dofs = []
        for nd in nodes:
            dd = draw(st.lists(st.sampled_from(DIRS), min_size=1, max_size=6, unique=True))
            dofs += [(nd, x) for x in sorted(dd, key=DIRS.index)]
        n = len(dofs)
    else:
        label = st.tuples(st.integers(0, 10 ** 6), st.sampled_from(DIRS + ("u", "w", "theta z")))
        dof = label if labels_only else st.one_of(label, st.integers(0, 10 ** 6))
        dofs = draw(st.lists(dof, min_size=n, max_size=n, unique=True))
    S = np.array(draw(st.lists(st.lists(values, min_size=r, max_size=r), min_size=n, max_size=n)), dtype=float)
    for j in range(r):                            # ModalData refuses an identically zero mode
        if not np.any(S[:, j]):
            S[0, j] = 1.0
    f = np.array(draw(st.lists(freqs, min_size=r, max_size=r)))
    kw = {}
    if std and draw(st.booleans()):
        kw["shape_std"] = np.abs(np.array(draw(st.lists(st.lists(nonneg, min_size=r, max_size=r),
                                                        min_size=n, max_size=n))))
        kw["frequency_std"] = np.array(draw(st.lists(nonneg, min_size=r, max_size=r)))
        for j in np.flatnonzero(f > 0):           # ModalData refuses a zero std of a flexible mode
            if not np.any(kw["shape_std"][:, j]):
                kw["shape_std"][0, j] = 1.0
            if kw["frequency_std"][j] == 0:
                kw["frequency_std"][j] = 1.0
    if names is not None and draw(st.booleans()):
        kw["names"] = tuple(draw(st.lists(names, min_size=r, max_size=r)))
    return ModalData(frequencies_hz=f, shapes=S, dofs=dofs, **kw)


csv_text = st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=12)
uff_names = st.text(st.characters(min_codepoint=32, max_codepoint=126), min_size=1, max_size=80).map(str.strip) \
    .filter(bool)


# ---------------------------------------------------------------------------------- round trips
@BUDGET
@given(modal_data(names=csv_text))
def test_csv_round_trip_exact(d):
    p = tmpfile(".csv")
    try:
        try:
            write_csv(p, d)
        except ValueError as e:                   # a name the format cannot hold: refused, not mangled
            assert "would not read back" in str(e) or "cannot be a CSV column" in str(e)
            return
        assert same(read_csv(p), d)
    finally:
        os.remove(p)


@BUDGET
@given(modal_data(values=six_or_zero, freqs=st.one_of(six.map(abs), st.just(0.0)), labels_only=True, std=False,
                  names=uff_names, uff_order=True),
       st.integers(0, 20))
def test_uff_round_trip_exact(d, offset):
    p = tmpfile(".unv")
    try:
        write_uff(p, d, node_offset=offset + 1 if min(n for n, _ in d.dofs) == 0 else offset)
        r = read_uff(p)
        assert same(r, d), (r.dofs, d.dofs)
    finally:
        os.remove(p)


@BUDGET
@given(modal_data(values=finite, std=True), st.booleans(), st.booleans())
def test_mat_round_trip_exact(d, compress, eig):
    idx = np.arange(d.n_measured) * 3 + 1        # 1-based MATLAB indices
    d = ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=(idx - 1).tolist(),
                  shape_std=d.shape_std, frequency_std=d.frequency_std)
    vals = {"freqExp": d.frequencies_hz[None, :], "psiExp_m": d.shapes, "measDOFs": idx[None, :].astype(float)}
    if d.shape_std is not None:
        vals.update(std_psiExp_m=d.shape_std, std_freqExp=d.frequency_std[None, :])
    p = tmpfile(".mat")
    try:
        sio.savemat(p, vals, do_compression=compress)
        assert same(read_mat(p), d)
    finally:
        os.remove(p)


# ------------------------------------------------------------------------------------ mutations
@st.composite
def mutation(draw):
    kind = draw(st.sampled_from(["flip", "delete", "duplicate", "truncate"]))
    return kind, draw(st.floats(0, 1, exclude_max=True)), draw(st.integers(0, 255)), draw(st.integers(1, 3))


def mutate(raw: bytes, m, binary=False):
    kind, where, byte, times = m
    if kind == "truncate":
        return raw[:int(where * len(raw))]
    if kind == "flip":
        b = bytearray(raw)
        for t in range(times):
            b[(int(where * len(b)) + 97 * t) % len(b)] = (byte + 31 * t) % 256
        return bytes(b)
    if binary:
        i = int(where * len(raw))
        n = 4 * times
        return raw[:i] + raw[i + n:] if kind == "delete" else raw[:i] + raw[i:i + n] + raw[i:]
    lines = raw.split(b"\n")
    i = int(where * len(lines))
    lines = lines[:i] + lines[i + 1:] if kind == "delete" else lines[:i + 1] + lines[i:]
    return b"\n".join(lines)


def read_mutated(reader, raw, suffix):
    """The reader's result on ``raw``: a ModalData, or None for a DataFileError (anything else propagates)."""
    p = tmpfile(suffix)
    try:
        with open(p, "wb") as fh:
            fh.write(raw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            try:
                return reader(p)
            except DataFileError as e:
                assert e.path == p and str(e).startswith(p)
                return None
    finally:
        os.remove(p)


def uff_modes_held(raw: bytes) -> int:
    """Datasets 55 of mode shapes (a record 6 of another analysis or layout is skipped by the reader)."""
    L = raw.decode("latin-1").split("\n")
    n = 0
    for i in range(1, len(L)):
        if L[i].rstrip("\r").strip() == "55" and L[i - 1].strip() == "-1":
            try:
                r6 = [int(x) for x in L[i + 6].split()]
            except (ValueError, IndexError):
                r6 = []
            n += not (len(r6) == 6 and (r6[1] not in (2, 3, 7) or r6[4] not in (2, 5) or r6[5] not in (3, 6)))
    return n


def csv_held(raw: bytes):
    raw = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw
    rows = [s for s in raw.split(b"\n") if s.strip() and not s.lstrip().startswith(b"#")]
    body = [r for r in rows[1:] if r.split(b",")[0].strip() not in (b"frequency_hz", b"frequency_std")
            and any(c.strip() for c in r.split(b","))]
    return len([c for c in rows[0].split(b",")[2:] if not c.strip().startswith(b"std:")]), len(body)


def check_sane(r):
    assert np.all(np.isfinite(r.shapes)) and np.all(np.isfinite(r.frequencies_hz))
    assert r.shapes.shape == (len(r.dofs), r.n_modes)


@BUDGET
@given(modal_data(values=six_or_zero, freqs=six.map(abs), labels_only=True, std=False, uff_order=True), mutation())
def test_uff_mutations(d, m):
    p = tmpfile(".unv")
    try:
        raw = open(write_uff(p, d), "rb").read()
    finally:
        os.remove(p)
    bad = mutate(raw, m)
    r = read_mutated(read_uff, bad, ".unv")
    if r is not None:
        check_sane(r)
        assert r.n_modes == uff_modes_held(bad)   # no mode dropped or invented
        nodes = {n for n, _ in d.dofs}
        if m[0] != "flip":                        # only a flipped byte can change what is measured
            assert r.n_measured == d.n_measured and {n for n, _ in r.dofs} == nodes


@BUDGET
@given(modal_data(names=csv_text.filter(lambda s: s == s.strip() and not s.startswith("std:")
                                        and s not in ("node", "dof") and not any(c in s for c in "\r\n\x00"))),
       mutation())
def test_csv_mutations(d, m):
    p = tmpfile(".csv")
    try:
        raw = open(write_csv(p, d), "rb").read()
    except ValueError:
        os.remove(p)
        return
    os.remove(p)
    bad = mutate(raw, m)
    r = read_mutated(read_csv, bad, ".csv")
    if r is not None:
        check_sane(r)
        assert (r.n_modes, r.n_measured) == csv_held(bad)


@BUDGET
@given(modal_data(values=finite, std=False), st.booleans(), mutation())
def test_mat_mutations(d, compress, m):
    idx = np.arange(d.n_measured) + 1
    p = tmpfile(".mat")
    try:
        sio.savemat(p, {"freqExp": d.frequencies_hz[None, :], "psiExp_m": d.shapes, "measDOFs": idx[None, :]},
                    do_compression=compress)
        raw = open(p, "rb").read()
    finally:
        os.remove(p)
    r = read_mutated(read_mat, mutate(raw, m, binary=True), ".mat")
    if r is not None:
        check_sane(r)
        assert (r.n_modes, r.n_measured) == (d.n_modes, d.n_measured)
