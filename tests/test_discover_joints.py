"""Semi-rigid joints on portal frames: discover names the joint, also when the release is strong.

A joint release is linear in the compliance 1/k only for mild releases; the linearized screening
then ranks a strong one low among the frame's joints. On small models every joint release gets a
nonlinear fit (a frame has a few dozen joint sites, each fit takes milliseconds). Before, on a
3 x 3 portal with member 12's end at node 9 held by k = 0.12 x 4EI/L, discover named a joint at
node 7 plus a second effect (``max_iter``, chi2 1.9e4 against a critical 99.6).
"""
import warnings

import pytest

import skfem_update as su
from skfem_update.model.skeletal import with_joint_release

from test_pairing_few_sensors import portal      # the 3 x 3 portal frame


@pytest.mark.parametrize("noise", [0, 1])
def test_a_strong_joint_release_is_named(noise):
    X, m, fixed = portal()
    model = su.frame2d(X, m, E=2.1e11, A=0.01, I=8e-5, rho=7850.0, fixed=fixed)
    truth = with_joint_release(model, 9, 12, k=2e6)             # 4EI/L = 1.68e7
    dofs = su.place_sensors(model, 10, modes=range(6))
    kw = dict(noise=0.01, frequency_noise=0.002, seed=0) if noise else {}
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = su.discover(model, data)
    assert rep.status == "converged"
    assert len(rep.effects) == 1
    e = rep.effects[0]
    assert e.kind == "joint_flexibility" and tuple(e.location) == (9, 12)
    assert e.magnitude == pytest.approx(2e6, rel=1e-6 if not noise else 0.3)
