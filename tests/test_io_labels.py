"""Odd real-world layouts of .mat and CSV exports: sensor labels with signed directions, struct variables,
frequencies in rad/s."""
import os

import numpy as np
import pytest
import scipy.io as sio

from skfem_update.data.io import DataFileError, read_csv, read_mat
from skfem_update.data.io.labels import parse_direction, parse_dof_label

S = np.array([[1.0, 0.5], [0.2, -1.0], [0.3, 0.1]])


@pytest.mark.parametrize("text, want", [
    ("12:+X", ((12, "ux"), 1)), ("12+X", ((12, "ux"), 1)), ("12X-", ((12, "ux"), -1)), ("pt12:-RZ", ((12, "rz"), -1)),
    ("12:uy", ((12, "uy"), 1)), ("12:-3", ((12, "uz"), -1)), ("Point 7:+Z", ((7, "uz"), 1)), ("7.Z", ((7, "uz"), 1)),
    ("3:RX+", ((3, "rx"), 1)), ("node12:-y", ((12, "uy"), -1)), ("  5:+4 ", ((5, "rx"), 1)),
])
def test_sensor_labels(text, want):
    assert parse_dof_label(text) == want


@pytest.mark.parametrize("text", ["12:ZZ", "x", "12:+-X", "12", "12:7", "+X-", "", "12:+X:3"])
def test_sensor_labels_refused_with_the_forms_read(text):
    with pytest.raises(ValueError, match=r"is not a node number and a direction: '12:\+X', .* UFF direction code"):
        parse_dof_label(text)


def test_directions():
    assert parse_direction("-Z") == ("uz", -1) and parse_direction("uy") == ("uy", 1)
    assert parse_direction("x", bare=False) is None and parse_direction("X", bare=False) == ("ux", 1)
    assert parse_direction("theta z") is None and parse_direction("u") is None


def test_mat_sensor_labels_cell_and_char(tmp_path):
    p = os.fspath(tmp_path / "lab.mat")
    sio.savemat(p, {"freqExp": [[1.0, 2.0]], "psiExp_m": S, "cell": np.array(["1:+X", "2:-Z", "pt3 Y"], dtype=object),
                    "char": np.array(["1:+X", "2:-Z", "3:+Y"])})
    for var in ("cell", "char"):
        d = read_mat(p, dofs=var)
        assert d.dofs == ((1, "ux"), (2, "uz"), (3, "uy"))
        np.testing.assert_array_equal(d.shapes, S * np.array([[1.0], [-1.0], [1.0]]))
        assert d.notes == ((f"measured DOF from the 3 sensor labels of variable {var!r}; 1 measure along a "
                            "negative axis: their rows are negated"),)
    d = read_mat(p, dofs=["1:+X", "2:+Z", "3:+2"])
    np.testing.assert_array_equal(d.shapes, S)
    with pytest.raises(ValueError, match="dof_map maps integer DOF indices, but variable 'cell' names the measured"):
        read_mat(p, dofs="cell", dof_map=lambda i: (i, "u"))
    sio.savemat(p, {"freqExp": [[1.0, 2.0]], "psiExp_m": S, "bad": np.array(["1:+X", "2:-Q", "3:+Y"], dtype=object)})
    with pytest.raises(DataFileError, match=r"lab.mat, variable 'bad', entry 2: sensor label '2:-Q' is not a node"):
        read_mat(p, dofs="bad")


def test_mat_struct_fields_and_rad_s(tmp_path):
    p = os.fspath(tmp_path / "s.mat")
    sio.savemat(p, {"modal": {"freq": np.array([1.0, 2.0]), "shapes": S, "dof": np.array([3, 7, 9])},
                    "omega": 2 * np.pi * np.array([1.0, 2.0])})
    d = read_mat(p, frequencies="modal.freq", shapes="modal.shapes", dofs="modal.dof")
    assert d.dofs == (2, 6, 8)
    np.testing.assert_array_equal(d.frequencies_hz, [1.0, 2.0])
    np.testing.assert_allclose(read_mat(p, frequencies="omega", frequency_unit="rad/s", shapes="modal.shapes",
                                        dofs="modal.dof").frequencies_hz, [1.0, 2.0], rtol=1e-15)
    with pytest.raises(DataFileError, match=r"variable 'modal': frequencies must be a numeric array, got a struct with "
                                            r"fields \['freq', 'shapes', 'dof'\] \(name one as 'modal.freq'\)"):
        read_mat(p, frequencies="modal", shapes="modal.shapes", dofs="modal.dof")
    with pytest.raises(DataFileError, match=r"variable 'modal': struct has no field 'fre' \(fields: \['freq'"):
        read_mat(p, frequencies="modal.fre", shapes="modal.shapes", dofs="modal.dof")
    with pytest.raises(DataFileError, match=r"variable 'omega': is not a struct, so it has no field 'x'"):
        read_mat(p, frequencies="omega.x", shapes="modal.shapes", dofs="modal.dof")
    with pytest.raises(ValueError, match="frequency_unit must be 'Hz' or 'rad/s'"):
        read_mat(p, frequencies="omega", frequency_unit="1/s", shapes="modal.shapes", dofs="modal.dof")


def test_csv_signed_directions(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("node,dof,m1,m2\nfrequency_hz,,1.5,3\n1,+Z,1.0,0.5\n2,Y-,0.25,-1\n3,ux,0.1,0.0\n4,X,0.3,0.2\n")
    d = read_csv(p)
    assert d.dofs == ((1, "uz"), (2, "uy"), (3, "ux"), (4, "ux"))
    np.testing.assert_array_equal(d.shapes, [[1.0, 0.5], [-0.25, 1.0], [0.1, 0.0], [0.3, 0.2]])
    assert d.notes == (("dof names of test software read as model DOF: '+Z' -> uz, 'Y-' -> uy, 'X' -> ux; 1 rows "
                        "measured along a negative axis are negated"),)
    p.write_text("node,dof,m1\nfrequency_hz,,1.5\n1,+Z,1.0\n1,uz,0.5\n")
    with pytest.raises(DataFileError, match=r"line 4: DOF \(1, 'uz'\) is listed twice \(also on line 3\)"):
        read_csv(p)
