"""The skfem-update command line: run a case file, bad inputs, paper examples."""
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su
from skfem_update.cli import main
from skfem_update.data.io import read_csv, write_csv

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "examples" / "case_truss.toml"


def truss_case_data():
    """How examples/case_truss_data.csv was made: E of elements 12 and 33 reduced by 30 % and 20 %."""
    m = su.read_skeletal(ROOT / "meshes" / "truss_10bay.vtu", kind="truss2d")
    E = m.parameters["E"].copy()
    E[12] *= 0.7
    E[33] *= 0.8
    dofs = [(2, "ux"), (7, "ux"), (15, "ux"), (1, "uy"), (4, "uy"), (6, "uy"), (9, "uy"), (13, "uy"),
            (17, "uy"), (20, "uy")]
    return su.ModalData.from_model(m.with_parameters(E=E), modes=range(8), dofs=dofs)


def test_committed_case_data_is_reproducible(tmp_path):
    p = write_csv(tmp_path / "d.csv", truss_case_data())
    new, old = read_csv(p), read_csv(ROOT / "examples" / "case_truss_data.csv")
    assert new.dofs == old.dofs
    np.testing.assert_allclose(new.frequencies_hz, old.frequencies_hz, rtol=1e-9, atol=1e-9)
    # rigid-body modes (repeated 0 Hz) have no unique basis: compare the flexible ones
    np.testing.assert_allclose(np.abs(new.shapes[:, 3:]), np.abs(old.shapes[:, 3:]), rtol=1e-6, atol=1e-9)


def test_run_shipped_case(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 0
    assert (out / "summary.json").is_file() and (out / "index.html").is_file()
    import json
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"]


def _case(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text.replace("@ROOT@", ROOT.as_posix()))
    return p


GOOD = """
[model]
mesh = "@ROOT@/meshes/truss_10bay.vtu"
kind = "truss2d"
[data]
csv = "@ROOT@/examples/case_truss_data.csv"
[update]
parameters = ["E"]
method = "greedy"
"""


@pytest.mark.parametrize("text, needle", [
    ("[model\nmesh=", "invalid TOML"),
    (GOOD + "colour = 'red'\n", "colour"),
    (GOOD.replace('kind = "truss2d"', 'kind = "truss2d"\nspeed = 3'), "speed"),
    (GOOD.replace("truss_10bay.vtu", "nope.vtu"), "nope.vtu"),
    (GOOD.replace("case_truss_data.csv", "missing.csv"), "missing.csv"),
    (GOOD.replace('method = "greedy"', 'method = "magic"'), "method"),
    (GOOD.replace('parameters = ["E"]', 'parameters = ["Q"]'), "Q"),
    (GOOD.replace("[update]", "[update]\nmax_iterations = 3"), "max_iterations"),
    (GOOD.replace('csv = "@ROOT@/examples/case_truss_data.csv"', ""), "[data]"),
])
def test_bad_input_exit_2(tmp_path, capsys, text, needle):
    case = _case(tmp_path, text)
    assert main(["run", str(case), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert needle in err


def test_missing_case_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.toml" in capsys.readouterr().err


def test_bad_only(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--only", "vx"]) == 2
    assert "vx" in capsys.readouterr().err


def test_failure_exit_1(tmp_path, capsys, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("solver exploded")
    monkeypatch.setattr(su, "update", boom)
    assert main(["run", str(CASE), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    assert "solver exploded" in capsys.readouterr().err


def test_paper_vb(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--only", "vb", "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert "vb" in __import__("json").loads((tmp_path / "paper_summary.json").read_text())
    d = tmp_path / "paper_vb"
    assert (d / "summary.json").is_file() and (d / "paper_vb.json").is_file() and (d / "index.html").is_file()
    assert not (tmp_path / "paper_va").exists()
    # one page linking the examples' reports, with their key numbers
    top = (tmp_path / "index.html").read_text()
    assert 'href="paper_vb/index.html"' in top and "E +1.01" in top and "1-based" in top


def test_paper_prints_a_table_not_json(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--only", "vb"]) == 0
    out = capsys.readouterr().out
    assert "{" not in out                                      # no JSON dumps (they stay in the files)
    lines = out.strip().splitlines()
    assert lines[0].split()[:3] == ["example", "run", "result"] and lines[2].startswith("vb")
    assert "E +1.01" in lines[2] and "->" in lines[2]


# ------------------------------------------------------------------ case-file schema (issue 11 item 7)
@pytest.mark.parametrize("text, needle", [
    # a string where a boolean belongs used to turn mass updating on (exit 0)
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nmass = "false"'), "[update] mass"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_iter = 8.5'), "[update] max_iter"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_iter = 0'), "[update] max_iter"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nbounds = {E = 0.5}'), "[update] bounds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nbounds = [1.0, -0.5]'), "[update] bounds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nbounds = {A = [-0.5, 1]}'), "[update] bounds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nshrink = 2.0'), "[update] shrink"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nweights = [1, 2]'), "[update] weights"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nzoom = 1'), "[update] zoom"),
    (GOOD.replace('parameters = ["E"]', 'parameters = [3]'), "[update] parameters"),
    (GOOD.replace('[update]', 'modes = [99]\n[update]'), "[data] modes"),
    (GOOD.replace('[update]', 'modes = [1.5]\n[update]'), "[data] modes"),
    (GOOD.replace('[update]', 'speed = 3\n[update]'), "[data] speed"),
    (GOOD.replace('kind = "truss2d"', 'kind = "truss"'), "[model] kind"),
    (GOOD.replace('kind = "truss2d"', 'kind = "truss2d"\nfixed = ["zero"]'), "[model] fixed"),
    ("title = 3\n" + GOOD, "title"),
])
def test_schema_errors_exit_2_naming_the_key(tmp_path, capsys, text, needle):
    case = _case(tmp_path, text)
    assert main(["run", str(case), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err, err
    assert len(err.splitlines()) == 1, err                        # one line, no traceback
    assert "TypeError" not in err and not (tmp_path / "o").exists()


def test_out_pointing_at_a_file_exits_2(tmp_path, capsys):
    f = tmp_path / "report.txt"
    f.write_text("mine")
    assert main(["run", str(_case(tmp_path, GOOD)), "--out", str(f), "--quiet"]) == 2
    assert "--out" in capsys.readouterr().err and f.read_text() == "mine"


def test_run_refuses_to_replace_foreign_files(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "index.html").write_text("my page")
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "index.html" in err and "--overwrite" in err and (out / "index.html").read_text() == "my page"
    assert main(["run", str(CASE), "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert (out / "index.html").read_text() != "my page"


@pytest.fixture(scope="module")
def uff_file(tmp_path_factory):
    """The shipped case's data written as UFF (labels = model node + 1, as write_uff writes them)."""
    from skfem_update.data.io import write_uff
    m = su.read_skeletal(ROOT / "meshes" / "truss_10bay.vtu", kind="truss2d")
    p = tmp_path_factory.mktemp("uff") / "data.uff"
    write_uff(p, truss_case_data(), m)
    return p


def _uff_case(tmp_path, uff, extra=""):
    return _case(tmp_path, GOOD.replace('csv = "@ROOT@/examples/case_truss_data.csv"',
                                        f'uff = "{uff.as_posix()}"\n{extra}'))


@pytest.mark.parametrize("extra", ["", "match_model = true", "match_model = false\nnode_offset = 1"])
def test_uff_nodes_map_to_the_right_model_nodes(tmp_path, uff_file, extra):
    """Without match_model the UFF labels (1-based) were read as model nodes: every sensor one node off.
    Now nodes are matched by coordinates by default, or shifted by an explicit node_offset."""
    from skfem_update.cli import _load_case
    _, _, data, _, _ = _load_case(_uff_case(tmp_path, uff_file, extra), need_update=True)
    measured = {d for d, row in zip(data.dofs, data.shapes) if np.any(row != 0)}   # UFF pads with zeros
    assert measured == set(truss_case_data().dofs)


@pytest.mark.parametrize("extra, needle", [("match_model = false", "[data] match_model"),
                                           ("match_model = true\nnode_offset = 1", "[data] node_offset"),
                                           ('match_model = "yes"', "[data] match_model"),
                                           ("node_offset = 5", "[data] node_offset")])
def test_uff_node_rule_errors(tmp_path, capsys, uff_file, extra, needle):
    assert main(["run", str(_uff_case(tmp_path, uff_file, extra)), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert needle in capsys.readouterr().err


def test_discover_command(tmp_path, capsys):
    out = tmp_path / "d"
    text = GOOD.replace('[update]\nparameters = ["E"]\nmethod = "greedy"\n', '[discover]\nmax_effects = 1\n')
    assert "[update]" not in text
    assert main(["discover", str(_case(tmp_path, text)), "--out", str(out), "--quiet"]) == 0
    import json
    s = json.loads((out / "summary.json").read_text())
    assert "effect" in s and (out / "index.html").is_file()
    assert "Discovered effect" in (out / "index.html").read_text()


def test_discover_command_bad_option(tmp_path, capsys):
    text = GOOD + "[discover]\nconfidence = 2.0\n"
    assert main(["discover", str(_case(tmp_path, text)), "--out", str(tmp_path / "d"), "--quiet"]) == 2
    assert "[discover] confidence" in capsys.readouterr().err


@pytest.fixture
def quick_report(monkeypatch):
    """Tiny PNGs instead of the maps and plots: these tests are about the command, not the pictures."""
    from test_report_atomic import quick
    quick(monkeypatch)


# ------------------------------------------------------------------ one validator, documented (issue 19 item 7)
def test_case_file_doc_lists_the_schema():
    """docs/case-files.md documents exactly the keys the validator accepts, table by table."""
    import re

    from skfem_update.cli import SCHEMA
    doc = (ROOT / "docs" / "case-files.md").read_text()
    sections = {}
    for head, body in re.findall(r"^## (.+?)\n(.*?)(?=^## |\Z)", doc, flags=re.DOTALL | re.MULTILINE):
        keys = re.findall(r"^\| `([A-Za-z0-9_]+)` \|", body, flags=re.MULTILINE)
        if keys:
            sections[head.strip()] = set(keys)
    want = {("Top level" if k == "" else f"[{k.split(' ')[0]}]" + (f" {k.split(' ', 1)[1]}" if " " in k else "")):
            set(v) for k, v in SCHEMA.items()}
    assert sections.pop("Exit codes and the report folder", None) is None        # codes are not keys
    assert sections == want


@pytest.mark.parametrize("text, needle", [
    (GOOD + "[discover]\nkinds = [\"spring\"]\n", "[discover] kinds: entry 1: unknown effect kind 'spring'"),
    (GOOD + "[discover]\nkinds = [\"added_mass\", \"added_mass\"]\n", "[discover] kinds"),
    (GOOD + "[discover]\nmagic = 1\n", "[discover] magic: unknown key"),
    (GOOD + "[discover.support_spring]\nk = 1\n", "[discover] support_spring: unknown key"),
    (GOOD + "[discover]\nmax_seconds = 0\n", "[discover] max_seconds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_seconds = -1'), "[update] max_seconds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_seconds = "10"'), "[update] max_seconds"),
    (GOOD.replace('method = "greedy"', 'method = "greedy"\n[update.bounds]\nQ = [-0.5, 1]'), "[update] bounds"),
    (GOOD.replace("[model]", "[model]\nmatrix = 'x.npz'"), "[model] matrix: unknown key"),
])
def test_unknown_kinds_and_keys_exit_2_before_reading_files(tmp_path, capsys, text, needle):
    """Refused by the validator, before the (missing) mesh is read."""
    case = _case(tmp_path, text.replace("truss_10bay.vtu", "missing_mesh.vtu"))
    assert main(["run", str(case), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "missing_mesh" not in err, err
    if "kinds" in needle and "entry 1" in needle:
        assert "support_spring" in err                             # the allowed kinds are named


def test_methods_come_from_update(tmp_path, monkeypatch):
    from skfem_update.cli import _load_toml, validate_case
    for m in ("auto", "regions", "sbebe", "greedy", "modal", "modal-greedy"):
        cfg = _load_toml(_case(tmp_path, GOOD.replace('"greedy"', f'"{m}"')))
        assert validate_case(cfg)["update"]["method"] == m


def _spy_update(monkeypatch, accepts_max_seconds=True):
    import skfem_update.updating as upd
    calls = []
    real = su.update

    if accepts_max_seconds:
        def fake(model, data, max_seconds=None, **kw):
            calls.append(dict(kw, max_seconds=max_seconds) if max_seconds is not None else kw)
            return real(model, data, **kw)
    else:
        def fake(model, data, parameters=("E",), mass=False, zoom=True, max_iter=50, bounds=None, *,
                 method="auto", progress=None):
            calls.append({})
            return real(model, data, parameters=parameters, method=method)
    monkeypatch.setattr(su, "update", fake)
    assert upd.update is real
    return calls


def test_max_seconds_passed_only_when_given(tmp_path, monkeypatch, quick_report):
    calls = _spy_update(monkeypatch)
    assert main(["run", str(_case(tmp_path, GOOD)), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert "max_seconds" not in calls[-1]
    text = GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_seconds = 120')
    assert main(["run", str(_case(tmp_path, text)), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert calls[-1]["max_seconds"] == 120.0


def test_max_seconds_refused_by_an_update_without_it(tmp_path, monkeypatch, capsys, quick_report):
    _spy_update(monkeypatch, accepts_max_seconds=False)
    text = GOOD.replace('method = "greedy"', 'method = "greedy"\nmax_seconds = 120')
    assert main(["run", str(_case(tmp_path, text)), "--out", str(tmp_path / "b"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "[update] max_seconds" in err and "no time limit" in err and len(err.splitlines()) == 1


# ------------------------------------------------------------------ every error one line (issue 19 item 4)
def _raise(exc):
    def f(*a, **k):
        raise exc
    return f


def test_interrupt_exits_130_with_one_line(tmp_path, capsys, monkeypatch, quick_report):
    from skfem_update.reporting.outdir import verify_report
    out = tmp_path / "o"
    real_update = su.update
    monkeypatch.setattr(su, "update", _raise(KeyboardInterrupt()))
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 130
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == ["skfem-update: interrupted; no report was written (" + str(out) + " holds none)"]
    assert not out.exists()
    monkeypatch.setattr(su, "update", real_update)
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 0
    run = verify_report(out)["run_id"]
    monkeypatch.setattr(su, "update", _raise(KeyboardInterrupt()))
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 130
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "still holds the previous complete report" in err and run in err
    assert verify_report(out)["run_id"] == run and verify_report(out)["complete"]


@pytest.mark.parametrize("exc, code, needle", [
    (SystemExit(1), 1, "a dependency ended the run (SystemExit 1)"),
    (MemoryError("out of memory"), 1, "MemoryError: out of memory"),
    (RuntimeError("line one\nline two"), 1, "RuntimeError: line one"),
    (OSError(5, "Input/output error"), 1, "Input/output error"),
    (FileNotFoundError(2, "No such file or directory", "/x/y.csv"), 2, "No such file or directory: /x/y.csv"),
])
def test_every_error_is_one_line(tmp_path, capsys, monkeypatch, exc, code, needle):
    monkeypatch.setattr(su, "update", _raise(exc))
    assert main(["run", str(CASE), "--out", str(tmp_path / "o"), "--quiet"]) == code
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and err.startswith("skfem-update: error: ") and needle in err, err
    assert "Traceback" not in err and "[Errno" not in err


def test_mesh_reader_system_exit_is_bad_input(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(su, "read_skeletal", _raise(SystemExit(1)))
    assert main(["run", str(CASE), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "[model] mesh" in err and "could not be read" in err and len(err.splitlines()) == 1


def test_full_disk_exits_1_and_keeps_the_previous_report(tmp_path, capsys, monkeypatch, quick_report):
    import errno

    from skfem_update.reporting import outdir
    out = tmp_path / "o"
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 0
    before = outdir.verify_report(out)
    monkeypatch.setattr(outdir, "_write_bytes", _raise(OSError(errno.ENOSPC, "No space left on device")))
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (f"skfem-update: error: writing the report failed (No space left on device); the previous "
                   f"report in {out} is intact")
    after = outdir.verify_report(out)
    assert after["complete"] and after["run_id"] == before["run_id"]
    assert not list(tmp_path.glob(".o.skfem-update*"))


def test_busy_folder_exits_2_at_once(tmp_path, capsys, monkeypatch, quick_report):
    import subprocess
    import sys
    out = tmp_path / "o"
    holder = subprocess.Popen([sys.executable, "-c", ("import sys, time\n"
                                                      "from skfem_update.reporting.outdir import folder_lock\n"
                               f"with folder_lock({str(out)!r}):\n    print('held', flush=True)\n    time.sleep(60)")],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT,
                              env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    try:
        assert holder.stdout.readline().strip() == "held"
        called = []
        real_update = su.update
        monkeypatch.setattr(su, "update", lambda *a, **k: called.append(1))
        assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert f"being written by another run: pid {holder.pid}" in err and len(err.splitlines()) == 1
        # refused at once, not after waiting for the lock: the holder (60 s) still holds it
        assert not called and holder.poll() is None
    finally:
        holder.kill()
        holder.wait()
    monkeypatch.setattr(su, "update", real_update)
    assert main(["run", str(CASE), "--out", str(out), "--quiet"]) == 0           # the dead holder's lock is taken over


def test_out_is_the_current_directory(tmp_path, capsys, monkeypatch):
    out = tmp_path / "here"
    out.mkdir()
    monkeypatch.chdir(out)
    assert main(["run", str(CASE), "--out", ".", "--quiet"]) == 2
    assert "current directory" in capsys.readouterr().err
