"""An effect within the *assumed* noise of data that carry no standard deviations.

Without standard deviations, discover assumes 0.1 % frequency / 1 % shape noise. A stiff root spring
that moves the cantilever's frequencies by a few hundredths of a percent is within that, and discover
used to answer "no missing effect" without a search, also on noise-free data that the spring fits
exactly. It now searches and names an effect when it fits the data to the noise-free floor, or
explains at least half of their misfit with the evidence of a BIC whose noise is estimated from the
residual (a 29-tet soft ball on a tet beam, chi2 24.5 within the assumed noise, was left unnamed).
"""
import dataclasses
import warnings

import numpy as np

import skfem_update as su
from skfem_update.model.skeletal import spring_group


def _case(noise):
    cant = su.paper_cantilever2d()
    j = cant.full_dof(0, "rz")
    truth = cant.with_released([(0, "rz")]).with_group(spring_group("root", [j], k=2e6, param="k_root"))
    sensors = su.place_sensors(cant, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])
    kw = dict(noise=0.01, frequency_noise=0.001, seed=2) if noise else {}
    data = su.ModalData.from_model(truth, modes=range(5), dofs=sensors, **kw)
    data = dataclasses.replace(data, shape_std=None, frequency_std=None)      # as a user's file without std
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cant, data, su.discover(cant, data)


def test_a_small_effect_in_noise_free_data_is_named():
    cant, data, rep = _case(noise=False)
    f0 = cant.modes(5)[0]
    assert np.max(np.abs(f0 / data.frequencies_hz - 1)) < 1e-3          # within the assumed 0.1 %
    assert rep.chi2_before <= rep.chi2_critical                           # the case this test is about
    assert rep.status == "converged"
    assert (rep.effect.kind, rep.effect.location) == ("support_spring", (0, "rz"))
    assert abs(rep.effect.magnitude / 2e6 - 1) < 1e-4


def test_the_same_effect_in_noisy_data_without_std_is_not_named():
    _, _, rep = _case(noise=True)
    assert rep.effect is None and "no missing effect" in rep.message
    assert "candidates were fitted as well: none has the evidence" in rep.message


def _beam_ball(noise):
    """The 648-DOF tet beam of the discovery tests with a soft ball (r 0.12 at (1.8, 0.2, 0.05), E x 0.6:
    29 tets) far out on the span, 6 modes at 24 sensors, data without standard deviations."""
    from conftest import tet_beam_ball
    beam, els, E, sensors = tet_beam_ball([1.8, 0.2, 0.05], 0.12, 0.6)
    kw = dict(noise=0.01, frequency_noise=0.001, seed=0) if noise else {}
    data = su.ModalData.from_model(beam.with_parameters(E=E), modes=range(6), dofs=sensors, **kw)
    data = dataclasses.replace(data, shape_std=None, frequency_std=None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return beam, els, su.discover(beam, data)


def test_a_soft_ball_within_the_assumed_noise_is_named_on_noise_free_data():
    """chi2 24.5 of the start is below its critical value under the assumed noise; the region fit
    removes nearly all of it, which is the evidence: named, one piece, its centre inside the truth,
    at the truth's strength; the status says where the fit ended."""
    from skfem_update.discovery.geometry import components, inside_patch, patch_centre
    beam, els, rep = _beam_ball(noise=False)
    assert rep.chi2_before <= rep.chi2_critical
    e = rep.effect
    assert e is not None and e.kind == "regional_stiffness_change"
    loc = np.asarray(e.location)
    assert len(components(beam, loc)) == 1 and inside_patch(beam, els, patch_centre(beam, loc)[0])
    assert len(set(loc) & set(els)) / len(set(loc) | set(els)) >= 0.8
    assert rep.chi2_after <= 1e-6 * rep.chi2_before
    assert rep.status in ("converged", "stalled") and (rep.status == "converged") == rep.converged


def test_the_ball_in_one_percent_noise_without_std_is_not_named():
    """The same ball under 1 % shape noise (no std given): the effect is below the noise; a patch that
    fits a quarter of the noise's misfit somewhere else is not named."""
    _, _, rep = _beam_ball(noise=True)
    assert rep.effect is None and "no missing effect" in rep.message
