"""su.discover finishes a located patch (issue 20 item 6): the refinement of a soft ball's patch
leaves the size-strength valley, and the status says how the refinement ended.

The solid is the tet beam of ``tests/test_discover_solids.py`` (576 tets, 648 free DOF, clamped at
x = 0), 6 noise-free modes at 24 sensors placed on the analytical model; the truth softens the
tets whose centroids lie within 0.15 m of (0.5, 0.1, 0.1) by 50 %.
"""
import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.discovery.geometry import components, inside_patch, patch_centre
from skfem_update.discovery.regions import overlap
from skfem_update.model.forms import solid_forms


@pytest.fixture(scope="module")
def beam():
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 2.0, 25), np.linspace(0, 0.25, 3), np.linspace(0, 0.2, 3))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2.1e11, "rho": 7850.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def soft_ball_discovery(beam, centre, radius=0.15):
    """The tets of a ball at E x 0.5 and the discovery of noise-free data of 6 modes at 24 sensors."""
    sensors = su.place_sensors(beam, 24, modes=range(6))
    c = beam.points[beam.cells].mean(axis=1)
    els = np.flatnonzero(np.linalg.norm(c - np.asarray(centre), axis=1) <= radius)
    E = beam.parameters["E"].copy()
    E[els] *= 0.5
    return els, su.discover(beam, su.ModalData.from_model(beam.with_parameters(E=E), modes=range(6), dofs=sensors))


def test_soft_ball_patch_is_finished_to_its_size_and_strength(beam):
    """A ball larger than the truth at a diluted strength (97 tets at E -40 %, chi2 12 of 3.1e4 before
    this finish) is a valley of the misfit along the patch's size: the finish leaves it (shrinking the
    patch as a ball, refining several distinct starts), so the patch named matches the truth's tets
    (IoU >= 0.8) at its strength (E within 5 points of -50 %) and the misfit falls >= 1e4x. When the
    noise-free data are not fitted to their floor, the status is ``stalled`` and its reason says how
    the patch's refinement ended."""
    els, rep = soft_ball_discovery(beam, [0.5, 0.1, 0.1])
    e = rep.effect
    assert e is not None and e.kind == "regional_stiffness_change"
    loc = np.asarray(e.location)
    assert overlap(beam, loc, els) >= 0.8
    assert abs(e.magnitude - (-0.5)) <= 0.05
    assert len(components(beam, loc)) == 1 and inside_patch(beam, els, patch_centre(beam, loc)[0])
    assert rep.chi2_after <= 1e-4 * rep.chi2_before
    assert rep.status in ("converged", "stalled")
    if rep.status == "stalled":
        assert "the patch's boundary was refined from" in rep.status_reason
        assert "local minimum over element sets" in rep.status_reason or "pass cap" in rep.status_reason


def test_named_region_is_finished_to_the_noise_free_floor(beam):
    """Noise-free data of a soft ball on the beam: the region is finished element by element on the
    built model (the patch and its facet rings free, the patch's strength the prior), so the
    discovery ends ``converged`` at the noise-free floor; the region named is one piece with its
    centre inside the truth, and 90 % of the model's change (in log E) lies in it and its facet ring."""
    from skfem_update.methods.refine import MeshAdjacency
    els, rep = soft_ball_discovery(beam, [1.2, 0.125, 0.1])
    e = rep.effect
    assert e is not None and e.kind == "regional_stiffness_change"
    assert rep.status == "converged" and rep.summary()["status"] == "converged"
    assert rep.chi2_after <= 1e-12 * max(rep.chi2_before, rep.n_observations)
    loc = np.asarray(e.location)
    assert len(components(beam, loc)) == 1 and inside_patch(beam, els, patch_centre(beam, loc)[0])
    assert overlap(beam, loc, els) >= 0.8 and abs(e.magnitude - (-0.5)) <= 0.05
    du = np.abs(np.log(rep.updated_model.parameters["E"] / beam.parameters["E"]))
    mask = np.zeros(beam.cells.shape[0], dtype=bool)
    mask[loc] = True
    ring = MeshAdjacency(beam.cells, beam.points.shape[0], beam.cell_type).grow_facets(mask, 1)
    assert du[ring].sum() >= 0.9 * du.sum()
    assert "element by element" in rep.message
