"""The one Gauss-Newton step (``bounded_step``) and the one acceptance loop (``first_decrease``)."""
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from skfem_update.optimize.solvers import bounded_step, first_decrease, tsvd_solve


def _problem(rng, m, n):
    A = rng.standard_normal((m, n))
    r = 3.0 * rng.standard_normal(m)
    x = rng.uniform(-0.2, 0.2, n)
    lo, hi = np.full(n, -0.5), np.full(n, 0.5)
    return A, r, x, lo, hi


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("m,n", [(12, 3), (30, 8), (9, 9)])
def test_bounded_step_is_the_box_constrained_minimizer(seed, m, n):
    """Full-rank problems with active bounds: the step equals scipy's BVLS solution (the unique
    minimizer of |A dx + r| with lo <= x + dx <= hi), not only a feasible point."""
    A, r, x, lo, hi = _problem(np.random.default_rng(seed), m, n)
    dx, rank = bounded_step(A, r, x, lo, hi)
    ref = lsq_linear(A, A @ x - r, bounds=(lo, hi), method="bvls", tol=1e-14).x - x
    assert np.all(x + dx >= lo - 1e-15) and np.all(x + dx <= hi + 1e-15)
    f = lambda d: float(np.sum((A @ d + r) ** 2))      # noqa: E731
    assert f(dx) <= f(ref) * (1 + 1e-10) + 1e-14
    np.testing.assert_allclose(dx, ref, atol=1e-9)
    assert 0 <= rank <= n


def test_bounded_step_without_active_bounds_is_the_tsvd_solution():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((10, 4)) @ np.diag([1.0, 1.0, 1e-3, 1e-9])
    r = 1e-3 * rng.standard_normal(10)
    dx, rank = bounded_step(A, r, np.zeros(4), -np.full(4, 1e6), np.full(4, 1e6), rcond=1e-6)
    ref, rank_ref = tsvd_solve(A, r, 1e-6)
    np.testing.assert_allclose(dx, ref, rtol=1e-12, atol=1e-15)
    assert rank == rank_ref == 3


def test_damped_step_solves_the_levenberg_marquardt_equations():
    """(A^T A + mu diag(s)^2) dx = -A^T r when no bound is active."""
    rng = np.random.default_rng(2)
    A, r = rng.standard_normal((15, 5)), rng.standard_normal(15)
    s, mu = rng.uniform(0.5, 2.0, 5), 0.3
    dx, _ = bounded_step(A, r, np.zeros(5), -np.full(5, 1e6), np.full(5, 1e6), rcond=0.0, damping=mu, scale=s)
    ref = -np.linalg.solve(A.T @ A + mu * np.diag(s ** 2), A.T @ r)
    np.testing.assert_allclose(dx, ref, rtol=1e-10)


def test_start_outside_the_box_is_moved_onto_it():
    A = np.eye(2)
    dx, _ = bounded_step(A, np.zeros(2), np.array([2.0, 0.0]), -np.ones(2), np.ones(2))
    np.testing.assert_allclose(np.array([2.0, 0.0]) + dx, [1.0, 0.0])


def test_empty_step():
    dx, rank = bounded_step(np.zeros((3, 0)), np.ones(3), np.zeros(0), np.zeros(0), np.zeros(0))
    assert dx.size == 0 and rank == 0


def test_first_decrease_accepts_the_first_lower_and_keeps_the_best():
    costs = [5.0, 4.0, 0.5, 0.1]
    acc, best, k = first_decrease(lambda i: i, lambda i: costs[i], 1.0, 4)
    assert (acc, best, k) == (2, 2, 3)
    acc, best, k = first_decrease(lambda i: i, lambda i: [5.0, 3.0, np.nan][i], 1.0, 3)
    assert acc is None and best == 1 and k == 3
    acc, _, _ = first_decrease(lambda i: i, lambda i: 1.0, 1.0, 2, accept_equal=True)
    assert acc == 0
    assert first_decrease(lambda i: i, lambda i: 0.0, 1.0, 0) == (None, None, 0)


@pytest.mark.parametrize("seed", range(20))
def test_bounded_step_reaches_the_minimum_of_an_underdetermined_box_problem(seed):
    """More parameters than equations (SB-EBE's zoomed systems): the minimizer is not unique, its
    cost is; the step attains it within the box."""
    A, r, x, lo, hi = _problem(np.random.default_rng(100 + seed), 5, 8)
    dx, _ = bounded_step(A, 10.0 * r, x, lo, hi)
    ref = lsq_linear(A, A @ x - 10.0 * r, bounds=(lo, hi), method="bvls", tol=1e-14).x - x
    f = lambda d: float(np.sum((A @ d + 10.0 * r) ** 2))      # noqa: E731
    assert np.all(x + dx >= lo - 1e-15) and np.all(x + dx <= hi + 1e-15)
    assert f(dx) == pytest.approx(f(ref), rel=1e-9, abs=1e-12)
