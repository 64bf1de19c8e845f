"""Missing-effect discovery on the paper's structures: each effect is hidden from the workflow.

For every case a *truth* model is built from the analytical one with one effect added, its modes
are traced at sensors chosen on the **analytical** model by effective independence
(``su.place_sensors``: cantilever 8 transverse DOF for the 5 lowest modes; truss 8 translational
DOF for the 6 lowest flexible modes), and ``su.discover(analytical, data)`` gets only the
analytical model and that ``ModalData``. The truth is used afterwards, to print what was hidden.

Cases (inch, lbf, s for the paper's structures, passed as ``units=("lbf", "in")``; SI for the plate):

- ``root_spring``: cantilever (``su.paper_cantilever2d``) whose clamp at node 0 is really a
  rotational spring k = 5e4 lbf in/rad (first frequency -1.9 %).
- ``root_spring_noisy``: the same with 1 % shape noise and 0.2 % frequency noise.
- ``added_mass``: cantilever with a 0.005 lbf s^2/in point mass at node 14 (7.7 % of the beam).
- ``stiffness_loss``: cantilever with E of element 6 at 70 %.
- ``missing_member``: truss (``su.paper_truss``) without element 23 (paper member 24).
- ``missing_member_noisy``: the same with 1 % shape noise and 0.2 % frequency noise.
- ``truss_stiffness_loss``: truss with E of element 30 at 60 %.
- ``truss_weak_stiffness_loss``: truss with E of element 12 at 60 % (frequencies move <= 0.55 %).
- ``sensor_on_fixed_dof``: cantilever whose root really sits on a vertical spring k = 2e3 lbf/in,
  with a sensor on (0, "uy"), a DOF the analytical model fixes.
- ``root_spring_and_mass``: the root spring and the added mass at once (two effects).
- ``semi_rigid_joint``: a three-span continuous beam on rollers whose element 15 (row 14) is held
  at node 15 by a rotational spring of 0.3 x its 4EI/L (a semi-rigid joint, ``with_joint_release``).
- ``global_stiffness_loss``: the same beam with every E at 95 % (a global change; modal data cannot
  tell it from every rho +5.3 %).
- ``no_effect``: cantilever data from the analytical model itself, 1 % shape and 0.5 % frequency noise.
- ``plate_elastic_edge``: a plane-stress plate (scikit-fem MeshTri, 40 x 10 squares, clamped at x = 0)
  whose clamp is really a distributed spring in ux and uy, k = 5e10 N/m per m.
- ``plate_regional_loss``: the same plate with E -40 % over 2 % of the area (x in [1.2, 1.4], top edge).

Run: ``python examples/discover_hidden_effects.py [out_dir]`` (default ``reports/discover``): one
report folder per case (``su.report``) and ``discover_hidden_effects.json`` with the numbers.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

import skfem_update as su
from skfem_update.model.skeletal import mass_group, spring_group, with_joint_release

NOISE = dict(noise=0.01, frequency_noise=0.002, seed=7)


def cantilever_sensors(model):
    return su.place_sensors(model, 8, modes=range(5), candidates=[(i, "uy") for i in range(1, 21)])


def truss_sensors(model):
    return su.place_sensors(model, 8, modes=range(3, 9))


def plate():
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2.0, 41), np.linspace(0, 0.5, 11))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    fixed = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 7e10, "rho": 2700.0},
                                         fixed_dofs=fixed)


def plate_cases():
    from skfem_update.discovery.library import library
    p = plate()
    rule = lambda m: su.place_sensors(m, 12, modes=range(6))          # noqa: E731
    edge = [c for c in library(p, ["elastic_support"], with_directions=False)
            if c.key == ("elastic_support", ("x = 0", "ux+uy"))][0]
    c = np.asarray(p.points)[np.asarray(p.cells)].mean(axis=1)
    els = np.flatnonzero((np.abs(c[:, 0] - 1.3) < 0.1) & (c[:, 1] > 0.4))
    E = p.parameters["E"].copy()
    E[els] *= 0.6
    return [("plate_elastic_edge", p, edge.build(5e10), range(6), rule, {},
             dict(kind="elastic_support", location=["x = 0", "ux+uy"], magnitude=5e10), ("N", "m")),
            ("plate_regional_loss", p, p.with_parameters(E=E), range(6), rule, {},
             dict(kind="regional_stiffness_change", location=els.tolist(), magnitude=-0.4), ("N", "m"))]


def cases():
    """(name, analytical, truth, modes, sensor rule, noise, what was hidden[, units])."""
    cant = su.paper_cantilever2d()
    truss = su.paper_truss()
    out = []
    k = 5.0e4
    spring = cant.with_released([(0, "rz")]).with_group(
        spring_group("root", [cant.full_dof(0, "rz")], k=k, param="k_root"))
    hidden = dict(kind="support_spring", location=[0, "rz"], magnitude=k)
    out.append(("root_spring", cant, spring, range(5), cantilever_sensors, {}, hidden))
    out.append(("root_spring_noisy", cant, spring, range(5), cantilever_sensors, NOISE, hidden))
    m = 0.005
    mass = cant.with_group(mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], m,
                                      param="m_pm"))
    out.append(("added_mass", cant, mass, range(5), cantilever_sensors, {},
                dict(kind="added_mass", location=[14], magnitude=m)))
    E = cant.parameters["E"].copy()
    E[6] *= 0.7
    out.append(("stiffness_loss", cant, cant.with_parameters(E=E), range(5), cantilever_sensors, {},
                dict(kind="stiffness_change", location=[6], magnitude=-0.3)))
    A = truss.parameters["A"].copy()
    A[23] = 0.0
    gone = truss.with_parameters(A=A)
    hidden = dict(kind="missing_member", location=[23], magnitude=-1.0)
    out.append(("missing_member", truss, gone, range(3, 9), truss_sensors, {}, hidden))
    out.append(("missing_member_noisy", truss, gone, range(3, 9), truss_sensors, NOISE, hidden))
    E = truss.parameters["E"].copy()
    E[30] *= 0.6
    out.append(("truss_stiffness_loss", truss, truss.with_parameters(E=E), range(3, 9), truss_sensors, {},
                dict(kind="stiffness_change", location=[30], magnitude=-0.4)))
    E = truss.parameters["E"].copy()
    E[12] *= 0.6
    out.append(("truss_weak_stiffness_loss", truss, truss.with_parameters(E=E), range(3, 9), truss_sensors, {},
                dict(kind="stiffness_change", location=[12], magnitude=-0.4)))
    kv = 2.0e3
    vert = cant.with_released([(0, "uy")]).with_group(spring_group("v", [cant.full_dof(0, "uy")], k=kv, param="kv"))
    out.append(("sensor_on_fixed_dof", cant, vert, range(5), lambda m: [(0, "uy")] + list(cantilever_sensors(m)), {},
                dict(kind="support_spring", location=[0, "uy"], magnitude=kv)))
    both = spring.with_group(mass_group("pm", [[cant.full_dof(14, "ux"), cant.full_dof(14, "uy")]], m,
                                        param="m_pm"))
    out.append(("root_spring_and_mass", cant, both, range(5), cantilever_sensors, {},
                [dict(kind="added_mass", location=[14], magnitude=m),
                 dict(kind="support_spring", location=[0, "rz"], magnitude=k)]))
    out.append(("no_effect", cant, cant, range(5), cantilever_sensors,
                dict(noise=0.01, frequency_noise=0.005, seed=3), dict(kind=None)))
    x = np.linspace(0.0, 300.0, 31)
    beam = su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(30), np.arange(1, 31)], E=3.0e7, A=4.0, I=2.0, rho=7.3e-4,
                      fixed=[(0, "ux"), (0, "uy"), (10, "uy"), (20, "uy"), (30, "uy")])
    beam_sensors = lambda m: su.place_sensors(m, 8, modes=range(5), candidates=[(i, "uy") for i in range(31)  # noqa: E731
                                                                              if i % 10])
    kj = 0.3 * 4 * 3.0e7 * 2.0 / 10.0
    out.append(("semi_rigid_joint", beam, with_joint_release(beam, 15, 14, k=kj), range(5), beam_sensors, {},
                dict(kind="joint_flexibility", location=[15, 14], magnitude=kj)))
    out.append(("global_stiffness_loss", beam, beam.with_parameters(E=0.95 * beam.parameters["E"]), range(5),
                beam_sensors, {}, dict(kind="global_stiffness_change", location=[], magnitude=-0.05)))
    return out + plate_cases()


def _overlap(rep, hidden, model):
    """Area overlap (IoU) of a named region with the hidden one (None when not both regional)."""
    if rep.effect is None or not isinstance(hidden, dict) or not str(hidden.get("kind")).startswith("regional") \
            or not rep.effect.kind.startswith("regional"):
        return None
    from skfem_update.discovery.library import element_sizes
    a, b = set(rep.effect.location), set(hidden["location"])
    sz = element_sizes(model)
    return float(sz[list(a & b)].sum() / sz[list(a | b)].sum())


def main(out="reports/discover"):
    out = Path(out)
    table = {}
    for name, analytical, truth, modes, rule, noise, hidden, *units in cases():
        data = su.ModalData.from_model(truth, modes=modes, dofs=rule(analytical), **noise)
        t0 = time.perf_counter()
        # sees only the analytical model and the data
        rep = su.discover(analytical, data, units=units[0] if units else ("lbf", "in"))
        sec = time.perf_counter() - t0
        su.report(rep, out / name, title=f"discovery: {name}")
        s = rep.summary()
        row = dict(hidden=hidden, found=None if rep.effect is None else rep.effect.summary(),
                   effect=s["effect"], effects=s["effects"], fixed_dof_sensors=s["fixed_dof_sensors"],
                   heldout=None if not rep.candidates else rep.candidates[0].get("heldout"), seconds=sec,
                   chi2_before=rep.chi2_before, chi2_after=rep.chi2_after,
                   max_frequency_error_before=s["max_frequency_error_before"],
                   max_frequency_error_after=s["max_frequency_error_after"],
                   mac_before=s["mac_before"], mac_after=s["mac_after"], noise=noise,
                   explained=rep.explained, verdict=rep.verdict, region_overlap=_overlap(rep, hidden, analytical))
        table[name] = row
        print(f"{name:22s} found: {' + '.join(s['effects']) or s['effect']}")
        print(f"{'':22s} max |freq error| {100 * row['max_frequency_error_before']:.3f} % -> "
              f"{100 * row['max_frequency_error_after']:.2e} %, min MAC {min(s['mac_before']):.5f} -> "
              f"{min(s['mac_after']):.5f}, {sec:.1f} s"
              + ("" if row["region_overlap"] is None
                 else f", region overlap with the truth {row['region_overlap']:.2f}"))
    out.mkdir(parents=True, exist_ok=True)
    (out / "discover_hidden_effects.json").write_text(json.dumps(table, indent=2, default=str))
    return table


if __name__ == "__main__":
    main(*sys.argv[1:2])
