"""Trial points without an eigen-solution: a Rayleigh-Ritz model around one evaluated point.

The stages of the region search (:mod:`skfem_update.methods.refine`) test trial steps -- a
Levenberg-Marquardt damping ladder, halved batches of boundary moves -- and each test has been a
full eigen-solution of the trial model (a third of one iteration's factorizations at 2e4 DOF).
Most trials only decide *which* of a few steps to take. Around an evaluated point with modes
``Phi`` (eigenvalues ``Lam``) the modes of a nearby trial model ``(K, M)`` lie, to high accuracy,
in the span of ``Phi`` and one combined-approximations layer (Kirsch): ``A^-1 (K Phi - M Phi Lam)``,
the residual of the base modes in the trial model, solved with a factorization ``A`` of a nearby
``K - s M`` (:class:`HeldFactor`: the model family's kept shift-invert factorization when one is
held, as on 3D meshes, else one made once per stage and reused by all its trials; it only
preconditions the basis, the projection is exact). A Rayleigh-Ritz projection of the trial
model on that basis gives its modes; the residual follows from them exactly as
:meth:`ModalPropertyResidual.at_model <skfem_update.objective.ModalPropertyResidual.at_model>`
computes it (the same pairing by tracking, the same degenerate-space alignment).

Cost per trial: the assembly of the trial's K and M (as the full evaluation), one block solve of
``k`` right-hand sides with the held factorization, and dense algebra on ``2 k`` columns; no
factorization (beyond the stage's one, where the family holds none), no Lanczos iteration. The
reduced points are marked ``state=REDUCED``; they are never a Jacobian's base point, never
reported and never accepted: a trial the reduced model rejects by a clear margin is not evaluated
further, every other trial is decided by a full eigen-solution (:func:`screened_first`), and when
the full solution rejects a trial the reduced model accepted, the skipped trials are evaluated in
full as before. The search's path is then the one without the reduced model wherever the clear
rejections are right; what changes is the eigen-solutions spent on trials that fail.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import scipy.linalg as sla

from ..correlation import align_degenerate
from ..objective import Point, modal_property_residual, paired_modes

if TYPE_CHECKING:
    import scipy.sparse as sp

    from ..objective import ModalPropertyResidual

__all__ = ["REDUCED", "HeldFactor", "RitzTrials", "screened_first"]

#: ``Point.state`` of a point evaluated on the reduced model (never a base point)
REDUCED = "reduced"


#: combined-approximation layers of the reduced basis: the first carries the base modes' residual
#: in the trial model, each further one a term of the Neumann series of the shift (the sensor
#: shapes' first-order change weights the higher modes by ``1 / (lam_j - lam_i)``, one layer by
#: ``1 / (lam_j - s)``)
LAYERS = 2


class HeldFactor:
    """The factorization the reduced models of one stage solve with: the model family's kept
    shift-invert factorization (of whichever of the family's points it was last renewed at: it
    only preconditions the basis) when it is held and not released, else one of
    ``K - s M`` made at the first base point that needs it (``s`` below its lowest eigenvalue) and
    kept for the stage's later base points (``close()`` frees it); ``counters["reduced_factorizations"]``
    counts the ones made."""

    def __init__(self, counters: dict):
        self.counters, self.own = counters, None

    def solve_for(self, point: Point, lam: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """A solve with a factorization of a ``K - s M`` near ``point``'s model."""
        state = point.model.eigen_state(create=False) if hasattr(point.model, "eigen_state") else None
        F = None if state is None else state.factor
        if F is not None and not getattr(F, "released", False):
            return F.solve          # the family's, at whichever of its points it was last renewed
        if self.own is None:
            from ..linalg.factor import Factorization, SingularMatrix, resolve_solver
            from ..linalg.pattern import combine

            K, M = point.model.K(), point.model.M()
            shift = -0.1 * float(max(np.min(lam), 0.0)) - 1e-9 * float(np.mean(np.abs(K.diagonal())))
            A = combine(K, M, 1.0, -shift).tocsc()
            route = resolve_solver("auto", A.shape[0])
            try:
                self.own = Factorization(A, route, spd=route == "pardiso", refine=0)
            except SingularMatrix:
                self.own = Factorization(A, route, refine=0)
            self.counters["reduced_factorizations"] = self.counters.get("reduced_factorizations", 0) + 1
        return self.own.solve

    def close(self) -> None:
        """Free the factorization made here (a family's kept one is not touched)."""
        if self.own is not None:
            self.own.free()
        self.own = None

    def __enter__(self) -> HeldFactor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RitzTrials:
    """Reduced evaluations ``at(x)`` of trial points near the evaluated ``point`` of ``prob``.

    ``held``: the :class:`HeldFactor` whose factorization of a nearby ``K - s M`` the basis is
    solved with (see the module doc); use :meth:`build`."""

    def __init__(self, prob: ModalPropertyResidual, point: Point, lam: np.ndarray, V: np.ndarray, held: HeldFactor):
        self.prob, self.point, self.lam, self.V, self.held = prob, point, lam, V, held
        self.n_trials = 0

    def _solve(self, B):
        # taken per call: the family's kept factorization may be renewed or freed between trials
        return self.held.solve_for(self.point, self.lam)(B)

    @classmethod
    def build(cls, prob: Any, point: Point, held: HeldFactor) -> RitzTrials | None:
        """The reduced model around ``point`` (its kept modes, a solve from ``held``), or None: not a
        modal-property objective, a reduced point, or no kept solution at the point."""
        kept = getattr(prob, "kept", None)
        if kept is None or point is None or point.model is None or getattr(point, "state", None) == REDUCED:
            return None
        got = kept(point.model)
        if got is None:
            return None
        _, lam_all, V, _ = got
        lam = np.asarray(lam_all[:V.shape[1]], dtype=float)
        return cls(prob, point, lam, V, held)

    def basis(self, K: sp.spmatrix | sp.sparray, M: sp.spmatrix | sp.sparray) -> np.ndarray:
        """M-orthonormal basis of [Phi, W_1, ..., W_L] for the trial ``(K, M)``: ``W_1 = A^-1 (K Phi -
        M Phi Lam)``, ``W_{l+1} = A^-1 M W_l`` (:data:`LAYERS`)."""
        MV = M @ self.V
        n, k = self.V.shape
        W = np.asarray(self._solve(K @ self.V - MV * self.lam[None, :])).reshape(n, k)
        blocks = [self.V, W]
        for _ in range(LAYERS - 1):
            W = np.asarray(self._solve(M @ W)).reshape(n, k)
            blocks.append(W)
        T = np.hstack(blocks)
        G = T.T @ (M @ T)
        G = 0.5 * (G + G.T)
        mu, Q = np.linalg.eigh(G)
        keep = mu > 1e-12 * mu.max()
        return T @ (Q[:, keep] / np.sqrt(mu[keep])[None, :])

    def at(self, x: np.ndarray) -> Point:
        """The trial point at ``x`` from the Rayleigh-Ritz modes (``state=REDUCED``)."""
        from ..linalg.threads import single_thread_blas

        # tall-skinny products: BLAS threads spin on them on a shared machine (linalg.eigen)
        with single_thread_blas():
            return self._at(x)

    def _at(self, x):
        prob, near = self.prob, self.point
        x = np.asarray(x, dtype=float)
        m = prob.ps.model_at(x, prob.mass)
        K, M = m.K(), m.M()
        T = self.basis(K, M)
        Kr = T.T @ (K @ T)
        k = self.V.shape[1]
        mu, Y = sla.eigh(0.5 * (Kr + Kr.T), subset_by_index=(0, min(k, Kr.shape[0]) - 1))
        Vr = T @ Y
        f = np.sqrt(np.maximum(mu, 0.0)) / (2 * np.pi)
        lam, Vsel, j = paired_modes(f, Vr, prob.data, prob.rows, near.shapes, near.model.M(), by=prob.start_pairing)
        if prob.align_degenerate:
            Vr = align_degenerate((2 * np.pi * f) ** 2, Vr, j, prob.rows, prob.data.shapes[:, prob.flex])
            Vsel = Vr[:, j]
        self.n_trials += 1
        r = modal_property_residual(lam, Vsel, prob.data, prob.rows, prob.wf, prob.ws)
        return Point(x=x, r=r, model=None, shapes=None, state=REDUCED)


#: a reduced trial counts as clearly rejected, and is not checked, when its residual norm exceeds
#: the acceptance limit's by more than this fraction of its own change from the base point (the
#: reduced residual's error along real trials of the 2e3 edge plate at two layers: 3-5 % of that
#: change on the boundary moves, 5-18 % on the relaxation's steps; ``docs/notes/relax11.md``)
CLEAR_MARGIN = 0.25


def screened_first(prob: Any, point: Point, make_x: Callable[[int], np.ndarray | None], n: int,
                   accept: Callable[[Point, int], bool], limit: Callable[[int], float], counters: dict,
                   held: HeldFactor | None,
                   allow_full: Callable[[], bool] = lambda: True) -> tuple[Point | None, int, int]:
    """The first of the trials ``make_x(0) ... make_x(n - 1)`` that ``accept`` takes, with fewer
    eigen-solutions: each trial is evaluated on the reduced model around ``point`` first; one the
    reduced model clearly rejects (its residual norm above ``sqrt(limit(k))`` by more than
    :data:`CLEAR_MARGIN` of its change) is skipped, every other one is evaluated in full and decided
    there. When the full evaluation rejects a trial the reduced model accepted, the trials
    skipped so far are evaluated in full after all, in order (the path without the reduced model).
    Without a reduced model (``held`` None, or none at hand) every trial is evaluated in full.

    ``make_x(k)`` may return None: trial ``k`` is skipped. ``accept(pt, k)``: whether trial ``k``'s
    evaluated point is taken; ``limit(k)``: the cost below which it is (for the margin);
    ``allow_full()``: whether one more full eigen-solution is within the budget. Returns (the
    accepted full point or None, its index or -1, full eigen-solutions spent). Every trial decided,
    in full or skipped, is charged as one eigen-solution to ``counters["eigensolutions"]`` (the
    budget's ledger, which ``allow_full`` reads) as it is decided: the budget then ends each
    stage where it ends without the reduced model, and the saving shows in the objective's own
    count of eigen-solutions;
    ``counters["reduced_trials"]`` counts the reduced evaluations, ``counters["reduced_skips"]``
    the trials skipped, ``counters["reduced_misses"]`` the reduced acceptances the full
    evaluation rejected."""
    rz = None if held is None else RitzTrials.build(prob, point, held)
    full: dict[int, Point] = {}
    spent = [0]

    def evaluate(k, x):
        if not allow_full():
            return False
        full[k] = prob.at(x, near=point)
        spent[0] += 1
        counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
        return True

    for k in range(n if rz is not None else 0):
        x = make_x(k)
        if x is None:
            continue
        try:
            rp = rz.at(x)
        except (ValueError, np.linalg.LinAlgError):
            break                                # the reduced pairing failed: the full path decides
        counters["reduced_trials"] = counters.get("reduced_trials", 0) + 1
        said = accept(rp, k)
        gap = np.sqrt(rp.cost) - np.sqrt(max(limit(k), 0.0))
        if not said and gap > CLEAR_MARGIN * float(np.linalg.norm(rp.r - point.r)):
            if not allow_full():
                return None, -1, spent[0]
            # charged to the budget as the eigen-solution it replaces: the stages stop where they
            # would without the reduced model (the objective counts what was computed)
            counters["eigensolutions"] = counters.get("eigensolutions", 0) + 1
            counters["reduced_skips"] = counters.get("reduced_skips", 0) + 1
            continue
        if not evaluate(k, x):
            return None, -1, spent[0]
        if accept(full[k], k):
            return full[k], k, spent[0]
        if said:
            counters["reduced_misses"] = counters.get("reduced_misses", 0) + 1
            break
    else:
        if rz is not None:
            return None, -1, spent[0]            # every trial decided
    for k in range(n):
        if k not in full:
            x = make_x(k)
            if x is None:
                continue
            if not evaluate(k, x):
                return None, -1, spent[0]
        if accept(full[k], k):
            return full[k], k, spent[0]
    return None, -1, spent[0]
