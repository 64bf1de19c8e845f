"""What the fifth round of held-out probes found (benchmarks/heldout_round5.py, docs/notes/probe9.md).

* A mode measured twice in two noisy takes (std given) passed the fixed 0.1 % / MAC 0.999 check and the
  update ended with members at -100 % and +900 %: two takes equal within their standard deviations are
  now the same mode, refused up front; distinct close modes are not.
* Frequencies in rad/s given as Hz, or a model in an inconsistent unit set (E in MPa, rho in kg/m^3):
  every paired frequency a common large factor off; the update now says so (warning and
  ``method_reason``) with the factor and the likely cause.
* ``skfem-update run FOLDER``: "case file not found" for a folder that exists; now a folder holding one
  ``.toml`` runs it, none or several is bad input naming what it holds.
"""
import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import skfem_update as su

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def frame(E=E0, rho=RHO):
    """A 2-bay 2-storey portal frame, columns clamped at the ground."""
    x, y = np.meshgrid(np.arange(3) * 4.0, np.arange(3) * 3.0)
    X = np.c_[x.ravel(), y.ravel()]
    idx = np.arange(9).reshape(3, 3)
    m = []
    for j in (1, 2):
        m += [[idx[j - 1, i], idx[j, i]] for i in range(3)] + [[idx[j, i], idx[j, i + 1]] for i in range(2)]
    return su.frame2d(X, np.array(m), E=E, A=A0, I=I0, rho=rho, fixed=[0, 1, 2])


DOFS = [(3, "ux"), (4, "uy"), (5, "ux"), (6, "uy"), (7, "ux"), (8, "uy"), (8, "ux")]


def _two_takes(seed):
    truth = frame(E=np.r_[np.full(5, E0), 0.7 * E0, np.full(4, E0)])
    a = su.ModalData.from_model(truth, modes=range(5), dofs=DOFS, noise=0.01, frequency_noise=0.001, seed=seed)
    b = su.ModalData.from_model(truth, modes=range(5), dofs=DOFS, noise=0.01, frequency_noise=0.001, seed=seed + 50)
    return a, b


def test_a_mode_measured_twice_in_noisy_takes_is_refused():
    """Two takes of mode 2 (each with its noise and std) appended to the data: a ValueError naming the
    pair, for every seed tried (the fixed check alone missed those whose takes differ by more than
    0.1 % in frequency); the takes without std stay under the fixed check only."""
    refused = 0
    for seed in range(6):
        a, b = _two_takes(seed)
        d = su.ModalData(frequencies_hz=np.r_[a.frequencies_hz, b.frequencies_hz[1]],
                         shapes=np.c_[a.shapes, b.shapes[:, 1]], dofs=a.dofs,
                         shape_std=np.c_[a.shape_std, b.shape_std[:, 1]],
                         frequency_std=np.r_[a.frequency_std, b.frequency_std[1]])
        with pytest.raises(ValueError, match=r"'mode 2' and 'mode 6' are the same mode"):
            su.update(frame(), d, parameters=["E"])
        refused += 1
    assert refused == 6


def test_distinct_modes_with_std_are_not_taken_for_one():
    """The noisy data of the same frame with every mode once (std given): no refusal, and the update
    finds the changed member."""
    a, _ = _two_takes(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(frame(), a, parameters=["E"])
    assert int(np.argmax(np.abs(res.changes["E"]))) == 5


@pytest.mark.parametrize("factor, words", [(2 * np.pi, "rad/s given as Hz"), (1e3, "other units"),
                                           (1.0 / (2 * np.pi), "Hz given as rad/s")])
def test_a_common_units_factor_on_every_frequency_is_said(factor, words):
    """Noise-free data of the frame with every frequency x ``factor``: the warning and
    ``res.method_reason`` name the factor and the likely units cause."""
    truth = frame(E=np.r_[np.full(5, E0), 0.7 * E0, np.full(4, E0)])
    d = su.ModalData.from_model(truth, modes=range(5), dofs=DOFS)
    d = dataclasses.replace(d, frequencies_hz=d.frequencies_hz * factor)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        res = su.update(frame(), d, parameters=["E"])
    msgs = [str(w.message) for w in said if "units" in str(w.message)]
    assert msgs and words in msgs[0]
    import re
    said_factor = float(re.search(r"frequencies are ([0-9.e+-]+) x", msgs[0]).group(1))
    assert abs(said_factor / factor - 1) < 0.05            # the model is not the truth: a few % off
    assert "units" in res.method_reason


def test_a_model_error_is_not_called_a_units_mismatch():
    """Every E of the model 30 % low (a uniform model error, frequency ratio 1.2): no units words."""
    d = su.ModalData.from_model(frame(), modes=range(5), dofs=DOFS)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        res = su.update(frame(E=0.7 * E0), d, parameters=["E"])
    assert not [w for w in said if "units" in str(w.message)]
    assert "units" not in res.method_reason


def test_the_cli_takes_a_case_folder(tmp_path):
    """A folder holding one case file is that case; none or several: BadInput naming the folder."""
    from skfem_update.cli import BadInput, _case_file
    case = tmp_path / "case"
    case.mkdir()
    with pytest.raises(BadInput, match=r"is a folder, not a case file, and holds no \.toml"):
        _case_file(case)
    (case / "a.toml").write_text("x = 1\n")
    assert _case_file(case) == case / "a.toml"
    (case / "b.toml").write_text("x = 1\n")
    with pytest.raises(BadInput, match=r"holding 2 case files \(a\.toml, b\.toml\)"):
        _case_file(case)
    assert _case_file(Path(case / "a.toml")) == case / "a.toml"


@pytest.mark.parametrize("how, words", [("deg", "rotations in degrees"), ("mm", "translations in mm")])
def test_shapes_whose_rows_mix_units_are_said(how, words):
    """Sensors ux / uy / rz on the frame, the rz rows in degrees (or the ux / uy rows in mm): the warning
    and ``method_reason`` say the rows mix units; the same data in m and rad say nothing."""
    truth = frame(E=np.r_[np.full(5, E0), 0.7 * E0, np.full(4, E0)])
    dofs = [(3, "ux"), (4, "rz"), (5, "uy"), (6, "ux"), (7, "rz"), (8, "ux"), (8, "rz")]
    d = su.ModalData.from_model(truth, modes=range(5), dofs=dofs)
    rot = np.array([lab[1] == "rz" for lab in d.dofs])
    c = np.where(rot, 180 / np.pi, 1.0) if how == "deg" else np.where(rot, 1.0, 1e3)
    for data, expect in ((dataclasses.replace(d, shapes=d.shapes * c[:, None]), True), (d, False)):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            res = su.update(frame(), data, parameters=["E"])
        msgs = [str(w.message) for w in said if "mix units" in str(w.message)]
        assert bool(msgs) == expect and ("mix units" in res.method_reason) == expect
        if expect:
            assert words in msgs[0]


def test_discover_sees_a_point_mass_tie_at_the_mirror_site():
    """A 3-bay 2-storey portal, 3,000 kg at node 7 (the right end of the first floor), 2 modes at
    2 sensors: noise-free, the mass is named at node 7 (the mirror node 4 fits almost as well: both
    are fitted); with 0.2 % frequency noise the two tie and none is named (not_identifiable)."""
    x, y = np.meshgrid(np.arange(4) * 4.0, np.arange(3) * 3.0)
    X = np.c_[x.ravel(), y.ravel()]
    idx = np.arange(12).reshape(3, 4)
    m = []
    for j in (1, 2):
        m += [[idx[j - 1, i], idx[j, i]] for i in range(4)] + [[idx[j, i], idx[j, i + 1]] for i in range(3)]
    model = su.frame2d(X, np.array(m), E=E0, A=A0, I=I0, rho=RHO, fixed=[0, 1, 2, 3])
    truth = model.with_group(su.mass_group("a", [[model.full_dof(7, "ux"), model.full_dof(7, "uy")]], [3000.0]))
    dofs = [(4, "uy"), (5, "ux")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = su.discover(model, su.ModalData.from_model(truth, modes=range(2), dofs=dofs))
        assert [(e.kind, tuple(e.location)) for e in rep.effects] == [("added_mass", (7,))]
        assert rep.status == "converged"
        noisy = su.ModalData.from_model(truth, modes=range(2), dofs=dofs, noise=0.01, frequency_noise=0.002, seed=1)
        rep = su.discover(model, noisy)
    assert rep.status == "not_identifiable" and not rep.effects
    assert {tuple(t["location"]) for t in rep.ties} >= {(4,), (7,)}
