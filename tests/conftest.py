"""Test configuration: off-screen VTK, matplotlib Agg, VTK errors fail the test (pyvista's own style).

Rendering tests draw real PNGs through VTK (EGL + Mesa on a machine without a display).
"""
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import matplotlib  # noqa: E402

matplotlib.use("agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _vtk_errors_fail_tests():
    """Observe VTK's output window; any VTK error message during a test fails it."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    catcher = pv.VtkErrorCatcher(raise_errors=False, send_to_logging=False)
    with catcher:
        yield
    if catcher.error_events:
        pytest.fail("VTK reported errors:\n" + "\n".join(str(e) for e in catcher.error_events), pytrace=False)


def _png_check(path, size=None, min_std=5.0):
    """Read a PNG; check it exists, has ``size`` (width, height) and is not blank. Returns RGB array."""
    from PIL import Image

    assert os.path.isfile(path), f"{path} was not written"
    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=float)
        if size is not None:
            assert im.size == tuple(size), f"{path}: size {im.size}, expected {tuple(size)}"
    assert rgb.std() > min_std, f"{path} looks blank (pixel std {rgb.std():.2f})"
    return rgb


@pytest.fixture
def png_check():
    """``png_check(path, size=None)`` -> (h, w, 3) float array; asserts the image is not blank."""
    return _png_check


class LinearInLogStiffness:
    """A residual linear in the log-stiffness, ``r = A (ln(1 + x) - u_true) + e`` (the refinement's
    linearization is exact), with the interface the refinement uses (``at``, ``jacobian_at``)."""

    def __init__(self, A, u_true, e=None):
        self.A, self.u_true = A, u_true
        self.e = np.zeros(A.shape[0]) if e is None else e

    def at(self, x, near=None):
        from skfem_update.objective import Point

        return Point(x=np.asarray(x, float), r=self.A @ (np.log1p(x) - self.u_true) + self.e)

    def jacobian_at(self, point, cols=None):
        cols = np.arange(self.A.shape[1]) if cols is None else np.asarray(cols)
        return self.A[:, cols] / (1.0 + point.x[cols])[None, :]


def tet_beam_ball(centre, radius, factor):
    """The 648-DOF tet beam of the discovery tests (2 x 0.25 x 0.2, clamped at x = 0, steel) and a soft
    ball: (beam, the ball's element indices, the truth's E field with E x ``factor`` in the ball,
    24 sensors placed for 6 modes)."""
    import skfem

    import skfem_update as su
    from skfem_update.model.forms import solid_forms
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 2.0, 25), np.linspace(0, 0.25, 3), np.linspace(0, 0.2, 3))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms()
    beam = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2.1e11, "rho": 7850.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = beam.points[beam.cells].mean(axis=1)
    els = np.flatnonzero(np.linalg.norm(c - np.asarray(centre), axis=1) <= radius)
    E = beam.parameters["E"].copy()
    E[els] *= factor
    return beam, els, E, su.place_sensors(beam, 24, modes=range(6))
