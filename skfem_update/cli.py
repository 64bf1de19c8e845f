"""The ``skfem-update`` command line.

Commands
--------
``skfem-update paper --out DIR [--only va,vb,vc,vd] [--studies]``
    Run the paper's examples (Farhat & Hemez 1993, Sec. V), one report folder per example:
    ``DIR/paper_va`` ... ``DIR/paper_vd``, and all their summaries in ``DIR/paper_summary.json``. The examples are the scripts ``examples/paper_v*.py``
    of the source checkout. Without ``--studies`` the sensor-draw studies of V.A and the
    robustness study of V.D are skipped (the whole run takes under two minutes).

``skfem-update run CASE.toml --out DIR``
    Update the model of a case file with its measured data and write the report
    (:func:`skfem_update.report`) into ``DIR``.

Common options: ``--quiet`` (warnings and errors only), ``--verbose`` (debug logging).
Progress bars (tqdm) are shown only when stderr is a terminal.

Exit codes: 0 done; 1 the run failed (the exception is printed on stderr); 2 bad input
(missing file, malformed TOML, unknown key, invalid value: the problem is named on stderr).

Case file format
----------------
TOML; relative paths are relative to the case file. Unknown keys are errors. ::

    title = "Damaged truss"                  # optional, report title

    [model]                                  # either a skeletal mesh ...
    mesh = "../meshes/truss_10bay.vtu"       # read with skfem_update.read_skeletal
    kind = "truss2d"                         # optional: truss2d | frame2d | frame3d
    mass = "lumped"                          # optional: lumped | consistent
    # fixed = [0, 1]                         # optional, passed to read_skeletal

    # ... or matrices (.mat or .npz) for ParametricModel.from_matrices:
    # matrices = "model.npz"
    # stiffness = ["K1", "K2"]               # variable names of the stiffness parts
    # names = ["k1", "k2"]                   # optional parameter names
    # mass_matrix = "M"                      # optional fixed mass matrix
    # mass_parts = ["M1"]                    # optional mass parts ...
    # mass_names = ["m1"]                    # ... and their parameter names
    # K0 = "K0"                              # optional fixed stiffness
    # fixed_dofs = [0, 1]                    # optional, 0-based

    [data]                                   # exactly one of csv / uff / mat
    csv = "case_truss_data.csv"
    # uff = "test.uff"                       # ModalData.from_uff
    # mat = "test.mat"                       # ModalData.from_mat
    # every other key is passed to the reader (see skfem_update.io: read_csv, read_uff,
    # read_mat), e.g. modes = [0, 1, 2]; for uff, match_model = true passes model=the model.

    [update]                                 # options of skfem_update.update
    parameters = ["E"]                       # required
    mass = false
    method = "greedy"                        # sbebe | greedy
    zoom = true
    max_iter = 50
    bounds = [-0.9, 1.0]                     # or {E = [-0.9, 1.0]}
    weights = "relative"                     # relative | none | [w_1, ..., w_r]
    # also: projection, shrink, rcond, tol, max_step, max_terms

Matrices in a ``.mat`` file are read with :func:`scipy.io.loadmat` (sparse kept), in an
``.npz`` with :func:`numpy.load` (dense arrays) or :func:`scipy.sparse.load_npz` (one sparse matrix).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger("skfem_update.cli")

PAPER = ("va", "vb", "vc", "vd")

_TOP_KEYS = {"title", "model", "data", "update"}
_MESH_KEYS = {"mesh", "kind", "mass", "fixed"}
_MATRIX_KEYS = {"matrices", "stiffness", "names", "mass_matrix", "mass_parts", "mass_names", "K0", "fixed_dofs"}
_DATA_READERS = ("csv", "uff", "mat")
_UPDATE_KEYS = {"parameters", "mass", "method", "zoom", "max_iter", "bounds", "weights", "projection", "shrink",
                "rcond", "tol", "max_step", "max_terms"}


class BadInput(ValueError):
    """A problem with the user's input (exit code 2)."""


def _load_toml(path: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        try:
            import tomli as tomllib
        except ModuleNotFoundError as e:
            raise RuntimeError("reading case files on Python 3.10 needs the 'tomli' package") from e
    if not path.is_file():
        raise FileNotFoundError(f"case file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise BadInput(f"{path}: invalid TOML: {e}") from e


def _check_keys(table, allowed, where):
    if not isinstance(table, dict):
        raise BadInput(f"{where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise BadInput(f"unknown key(s) in {where}: {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")


def _path(base: Path, value, what) -> Path:
    if not isinstance(value, str):
        raise BadInput(f"{what} must be a path string, got {value!r}")
    p = (base / value).resolve()
    if not p.exists():
        raise FileNotFoundError(f"{what} not found: {p}")
    return p


def _load_arrays(path: Path) -> dict:
    if path.suffix.lower() == ".mat":
        import scipy.io as sio
        return {k: v for k, v in sio.loadmat(str(path)).items() if not k.startswith("__")}
    if path.suffix.lower() == ".npz":
        import numpy as np
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            if {"format", "shape", "data"} <= keys and ("indices" in keys or "row" in keys or "offsets" in keys):
                import scipy.sparse as sp
                return {path.stem: sp.load_npz(path)}
            return {k: z[k] for k in z.files}
    raise BadInput(f"matrices file must be .mat or .npz, got {path.name}")


def load_model(table: dict, base: Path):
    """The model of a case file's ``[model]`` table."""
    import skfem_update as su
    if "mesh" in table and "matrices" in table:
        raise BadInput("[model]: give mesh or matrices, not both")
    if "mesh" in table:
        _check_keys(table, _MESH_KEYS, "[model]")
        kw = {k: table[k] for k in ("kind", "mass") if k in table}
        if "fixed" in table:
            kw["fixed"] = table["fixed"]
        return su.read_skeletal(_path(base, table["mesh"], "[model] mesh"), **kw)
    if "matrices" in table:
        _check_keys(table, _MATRIX_KEYS, "[model]")
        arrays = _load_arrays(_path(base, table["matrices"], "[model] matrices"))

        def get(name, key):
            if not isinstance(name, str):
                raise BadInput(f"[model] {key}: variable names must be strings, got {name!r}")
            if name not in arrays:
                raise BadInput(f"[model] {key}: no variable {name!r} in {table['matrices']} "
                               f"(variables: {', '.join(sorted(arrays))})")
            return arrays[name]

        def names_of(key):
            v = table.get(key, [])
            if isinstance(v, str) or not isinstance(v, list):
                raise BadInput(f"[model] {key} must be a list of variable names")
            return v

        stiff = names_of("stiffness")
        if not stiff:
            raise BadInput("[model] stiffness: list the stiffness part variables")
        return su.ParametricModel.from_matrices(
            [get(n, "stiffness") for n in stiff],
            mass=get(table["mass_matrix"], "mass_matrix") if "mass_matrix" in table else None,
            mass_parts=[get(n, "mass_parts") for n in names_of("mass_parts")] or None,
            names=table.get("names"), mass_names=table.get("mass_names"),
            fixed_dofs=table.get("fixed_dofs"), K0=get(table["K0"], "K0") if "K0" in table else None)
    raise BadInput("[model] needs mesh = \"...\" or matrices = \"...\"")


def load_data(table: dict, base: Path, model):
    """The measured data of a case file's ``[data]`` table."""
    from skfem_update import ModalData
    if not isinstance(table, dict):
        raise BadInput("[data] must be a table")
    given = [k for k in _DATA_READERS if k in table]
    if len(given) != 1:
        raise BadInput(f"[data] needs exactly one of {', '.join(_DATA_READERS)} (got {given or 'none'})")
    kind = given[0]
    kw = {k: v for k, v in table.items() if k != kind}
    path = _path(base, table[kind], f"[data] {kind}")
    if kind == "uff" and kw.pop("match_model", False):
        kw["model"] = model
    if "dofs_file" in kw:
        kw["dofs_file"] = _path(base, kw["dofs_file"], "[data] dofs_file")
    if "dof_map" in kw:
        kw["dof_map"] = _dof_map(kw["dof_map"])
    reader = {"csv": ModalData.from_csv, "uff": ModalData.from_uff, "mat": ModalData.from_mat}[kind]
    try:
        return reader(path, **kw)
    except TypeError as e:  # an unknown reader option
        raise BadInput(f"[data] ({kind} reader): {e}") from e


def _dof_map(value):
    """TOML form of a dof_map: a list (index -> label) of [node, "dof"] pairs or ints."""
    if isinstance(value, list):
        return [tuple(v) if isinstance(v, list) else v for v in value]
    raise BadInput("[data] dof_map must be a list of [node, dof_name] pairs or ints (0-based index -> label)")


def update_options(table: dict) -> dict:
    _check_keys(table, _UPDATE_KEYS, "[update]")
    opts = dict(table)
    params = opts.get("parameters")
    if isinstance(params, str):
        params = [params]
    if not params or not isinstance(params, list):
        raise BadInput("[update] parameters: list the parameters to correct, e.g. parameters = [\"E\"]")
    opts["parameters"] = params
    b = opts.get("bounds")
    if isinstance(b, list):
        opts["bounds"] = tuple(b)
    elif isinstance(b, dict):
        opts["bounds"] = {k: tuple(v) for k, v in b.items()}
    w = opts.get("weights")
    if isinstance(w, list):
        import numpy as np
        opts["weights"] = np.asarray(w, dtype=float)
    return opts


def run_case(case: Path, out: Path, progress: bool = False) -> Path:
    """Run a TOML case file; returns the report folder."""
    import skfem_update as su
    case = Path(case)
    cfg = _load_toml(case)
    _check_keys(cfg, _TOP_KEYS, case.name)
    for key in ("model", "data", "update"):
        if key not in cfg:
            raise BadInput(f"{case.name}: missing table [{key}]")
    base = case.resolve().parent
    opts = update_options(cfg["update"])
    model = load_model(cfg["model"], base)
    log.info("model: %d DOF, %d elements", model.ndofs, model.nelements)
    data = load_data(cfg["data"], base, model)
    log.info("data: %d modes at %d DOF", data.n_modes, len(data.dofs))
    data.resolve(model)  # sensors not in the model: bad input, before the (long) run
    t = time.perf_counter()
    try:
        result = su.update(model, data, progress=progress, **opts)
    except ValueError as e:
        raise BadInput(str(e)) from e
    log.info("update: %s after %d iterations (%.1f s)", "converged" if result.converged else "not converged",
             result.iterations, time.perf_counter() - t)
    return su.report(result, out, title=cfg.get("title"))


def _examples_dir() -> Path:
    import skfem_update
    return Path(skfem_update.__file__).resolve().parents[1] / "examples"


def _load_example(name: str):
    path = _examples_dir() / f"paper_{name}.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: the paper examples ship with the source checkout (examples/)")
    spec = importlib.util.spec_from_file_location(f"skfem_update_paper_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_paper(out: Path, only=PAPER, studies: bool = False, progress: bool = False, quiet: bool = False) -> dict:
    """Run the paper examples into ``out/paper_<name>``; returns {name: summary}, also written to
    ``out/paper_summary.json``. ``quiet`` silences the examples' own printing (stdout)."""
    import contextlib
    import io
    out = Path(out)
    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(only), desc="paper examples")
        except ImportError:
            bar = None
    summaries = {}
    try:
        for name in only:
            mod = _load_example(name)
            kw = {}
            if name == "va":
                kw["study"] = studies
            elif name == "vd":
                kw["robustness"] = studies
            t = time.perf_counter()
            log.info("paper %s ...", name)
            with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
                summaries[name] = mod.main(out / f"paper_{name}", **kw)
            log.info("paper %s done in %.1f s -> %s", name, time.perf_counter() - t, out / f"paper_{name}")
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    (out / "paper_summary.json").write_text(json.dumps(summaries, indent=2, default=str))
    return summaries


def _parse_only(text: str):
    names = [s.strip().lower().removeprefix("paper_") for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in PAPER]
    if bad or not names:
        raise BadInput(f"--only: unknown example(s) {', '.join(bad) or '(none given)'}; choose from {','.join(PAPER)}")
    return names


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p = argparse.ArgumentParser(prog="skfem-update", description="FE model updating from measured modal data "
                                "(SB-EBE, Farhat & Hemez 1993).")
    sub = p.add_subparsers(dest="command", required=True)
    pp = sub.add_parser("paper", parents=[common], help="run the paper's examples (Sec. V)")
    pp.add_argument("--out", required=True, type=Path, help="output folder (one subfolder per example)")
    pp.add_argument("--only", default=",".join(PAPER), help="comma-separated subset of va,vb,vc,vd")
    pp.add_argument("--studies", action="store_true", help="also run the sensor-draw / robustness studies")
    pr = sub.add_parser("run", parents=[common], help="run a TOML case file")
    pr.add_argument("case", type=Path, help="case file (.toml)")
    pr.add_argument("--out", required=True, type=Path, help="report folder")
    return p


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 done, 1 failed, 2 bad input)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or usage error (2, message already printed)
        return int(e.code or 0)
    quiet, verbose = getattr(args, "quiet", False), getattr(args, "verbose", False)
    level = logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("skfem_update")
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(level)
    progress = bool(getattr(sys.stderr, "isatty", lambda: False)()) and not quiet
    try:
        if args.command == "run":
            where = run_case(args.case, args.out, progress=progress)
            log.info("report: %s", Path(where) / "index.html")
        else:
            run_paper(args.out, _parse_only(args.only), studies=args.studies, progress=progress, quiet=quiet)
            log.info("summaries: %s", Path(args.out) / "paper_summary.json")
        return 0
    except (BadInput, ValueError, FileNotFoundError) as e:
        print(f"skfem-update: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # noqa: BLE001 - any failure of the run
        if verbose:
            import traceback
            traceback.print_exc()
        print(f"skfem-update: failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


if __name__ == "__main__":
    raise SystemExit(main())
