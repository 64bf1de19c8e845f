"""The skfem-update command line: run a case file, bad inputs, paper examples."""
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su
from skfem_update.cli import main
from skfem_update.io import read_csv, write_csv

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
