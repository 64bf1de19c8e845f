"""Statuses of short stops over changes the data can and cannot fix (docs/notes/ident13.md).

One line per case: method, status, changed parameters, rank of the whitened Jacobian over them (over
the regions for ``method="regions"``), independent measured numbers, identifiable, wall seconds; then
the start of ``status_reason``. Noise-free unless said; the truths are separate models.

    python benchmarks/status_short_stops.py [plate] [cantilever] [regions]

The statuses of another version of the package: put it first on ``PYTHONPATH`` (e.g. a ``git archive``
of an older commit unpacked in /tmp); the cases are built by ``heldout_probes`` next to this file.
"""
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import heldout_probes as hp  # noqa: E402

import skfem_update as su  # noqa: E402


def run(label, model, data, **kw):
    t0 = time.time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, **kw)
    i = res.identifiability or {}
    print(f"{label}: {res.method} | {res.status} | changed {i.get('n_changed')} rank {i.get('rank')} "
          f"n_data {i.get('n_data')} identifiable {i.get('identifiable')} | {time.time() - t0:.1f} s", flush=True)
    print("    " + res.status_reason[:300], flush=True)


def plates():
    """P1 plates 2 x 1 clamped at x = 0, E x 0.6 in 6 triangles; E of every element (or of the far half)
    updated by the element-level modal fit from 2-3 modes at 4-6 sensors; the greedy selection beside."""
    cases = [(10, 5, 2, 4, 0, None, {}), (16, 8, 3, 6, 0, None, {}), (16, 8, 3, 6, 0, None, dict(max_iter=2)),
             (10, 5, 2, 4, 0, None, dict(method="greedy")), (10, 5, 2, 4, 0, 1.0, {}), (10, 5, 3, 5, 1, 1.0, {}),
             (10, 5, 3, 5, 1, 1.0, dict(max_iter=3)), (16, 8, 2, 5, 0, 1.2, {})]
    for nx, ny, nm, ns, seed, xcut, kw in cases:
        plate = hp._plate_p1(nx, ny)
        rng = np.random.default_rng(seed)
        c = hp.centroids(plate)
        centre = [0.2, 0.5] if xcut else [rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.7)]
        data = su.ModalData.from_model(hp.changed(plate, "E", hp.nearest(plate, centre, 6), 0.6), modes=range(nm),
                                       dofs=hp.free_sensors(plate, ns, rng))
        els = {} if xcut is None else dict(elements={"E": np.flatnonzero(c[:, 0] > xcut)})
        kw = dict(dict(method="modal"), **kw)
        run(f"plate {plate.nelements} el, {nm} modes at {ns} sensors, seed {seed}, "
            f"{'all elements' if xcut is None else f'x > {xcut}'}, {kw}", plate, data, parameters=["E"], **els, **kw)


def cantilever():
    """The 20-element cantilever of tests/test_status.py (E4 x 0.7): element-level modal fits cut short,
    stalls over identifiable changes; with 1 % / 0.1 % noise and standard deviations."""
    truth = su.paper_cantilever2d()
    E = truth.parameters["E"].copy()
    E[3] *= 0.7
    model = truth.with_parameters(E=truth.parameters["E"])
    sens = [(i, "uy") for i in (4, 8, 12, 16, 20)]
    data = su.ModalData.from_model(truth.with_parameters(E=E), modes=range(4), dofs=sens)
    for kw in [dict(method="modal", max_iter=1), dict(method="modal"), dict(method="sbebe", max_iter=3),
               dict(elements={"E": [15]}), dict(method="modal", elements={"E": [14, 15, 16, 17, 18, 19]})]:
        run(f"cantilever 4 modes at 5 sensors {kw}", model, data, parameters=["E"], **kw)
    few = su.ModalData.from_model(truth.with_parameters(E=E), modes=range(2), dofs=sens[1:])
    run("cantilever 2 modes at 4 sensors, the 12 free-end elements, modal", model, few, parameters=["E"],
        elements={"E": list(range(8, 20))}, method="modal")
    noisy = su.ModalData.from_model(truth.with_parameters(E=E), modes=range(4), dofs=sens, noise=0.01,
                                    frequency_noise=0.001, seed=3)
    for kw in [dict(), dict(method="modal"), dict(method="modal", max_iter=1), dict(elements={"E": [15]})]:
        run(f"cantilever noisy (std given) {kw}", model, noisy, parameters=["E"], **kw)


def regions():
    """The plates of ``heldout_round5.py mesh-scale`` (E -40 % in x 2/3..1, y 1/3..2/3; 6 modes at 20
    sensors drawn from ``default_rng(seed)``), 900 and 3,600 triangles, the default call."""
    import skfem
    for nx, seed in [(30, 0), (60, 1)]:
        mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, nx // 2 + 1))
        model = hp.continuum(mesh, skfem.ElementTriP1(), lambda b: hp.on(b, 0, 0.0))
        c = hp.centroids(model)
        patch = np.flatnonzero((c[:, 0] > 2 / 3) & (c[:, 0] < 1) & (c[:, 1] > 1 / 3) & (c[:, 1] < 2 / 3))
        dofs = hp.free_sensors(model, 20, np.random.default_rng(seed))
        data = su.ModalData.from_model(hp.changed(model, "E", patch, 0.6), modes=range(6), dofs=dofs)
        run(f"ms:{nx}:{seed} ({model.nelements} triangles), default call", model, data, parameters=["E"])


if __name__ == "__main__":
    which = sys.argv[1:] or ["plate", "cantilever", "regions"]
    for name, fn in (("plate", plates), ("cantilever", cantilever), ("regions", regions)):
        if name in which:
            fn()
