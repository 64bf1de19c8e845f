"""The package installs from a wheel and works outside the checkout: the paper's meshes are package
data (``skfem_update.gallery.meshes``), the license is in the wheel's metadata."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not (REPO / "pyproject.toml").is_file():
        pytest.skip("not a source checkout")
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(REPO)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"pip cannot build a wheel here: {r.stderr.strip().splitlines()[-1:]}")
    whl = next(out.glob("skfem_update-*.whl"))
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(whl)],
                   check=True, capture_output=True)
    return whl, target


def test_wheel_holds_meshes_and_license(installed):
    whl, _ = installed
    names = zipfile.ZipFile(whl).namelist()
    for f in ("truss_10bay.vtu", "cantilever2d_20.vtu", "cantilever3d_20.vtu"):
        assert f"skfem_update/gallery/meshes/{f}" in names
    assert any(n.endswith("licenses/LICENSE") for n in names)
    for f in ("paper_va.py", "paper_vd.py", "case_truss.toml"):
        assert f"skfem_update/gallery/examples/{f}" in names


def test_installed_package_reads_its_meshes(installed, tmp_path):
    _, target = installed
    code = ("import skfem_update as su, sys; from skfem_update.gallery import mesh_path; "
            "p = mesh_path('truss_10bay.vtu'); "
            "assert su.__file__.startswith(sys.argv[1]), su.__file__; "
            "assert p is not None and str(p).startswith(sys.argv[1]), p; "
            "m = su.paper_truss(); assert m.ndofs == 44 and m.cells[23].tolist() == [4, 16]; "
            "from skfem_update.cli import _examples_dir; assert str(_examples_dir()).startswith(sys.argv[1]); "
            "print('ok')")
    env = dict(os.environ, PYTHONPATH=str(target))
    r = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, env=env, capture_output=True,
                       text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
