"""A damaged region in a scikit-fem plane-stress plate, found by the default ``su.update`` call.

The plate (2 x 1, clamped along x = 0, E = 1, nu = 0.3, rho = 1, P1 triangles) has a compact patch
of elements whose Young's modulus is 40 % lower in the truth ("measured") model than in the
analytical one. The truth patch is a disk of ``patch_elements`` triangles around a seeded random
centre; the analytical model knows nothing of it. "Measured": the lowest ``n_modes`` modes of the
truth at ``n_sensors`` translational DOF (ux and uy at a regular grid of nodes), noise-free or with
``noise``. The updater sees the analytical model and the data only; one parameter per element (E).

``build_case(ndofs=20400)`` is the 20,400-DOF case of the scale issue (120 x 84 cells, 20,160
elements, a 300-element patch, 6 modes, 38 sensors).

Run: ``python examples/localize_plate.py [out_dir] [ndofs]``.
"""
import sys
from dataclasses import dataclass

import numpy as np
import skfem

import skfem_update as su
from skfem_update.methods.regions import grow, share_inside


@dataclass
class Case:
    truth: su.ParametricModel
    model: su.ParametricModel
    data: su.ModalData
    patch: np.ndarray                # truth: damaged element indices (0-based)
    change: float                    # truth: relative change of E in the patch


def plate(nx: int, ny: int, length: float = 2.0, height: float = 1.0, order: int = 1):
    """The analytical plate model: nx x ny rectangles split in two triangles (P1, or P2 with
    ``order=2``), clamped at x = 0."""
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, length, nx + 1), np.linspace(0, height, ny + 1))
    elem = {1: skfem.ElementTriP1, 2: skfem.ElementTriP2}[int(order)]()
    basis = skfem.Basis(mesh, skfem.ElementVector(elem))
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def grid_for(ndofs: int, aspect: float = 120 / 84):
    """(nx, ny) whose free DOF count 2 nx (ny + 1) is closest to ``ndofs`` at the given aspect."""
    best = None
    for ny in range(2, 2000):
        nx = max(2, int(round(ndofs / (2 * (ny + 1)))))
        err = abs(2 * nx * (ny + 1) - ndofs) / ndofs + 0.2 * abs(np.log(nx / ny / aspect))
        if best is None or err < best[0]:
            best = (err, nx, ny)
    return best[1], best[2]


def disk_patch(model, n_elements: int, rng, where: str = "interior") -> np.ndarray:
    """The ``n_elements`` elements nearest a seeded random centre.

    ``where``: "interior" (the centre at least a patch radius from the edges), "edge" (the centre
    on the bottom edge y = 0, a half disk), "corner" (the free-end bottom corner, a quarter disk),
    "root" (on the bottom edge within the clamped fifth of the length, where the stresses are
    largest), or "two" (two disjoint disks of half the elements each, in the left and right halves).
    """
    c = model.points[model.cells].mean(axis=1)
    lo, hi = model.points.min(axis=0), model.points.max(axis=0)
    if where == "two":
        half = n_elements // 2
        left = c[:, 0] < 0.5 * (lo[0] + hi[0])
        out = []
        for side, k in ((left, half), (~left, n_elements - half)):
            sub = model.points[model.cells[side]].mean(axis=1)
            slo, shi = sub.min(axis=0), sub.max(axis=0)
            r = np.sqrt(k / side.sum() * np.prod(shi - slo) / np.pi)
            centre = slo + r + rng.random(2) * np.maximum(shi - slo - 2 * r, 0.0)
            idx = np.flatnonzero(side)
            out.append(idx[np.argsort(np.linalg.norm(c[idx] - centre, axis=1))[:k]])
        return np.sort(np.concatenate(out))
    r = np.sqrt(n_elements / model.nelements * np.prod(hi - lo) / np.pi)
    if where == "interior":
        centre = lo + r + rng.random(2) * (hi - lo - 2 * r)
    elif where == "edge":
        centre = np.array([lo[0] + 2 * r + rng.random() * (hi[0] - lo[0] - 4 * r), lo[1]])
    elif where == "corner":
        centre = np.array([hi[0], lo[1]])
    elif where == "root":
        centre = np.array([lo[0] + r + rng.random() * 0.2 * (hi[0] - lo[0]), lo[1]])
    else:
        raise ValueError(f"where must be 'interior', 'edge', 'corner', 'root' or 'two', got {where!r}")
    return np.sort(np.argsort(np.linalg.norm(c - centre, axis=1))[:n_elements])


def sensor_grid(model, n_sensors: int):
    """ux and uy at a regular grid of free nodes (n_sensors / 2 nodes)."""
    n_nodes = n_sensors // 2
    lo, hi = model.points.min(axis=0), model.points.max(axis=0)
    aspect = (hi - lo)[0] / (hi - lo)[1]
    ny = max(1, int(round(np.sqrt(n_nodes / aspect))))
    nx = int(np.ceil(n_nodes / ny))
    xs = lo[0] + (hi - lo)[0] * (np.arange(nx) + 1) / nx
    ys = lo[1] + (hi - lo)[1] * (np.arange(ny) + 0.5) / ny
    targets = np.array([(x, y) for y in ys for x in xs])[:n_nodes]
    nodes = [int(np.argmin(np.linalg.norm(model.points - t, axis=1))) for t in targets]
    return [(n, d) for n in dict.fromkeys(nodes) for d in ("ux", "uy")]


def build_case(ndofs: int = 20400, patch_elements: int = 300, change: float = -0.4, n_modes: int = 6,
               n_sensors: int = 38, noise: float = 0.0, seed: int = 0, where: str = "interior",
               aspect: float | None = None, frequency_noise: float | None = None, order: int = 1) -> Case:
    """The case at about ``ndofs`` free DOF (``aspect``: length / height of the plate, default 2;
    the patch placed by ``where``, see :func:`disk_patch`; ``order`` 2: P2 triangles on the grid
    of about ``ndofs`` / 4 P1 DOF). With ``noise`` > 0 the data carry standard deviations:
    ``noise`` on the shapes, ``frequency_noise`` (default noise / 10) on the frequencies."""
    rng = np.random.default_rng(seed)
    length = 2.0 if aspect is None else 1.0 * aspect
    if ndofs == 20400 and aspect is None and order == 1:
        nx, ny = 120, 84
    else:
        nx, ny = grid_for(ndofs if order == 1 else ndofs // 4, aspect=120 / 84 * length / 2.0)
    model = plate(nx, ny, length=length, order=order)
    patch = disk_patch(model, patch_elements, rng, where)
    E = model.parameters["E"].copy()
    E[patch] *= 1.0 + change
    truth = model.with_parameters(E=E)
    fn = (noise / 10 if frequency_noise is None else frequency_noise) if noise else 0.0
    data = su.ModalData.from_model(truth, modes=range(n_modes), dofs=sensor_grid(model, n_sensors),
                                   noise=noise, frequency_noise=fn, seed=seed)
    return Case(truth=truth, model=model, data=data, patch=patch, change=change)


def ring(model, elements: np.ndarray, rings: int = 1) -> np.ndarray:
    """``elements`` grown by ``rings`` layers of node-adjacent elements."""
    return grow(model, elements, rings)


def patch_share(model, change: np.ndarray, patch: np.ndarray) -> float:
    """Share of sum |dE| inside the truth patch grown by one ring."""
    return share_inside(model, change, patch, rings=1)


def run(case: Case, **kw):
    return su.update(case.model, case.data, parameters=["E"], **kw)


def main(out="reports/localize_plate", ndofs=20400):
    case = build_case(int(ndofs))
    res = run(case)
    s = res.summary()
    share = patch_share(case.model, res.changes["E"], case.patch)
    print(f"{case.model.ndofs} DOF, {case.model.nelements} elements; method {res.method}: "
          f"share of |dE| in the patch (+1 ring) {100 * share:.1f} %; max frequency error "
          f"{100 * s['max_frequency_error_before']:.3f} % -> {100 * s['max_frequency_error_after']:.2e} %; "
          f"{res.seconds:.1f} s")
    su.report(res, out)
    return res


if __name__ == "__main__":
    main(*sys.argv[1:])
