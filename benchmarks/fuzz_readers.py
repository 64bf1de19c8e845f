"""Fuzz the modal-data readers: mutate files written by the library's own writers, count outcomes.

Run from a checkout's root (its ``skfem_update`` is the one tested)::

    python benchmarks/fuzz_readers.py --n 1000 --seed 0
    python benchmarks/fuzz_readers.py --real --n 600 --seed 0    # the real exports of tests/data

Base files: seeded random ModalData written with ``write_uff`` (with and without a model,
so dataset 15 is exercised too), ``write_csv`` and ``scipy.io.savemat`` in the layout
``read_mat`` expects (``freqExp``, ``psiExp_m``, ``measDOFs``, optional std variables,
compressed or not). Each of N mutated files gets one mutation: byte flips, deletion or
duplication of a line (UFF, CSV) or a byte run (.mat), or truncation.

Outcome classes (first that applies):

* ``rejected (DataFileError)``: the reader raised the io package's ValueError subclass;
* ``rejected (plain ValueError)``: a ValueError that is not that subclass;
* ``valid: same``: equal to the reading of the unmutated file;
* ``valid: different``: a ModalData with finite values and consistent shapes whose mode
  and sensor counts agree with what the mutated file holds (UFF and CSV: an independent
  census of the text; .mat: the clean counts);
* ``garbage``: any other ModalData (NaN, wrong shape, modes or sensors silently dropped
  or invented, or data returned from a file that breaks the format: an unterminated
  dataset, records with different nodes, a mode held twice, a cut record);
* ``wrong exception``: any other exception type;
* ``crash``: the reading process died (e.g. a segmentation fault in compiled code);
* ``hang``: no answer within ``--timeout`` seconds.

Each file is read in a forked child process, so crashes and hangs are counted, not fatal.
"""
from __future__ import annotations

import argparse
import collections
import os
import pickle
import re
import select
import signal
import sys
import tempfile
import time
import warnings

import numpy as np

sys.path.insert(0, os.getcwd())
import skfem_update as su  # noqa: E402
import skfem_update.data.io as sio_  # noqa: E402

OURS = getattr(sio_, "DataFileError", None)
DIRS = ("ux", "uy", "uz", "rx", "ry", "rz")
CLASSES = ["rejected (DataFileError)", "rejected (plain ValueError)", "valid: same", "valid: different", "garbage",
           "wrong exception", "crash", "hang"]


# -------------------------------------------------------------------------------- base files
def six(x):
    return np.array([float(f"{v:.5e}") for v in np.ravel(x)]).reshape(np.shape(x))


def random_data(rng, two_d=False):
    n_nodes = int(rng.integers(1, 6))
    nodes = sorted(rng.choice(np.arange(0, 9), size=n_nodes, replace=False).tolist())
    dofs = []
    for n in nodes:
        pool = ("ux", "uy") if two_d else DIRS[:3] if rng.random() < 0.5 else DIRS
        k = int(rng.integers(1, len(pool) + 1))
        dofs += [(n, d) for d in sorted(rng.choice(pool, size=k, replace=False).tolist(), key=DIRS.index)]
    r = int(rng.integers(1, 5))
    S = six(rng.standard_normal((len(dofs), r)))
    f = np.sort(six(rng.uniform(0.1, 100.0, r)))
    return su.ModalData(frequencies_hz=f, shapes=S, dofs=dofs), nodes


def chain_model(nodes, rng):
    n = max(nodes) + 2
    pts = np.column_stack([np.arange(n, dtype=float), rng.uniform(-1, 1, n).round(3)])
    return su.truss2d(pts, [[i, i + 1] for i in range(n - 1)] or [[0, 0]], E=1.0, A=1.0, rho=1.0)


def make_uff(rng, folder, k):
    with_model = rng.random() < 1 / 3
    d, nodes = random_data(rng, two_d=with_model)
    p = os.path.join(folder, f"base{k}.unv")
    if with_model:
        m = chain_model(nodes, rng)
        sio_.write_uff(p, d, model=m)
        return p, d, (lambda q: sio_.read_uff(q, model=m))
    sio_.write_uff(p, d)
    return p, d, sio_.read_uff


def make_csv(rng, folder, k):
    d, _ = random_data(rng)
    if rng.random() < 0.5:
        d = su.ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.dofs,
                         shape_std=np.abs(d.shapes) * 0.01, frequency_std=d.frequencies_hz * 0.001)
    p = os.path.join(folder, f"base{k}.csv")
    sio_.write_csv(p, d)
    return p, d, sio_.read_csv


def make_mat(rng, folder, k):
    import scipy.io as sio
    d, _ = random_data(rng)
    idx = rng.choice(np.arange(1, 60), size=d.n_measured, replace=False)
    d = su.ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=(idx - 1).tolist())
    vals = {"freqExp": d.frequencies_hz[None, :], "psiExp_m": d.shapes, "measDOFs": idx[None, :].astype(float)}
    if rng.random() < 0.5:
        vals["std_psiExp"] = np.abs(d.shapes) * 0.01
        d = su.ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.dofs, shape_std=vals["std_psiExp"])
    p = os.path.join(folder, f"base{k}.mat")
    sio.savemat(p, vals, do_compression=bool(rng.random() < 0.5))
    return p, d, sio_.read_mat


# ---------------------------------------------------------------------------------- mutations
def mutate(raw: bytes, rng, binary: bool):
    kind = ["flip", "delete", "duplicate", "truncate"][int(rng.integers(4))]
    b = bytearray(raw)
    if kind == "flip":
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        return bytes(b), kind
    if kind == "truncate":
        return bytes(b[:int(rng.integers(0, len(b)))]), kind
    if binary:
        i, n = int(rng.integers(len(b))), int(rng.integers(1, 17))
        chunk = b[i:i + n]
        return (bytes(b[:i] + b[i + n:]) if kind == "delete" else bytes(b[:i] + chunk + b[i:])), kind
    lines = raw.split(b"\n")
    i = int(rng.integers(len(lines)))
    lines = lines[:i] + lines[i + 1:] if kind == "delete" else lines[:i + 1] + lines[i:]
    return b"\n".join(lines), kind


# ----------------------------------------------------------------------------------- censuses
def _nodes_held(body, start, nv):
    """{node: has data} of the node / value line pairs from ``body[start:]``, or None when they break the format."""
    if (len(body) - start) % 2:
        return None
    rec = {}
    for k in range(start, len(body), 2):
        line = body[k + 1].rstrip()
        f = line.split()
        if len(f) != nv and len(line) == 13 * nv:  # E13.5 fields that touch: -1.0E-02-2.0E-02
            f = [line[13 * i:13 * i + 13].strip() for i in range(nv)]
        if len(f) != nv or len(body[k].split()) != 1:
            return None
        v = [float(x.replace("D", "E")) for x in f]
        if not np.all(np.isfinite(v)):
            return None
        rec[int(body[k])] = any(x != 0 or s.startswith("-") for x, s in zip(v, f))
    return rec


def _census55(body):
    """(mode key, nodes) of a dataset 55 body, "skip" for one that holds no mode shape, None when broken."""
    r6 = [int(x) for x in body[5].split()]
    if len(r6) == 6 and (r6[1] not in (2, 3, 7) or r6[4] not in (2, 5) or r6[5] not in (3, 6)):
        return "skip"                             # not a mode shape: skipped and listed by the reader
    mode = int(body[6].split()[3])
    nv = r6[5] * (2 if r6[4] == 5 else 1)
    if len(r6) != 6 or nv > 6:
        return None
    rec = _nodes_held(body, 8, nv)
    return None if rec is None else (mode, rec)


def _census2414(body):
    """The same for a dataset 2414 body (records 1-13, then node / value line pairs)."""
    r9 = [int(x) for x in body[8].split()]
    if len(r9) != 6:
        return None
    loc, (at, rt, dt, n) = int(body[2]), (r9[1], r9[3], r9[4], r9[5])
    if at not in (2, 3, 7) or loc != 1 or rt not in (8, 11, 12, 95, 96) or dt not in (2, 4, 5, 6) or n not in (3, 6):
        return "skip"
    nv = n * (2 if dt in (5, 6) else 1)
    if nv > 6:
        return None
    rec = _nodes_held(body, 13, nv)
    return None if rec is None else (tuple(int(x) for x in body[9].split()[:6]), rec)


_BINARY = re.compile(rb"(?m)^ {0,5}\d{1,6}[bB] +(\d+) +(\d+) +(\d+) +(\d+)[^\n]*\n")


def _without_binary_data(raw: bytes):
    """The text with the data bytes of binary datasets (58b: byte count on the type line) cut out, or None."""
    out, pos = [], 0
    for m in _BINARY.finditer(raw):
        if m.start() < pos:
            return None
        start = m.end()
        for _ in range(int(m.group(3))):              # the ASCII header lines
            j = raw.find(b"\n", start)
            if j < 0:
                return None
            start = j + 1
        end = start + int(m.group(4))
        if end > len(raw):
            return None
        out += [raw[pos:start], b"\n"]
        pos = end
    return b"".join(out) + raw[pos:]


def uff_census(raw: bytes):
    """(modes, nodes with data) held by a UFF text, or None when it breaks the format.

    A mode is a dataset 55 (or, in a file without such, a dataset 2414 with data at nodes)
    of a modal analysis (type 2, 3 or 7), with real or complex data and 3 or 6 values per
    node; other datasets (static or frequency-response results, functions at a DOF,
    binary ones) are skipped by the reader and listed in its notes, so they are not counted.
    """
    raw = _without_binary_data(raw)
    if raw is None:
        return None
    L = [s.rstrip("\r") for s in raw.decode("latin-1").split("\n")]
    delim = [i for i, s in enumerate(L) if s.strip() == "-1"]
    if len(delim) % 2 or any(s.strip() for j, s in enumerate(L) if not any(a <= j <= b for a, b in
                                                                          zip(delim[::2], delim[1::2]))):
        return None
    recs = {"55": [], "2414": []}
    for a, b in zip(delim[::2], delim[1::2]):
        kind = L[a + 1].strip()
        if kind not in recs:
            continue
        try:
            r = (_census55 if kind == "55" else _census2414)(L[a + 2:b])
        except (ValueError, IndexError):
            return None
        if r is None:
            return None
        if r != "skip":
            recs[kind].append(r)
    recs = recs["55"] or recs["2414"]
    if not recs or len({m for m, _ in recs}) != len(recs) or len({frozenset(r) for _, r in recs}) != 1:
        return None
    held = {n for _, r in recs for n, has in r.items() if has}
    return len(recs), len(held)


def csv_census(raw: bytes):
    """(modes, sensor rows) held by a CSV text, or None when it has no header."""
    raw = raw[3:] if raw.startswith(b"\xef\xbb\xbf") else raw
    rows = [s for s in raw.split(b"\n") if s.strip() and not s.lstrip().startswith(b"#")]
    if not rows:
        return None
    head = rows[0].split(b",")
    modes = len([c for c in head[2:] if not c.strip().startswith(b"std:")])
    sensors = len([r for r in rows[1:] if r.split(b",")[0].strip() not in (b"frequency_hz", b"frequency_std")
                   and any(c.strip() for c in r.split(b","))])
    return modes, sensors


# ---------------------------------------------------------------------------------- classify
def same(a, b):
    eq = lambda x, y: (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
    return (a.dofs == b.dofs and a.names == b.names and eq(a.frequencies_hz, b.frequencies_hz)
            and eq(a.shapes, b.shapes) and eq(a.shape_std, b.shape_std) and eq(a.frequency_std, b.frequency_std))


def counts(d, fmt):
    return d.n_modes, (len({x[0] for x in d.dofs if isinstance(x, tuple)}) if fmt == "uff" else d.n_measured)


def classify(res, clean, fmt, raw, clean_raw):
    if not np.all(np.isfinite(res.shapes)) or res.shapes.shape != (len(res.dofs), res.frequencies_hz.size):
        return "garbage"
    if same(res, clean):
        return "valid: same"
    if fmt == "mat":
        return "valid: different" if counts(res, fmt) == counts(clean, fmt) else "garbage"
    c = uff_census if fmt == "uff" else csv_census
    held, held0 = c(raw), c(clean_raw)
    if held is None or held0 is None:
        return "garbage"
    got, got0 = counts(res, fmt), counts(clean, fmt)
    ok = all(g - g0 == h - h0 for g, g0, h, h0 in zip(got, got0, held, held0))
    return "valid: different" if ok else "garbage"


class Failed:
    """An exception raised in the reading child process, as seen by the parent."""

    def __init__(self, e):
        self.name = f"{type(e).__module__.split('.')[0]}.{type(e).__name__}"
        self.ours = OURS is not None and isinstance(e, OURS)
        self.value_error = isinstance(e, ValueError)
        self.message = str(e)[:200]


def _child(reader, path, wfd):
    """Read in the forked child, send the result through the pipe; never return to the caller's code."""
    try:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                out = ("ok", reader(path))
        except BaseException as e:  # noqa: BLE001 - the point is to see every type
            out = ("err", Failed(e))
        with os.fdopen(wfd, "wb") as fh:
            pickle.dump(out, fh)
    finally:
        os._exit(0)


def run_one(reader, path, timeout):
    """(ModalData, None) or (None, Failed | "hang" | "crash (signal N)"), read in a forked child."""
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(rfd)
        _child(reader, path, wfd)
    os.close(wfd)
    with os.fdopen(rfd, "rb") as fh:
        ready, _, _ = select.select([fh], [], [], timeout)
        if not ready:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None, "hang"
        data = fh.read()
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status) or not data:
        return None, f"crash (signal {os.WTERMSIG(status) if os.WIFSIGNALED(status) else '?'})"
    kind, val = pickle.loads(data)
    return (val, None) if kind == "ok" else (None, val)


MAKERS = {"uff": make_uff, "csv": make_csv, "mat": make_mat}


def outcome(res, err, clean, fmt, raw, raw0):
    """The outcome class of one reading."""
    if isinstance(err, str):
        return "hang" if err == "hang" else "crash"
    if err is not None:
        return ("rejected (DataFileError)" if err.ours else
                "rejected (plain ValueError)" if err.value_error else "wrong exception")
    return classify(res, clean, fmt, raw, raw0)


def tally(out, fmt, cls, res, err, clean, kind, q, k, n_examples):
    """Count one outcome (with its breakdown rows) and keep a few examples of the bad ones."""
    table, examples = out["table"][fmt], out["examples"]
    table[cls] += 1
    if cls == "valid: different" and (res.n_modes, res.n_measured) != (clean.n_modes, clean.n_measured):
        table["  of which counts changed"] += 1
    if cls == "wrong exception":
        table["  " + err.name] += 1
    if cls == "rejected (plain ValueError)" and err.name != "builtins.ValueError":
        table["  (a ValueError) " + err.name] += 1
    if cls in ("garbage", "wrong exception", "crash", "hang") and len(examples[fmt, cls]) < n_examples:
        what = (f"{err.name}: {err.message[:100]}" if isinstance(err, Failed) else err if err else
                f"{res.n_modes} modes x {res.n_measured} sensors (clean {clean.n_modes} x {clean.n_measured})")
        examples[fmt, cls].append(f"{kind}: {what}")
    if cls == "crash":                            # keep the file for a bug report
        keep = os.path.join(os.path.dirname(q), f"crash{k}.{fmt}")
        os.replace(q, keep)
        if len(examples[fmt, "crash files"]) < n_examples:
            examples[fmt, "crash files"].append(keep)
    else:
        os.remove(q)


def fuzz(n=1000, seed=0, bases=30, timeout=10.0, n_examples=3):
    """Mutate ``n`` files (split over UFF, CSV, .mat) and count outcomes.

    Returns
    -------
    dict
        ``table`` ({format: Counter of outcome class}), ``roundtrip`` (Counter of
        (format, clean base read back equal)), ``examples``, ``seconds``, ``n``, ``seed``,
        ``bases``.
    """
    rng = np.random.default_rng(seed)
    folder = tempfile.mkdtemp(prefix="fuzz_readers_")
    out = {"table": {f: collections.Counter() for f in MAKERS}, "examples": collections.defaultdict(list),
           "roundtrip": collections.Counter(), "n": n, "seed": seed, "bases": bases}
    t0 = time.perf_counter()
    for fmt, make in MAKERS.items():
        pool = []
        for k in range(bases):
            p, d, reader = make(rng, folder, k)
            clean, err = run_one(reader, p, timeout)
            if clean is None:
                raise SystemExit(f"{fmt} base file {p} does not read: {getattr(err, 'message', err)!r}")
            out["roundtrip"][fmt, same(clean, d)] += 1
            with open(p, "rb") as fh:
                pool.append((fh.read(), clean, reader))
        for k in range(n // len(MAKERS)):
            raw0, clean, reader = pool[int(rng.integers(len(pool)))]
            raw, kind = mutate(raw0, rng, binary=fmt == "mat")
            q = os.path.join(folder, f"mut{k}.{fmt}")
            with open(q, "wb") as fh:
                fh.write(raw)
            res, err = run_one(reader, q, timeout)
            cls = outcome(res, err, clean, fmt, raw, raw0)
            tally(out, fmt, cls, res, err, clean, kind, q, k, n_examples)
    out["seconds"] = time.perf_counter() - t0
    return out


#: real exports and structure copies of tests/data with mode shapes (see its README)
REAL_UFF = ("mixed_55_58b_58.uff", "rotor_like_eigenvalues_in_hz.uff", "testlab_like_eigenvalues_in_rad_s.uff",
            "pyuff_uff55_sample_test_record10.uff", "pyuff_uff55_translation_rotation.uff",
            "pyuff_uff55_translation.uff", "pyuff_NX_simulation_output.uff.gz", "pyuff_2411_and_2414.uff.gz")


def fuzz_real(n=300, seed=0, timeout=10.0, n_examples=3, data_dir=None):
    """Mutate the real UFF exports of ``tests/data`` (datasets 55, 2414, binary 58b, mixed files) and count outcomes.

    Returns the dict of :func:`fuzz`, with the single format ``"uff"`` and ``bases`` the
    number of real files.
    """
    import gzip
    data_dir = data_dir or os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "data")
    rng = np.random.default_rng(seed)
    folder = tempfile.mkdtemp(prefix="fuzz_readers_real_")
    out = {"table": {"uff": collections.Counter()}, "examples": collections.defaultdict(list),
           "roundtrip": collections.Counter(), "n": n, "seed": seed, "bases": len(REAL_UFF)}
    t0 = time.perf_counter()
    pool = []
    for name in REAL_UFF:
        opener = gzip.open if name.endswith(".gz") else open
        with opener(os.path.join(data_dir, name), "rb") as fh:
            raw = fh.read()
        p = os.path.join(folder, name.removesuffix(".gz"))
        with open(p, "wb") as fh:
            fh.write(raw)
        clean, err = run_one(sio_.read_uff, p, timeout)
        if clean is None:
            raise SystemExit(f"real file {name} does not read: {getattr(err, 'message', err)!r}")
        out["roundtrip"]["uff", counts(clean, "uff") == uff_census(raw)] += 1
        pool.append((raw, clean))
    for k in range(n):
        raw0, clean = pool[int(rng.integers(len(pool)))]
        raw, kind = mutate(raw0, rng, binary=False)
        q = os.path.join(folder, f"mut{k}.uff")
        with open(q, "wb") as fh:
            fh.write(raw)
        res, err = run_one(sio_.read_uff, q, timeout)
        tally(out, "uff", outcome(res, err, clean, "uff", raw, raw0), res, err, clean, kind, q, k, n_examples)
    out["seconds"] = time.perf_counter() - t0
    return out


def print_report(out):
    table = out["table"]
    fmts = list(table)
    print(f"skfem_update from {os.path.dirname(su.__file__)}; seed {out['seed']}; {out['n'] // len(fmts)} mutated "
          f"files per format; {out['seconds']:.1f} s")
    what = "real files whose reading matches the census" if "real" in out else \
        "clean base files that read back to the ModalData written"
    print(f"{what}: " + ", ".join(f"{f} {out['roundtrip'][f, True]}/{out['bases']}" for f in fmts))
    w = max(len(c) for c in CLASSES) + 2
    print(f"\n{'outcome':<{w}}" + "".join(f"{f:>8}" for f in fmts) + f"{'all':>8}")
    extra = sorted({c for t in table.values() for c in t if c.startswith("  ")})
    for c in CLASSES + extra:
        row = [table[f][c] for f in fmts]
        print(f"{c:<{w}}" + "".join(f"{x:>8}" for x in row) + f"{sum(row):>8}")
    for (f, c), ex in sorted(out["examples"].items()):
        print(f"\n{f} {c}:")
        for e in ex:
            print("   ", e)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="mutated files in all (split over the formats)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bases", type=int, default=30, help="base files per format")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per file before it counts as a hang")
    ap.add_argument("--examples", type=int, default=3, help="examples printed per bad class and format")
    ap.add_argument("--real", action="store_true", help="mutate the real UFF exports of tests/data instead")
    a = ap.parse_args(argv)
    if a.real:
        out = fuzz_real(a.n, a.seed, a.timeout, a.examples)
        out["real"] = True
        print_report(out)
    else:
        print_report(fuzz(a.n, a.seed, a.bases, a.timeout, a.examples))


if __name__ == "__main__":
    main()
