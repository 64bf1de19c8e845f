"""An effect within the *assumed* noise of data that carry no standard deviations.

Without standard deviations, discover assumes 0.1 % frequency / 1 % shape noise. A stiff root spring
that moves the cantilever's frequencies by a few hundredths of a percent is within that, and discover
used to answer "no missing effect" without a search, also on noise-free data that the spring fits
exactly. It now searches and names an effect only when it fits the data to the noise-free floor.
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
    assert "candidates were fitted as well: none fits them to the noise-free floor" in rep.message
