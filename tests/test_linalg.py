"""Pseudoinverses and the priority solve of eqs. (13)-(14) (tpsm_envs.supervisor.linalg).

Expected values come from the defining formulas (eq. 14 in both forms, the
SVD), from an independent null-space-basis solution of the hierarchical least
squares, and from properties of eq. (13): level i is never disturbed by the
levels below it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tpsm_envs.supervisor.linalg import DEFAULT_RTOL, damped_pinv, pinv, priority_solve


def with_singular_values(rng, m, n, s):
    """A random (m, n) matrix with the given singular values."""
    u, _ = np.linalg.qr(rng.standard_normal((m, m)))
    v, _ = np.linalg.qr(rng.standard_normal((n, n)))
    k = len(s)
    return u[:, :k] @ np.diag(s) @ v[:, :k].T


def null_basis(a, rtol=1e-10):
    """Orthonormal basis of the null space of a, shape (n, n - rank)."""
    if a.shape[0] == 0:
        return np.eye(a.shape[1])
    _, s, vt = np.linalg.svd(a)
    rank = int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0
    return vt[rank:].T


def hierarchical_reference(levels):
    """Eq. (13) with exact pseudoinverses, solved independently: at each level,
    the minimum-norm least-squares correction within the null space of the
    levels above (explicit basis Z of that null space)."""
    n = levels[0][0].shape[1]
    x = np.zeros(n)
    z = np.eye(n)
    for a, b in levels:
        if a.shape[0] == 0 or z.shape[1] == 0:
            continue
        y = np.linalg.lstsq(a @ z, b - a @ x, rcond=1e-10)[0]
        x = x + z @ y
        z = z @ null_basis(a @ z)
    return x


def random_levels(rng, n, sizes):
    return [(rng.standard_normal((m, n)), rng.standard_normal(m)) for m in sizes]


# --------------------------------------------------------------------- pinv / eq. 14
def test_pinv_is_moore_penrose_for_full_rank():
    rng = np.random.default_rng(0)
    for shape in [(3, 5), (5, 3), (4, 4)]:
        h = rng.standard_normal(shape)
        p = pinv(h)
        np.testing.assert_allclose(h @ p @ h, h, atol=1e-12)
        np.testing.assert_allclose(p @ h @ p, p, atol=1e-12)
        np.testing.assert_allclose((h @ p).T, h @ p, atol=1e-12)
        np.testing.assert_allclose((p @ h).T, p @ h, atol=1e-12)


def test_pinv_rank_tolerance_drops_round_off_singular_values():
    rng = np.random.default_rng(1)
    h = with_singular_values(rng, 3, 5, [2.0, 1e-3, 1e-11])
    p = pinv(h)  # DEFAULT_RTOL = 1e-8: 1e-11 / 2 is below it
    assert DEFAULT_RTOL == 1e-8
    assert np.linalg.norm(p, 2) == pytest.approx(1e3, rel=1e-6)
    # Without the tolerance the round-off direction is inverted.
    assert np.linalg.norm(pinv(h, rtol=0.0), 2) > 1e10


@pytest.mark.parametrize("shape", [(3, 6), (6, 3), (4, 4)])
def test_damped_pinv_equals_both_forms_of_eq_14(shape):
    rng = np.random.default_rng(14)
    h = rng.standard_normal(shape)
    m, n = shape
    for lam in (1e-3, 0.1, 2.0):
        form1 = h.T @ np.linalg.inv(h @ h.T + lam**2 * np.eye(m))
        form2 = np.linalg.inv(h.T @ h + lam**2 * np.eye(n)) @ h.T
        np.testing.assert_allclose(form1, form2, atol=1e-10)
        np.testing.assert_allclose(damped_pinv(h, lam), form1, atol=1e-10)


def test_damped_pinv_tends_to_pinv_as_lambda_goes_to_zero():
    rng = np.random.default_rng(15)
    h = with_singular_values(rng, 3, 6, [3.0, 1.0, 0.5])
    exact = np.linalg.pinv(h)
    errors = [np.linalg.norm(damped_pinv(h, lam) - exact) for lam in (1e-1, 1e-2, 1e-3, 1e-4)]
    assert all(b < a for a, b in itertools.pairwise(errors))
    # The error is O(lambda^2 / s_min^3): about 1e-8 / 0.125 at lambda = 1e-4.
    assert errors[-1] < 1e-6
    np.testing.assert_allclose(damped_pinv(h, 0.0), exact, atol=1e-12)


def test_damped_pinv_is_bounded_on_a_rank_deficient_matrix():
    rng = np.random.default_rng(16)
    h = with_singular_values(rng, 4, 6, [1.0, 1e-6, 1e-9])  # nearly rank 1
    for lam in (1e-3, 1e-2, 0.1):
        p = damped_pinv(h, lam)
        assert np.all(np.isfinite(p))
        # max_s s / (s^2 + lambda^2) = 1 / (2 lambda).
        assert np.linalg.norm(p, 2) <= 1.0 / (2.0 * lam) * (1 + 1e-9)
    # lambda = 0 is the exact pseudoinverse at any rank (found by a review: the formula's
    # singular system gave a matrix 0.83 away from it, or a LinAlgError)
    deficient = with_singular_values(rng, 4, 6, [2.0, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(damped_pinv(deficient, 0.0), np.linalg.pinv(deficient, rcond=1e-8), atol=1e-12)
    np.testing.assert_array_equal(damped_pinv(np.zeros((2, 3)), 0.0), np.zeros((3, 2)))
    np.testing.assert_allclose(damped_pinv(np.diag([1.0, 1e-9]), 0.0), np.diag([1.0, 1e9]))  # full rank: exact


def test_pinv_and_damped_pinv_of_empty_matrices():
    assert pinv(np.zeros((0, 4))).shape == (4, 0)
    assert damped_pinv(np.zeros((0, 4)), 0.1).shape == (4, 0)
    np.testing.assert_array_equal(pinv(np.zeros((2, 3))), np.zeros((3, 2)))


# ---------------------------------------------------------------- priority_solve
def test_feasible_level_1_is_met_exactly_without_damping():
    rng = np.random.default_rng(21)
    for _ in range(10):
        a1, b1 = rng.standard_normal((3, 7)), rng.standard_normal(3)
        levels = [(a1, b1), *random_levels(rng, 7, [5, 7])]
        sol = priority_solve(levels, damping=0.0)
        np.testing.assert_allclose(a1 @ sol.x, b1, atol=1e-10)
        np.testing.assert_allclose(sol.residuals[0], 0.0, atol=1e-10)
        np.testing.assert_allclose(sol.partial[0], np.linalg.pinv(a1) @ b1, atol=1e-10)


def test_feasible_level_1_with_damping_is_met_to_lambda_squared_over_s_squared():
    """With eq. (14) the residual is ``sum_i lambda^2 / (s_i^2 + lambda^2) (u_i . b) u_i``."""
    rng = np.random.default_rng(22)
    for lam in (1e-3, 1e-2):
        a1 = with_singular_values(rng, 3, 7, [2.0, 1.0, 0.2])
        b1 = rng.standard_normal(3)
        sol = priority_solve([(a1, b1), *random_levels(rng, 7, [4])], damping=lam)
        res = np.linalg.norm(sol.residuals[0])
        s_min, s_max = 0.2, 2.0
        assert res <= lam**2 / (s_min**2 + lam**2) * np.linalg.norm(b1) * (1 + 1e-6)
        assert res >= lam**2 / (s_max**2 + lam**2) * np.linalg.norm(b1) * (1 - 1e-6)


def test_solution_matches_an_independent_hierarchical_least_squares():
    rng = np.random.default_rng(23)
    for sizes in ([2, 3, 4], [3, 3], [1, 2, 2, 5]):
        levels = random_levels(rng, 6, sizes)
        sol = priority_solve(levels, damping=0.0)
        np.testing.assert_allclose(sol.x, hierarchical_reference(levels), atol=1e-9)


@pytest.mark.parametrize("damping", [0.0, 0.01, (0.0, 0.1, 0.1, 0.1)])
def test_lower_levels_do_not_disturb_higher_ones(damping):
    """The level-i residual is unchanged when the levels below i are replaced."""
    rng = np.random.default_rng(24)
    n = 7
    for _ in range(5):
        levels = random_levels(rng, n, [2, 3, 2, 4])
        sol = priority_solve(levels, damping=damping)
        for i in range(len(levels) - 1):
            other = levels[: i + 1] + random_levels(rng, n, [3, 5, 1][: len(levels) - i - 1])
            sol2 = priority_solve(other, damping=damping)
            for k in range(i + 1):
                np.testing.assert_allclose(sol2.residuals[k], sol.residuals[k], atol=1e-9)


@pytest.mark.parametrize("damping", [0.0, 0.01])
def test_lower_levels_do_not_disturb_higher_ones_when_a_projected_level_is_rank_deficient(damping):
    """Level 2 repeats a row of level 1, so ``A_2 N_1`` has a zero singular value
    (in floating point: a round-off one, ~1e-16). It must not be inverted: level
    1 must stay met and the solution bounded (NOTES, Detail 1)."""
    rng = np.random.default_rng(25)
    n = 6
    a1, b1 = rng.standard_normal((2, n)), rng.standard_normal(2)
    a2 = np.vstack([a1[0], rng.standard_normal((2, n))])
    b2 = rng.standard_normal(3)
    sol = priority_solve([(a1, b1), (a2, b2)], damping=damping)
    alone = priority_solve([(a1, b1)], damping=damping)
    np.testing.assert_allclose(sol.residuals[0], alone.residuals[0], atol=1e-9)
    assert sol.ranks.tolist() == [2, 2]
    assert np.linalg.norm(sol.x) < 1e3
    if damping == 0.0:
        levels = [(a1, b1), (a2, b2)]
        np.testing.assert_allclose(sol.x, hierarchical_reference(levels), atol=1e-9)


def test_projector_is_symmetric_idempotent_and_annihilates_the_levels():
    rng = np.random.default_rng(26)
    n = 8
    levels = random_levels(rng, n, [2, 3])
    for m in (1, 2):
        proj = priority_solve(levels[:m], damping=0.01).projector
        np.testing.assert_allclose(proj, proj.T, atol=1e-12)
        np.testing.assert_allclose(proj @ proj, proj, atol=1e-12)
        for a, _ in levels[:m]:
            np.testing.assert_allclose(a @ proj, 0.0, atol=1e-12)
        # Its trace is the dimension of the remaining null space.
        assert np.trace(proj) == pytest.approx(n - (2 if m == 1 else 5), abs=1e-9)
    # Independent formula for one level: I - A^+ A.
    a1 = levels[0][0]
    np.testing.assert_allclose(priority_solve(levels[:1]).projector, np.eye(n) - np.linalg.pinv(a1) @ a1, atol=1e-12)


def test_rank_is_reported_with_the_rank_tolerance():
    rng = np.random.default_rng(27)
    n = 6
    a1 = with_singular_values(rng, 4, n, [1.0, 0.5, 1e-12])  # 4 rows, rank 2 numerically
    a2 = rng.standard_normal((5, n))
    sol = priority_solve([(a1, rng.standard_normal(4)), (a2, rng.standard_normal(5))], damping=0.01)
    assert sol.ranks.tolist() == [2, 4]
    np.testing.assert_allclose(sol.projector, np.zeros((n, n)), atol=1e-10)
    # rtol is relative to |A_1|_F = sqrt(1.25): 0.6 * 1.118 lies between the singular values 0.5 and 1.
    loose = priority_solve([(a1, rng.standard_normal(4))], damping=0.01, rtol=0.6)
    assert loose.ranks.tolist() == [1]


def test_damped_solution_on_an_inconsistent_rank_deficient_level_is_bounded():
    """Two contradictory rows (a x = 1 and a x = -1) plus a nearly parallel one:
    the damped solution stays below ``|b| / (2 lambda)`` instead of blowing up."""
    rng = np.random.default_rng(28)
    a = rng.standard_normal(5)
    a /= np.linalg.norm(a)
    a1 = np.vstack([a, a, a + 1e-9 * rng.standard_normal(5)])
    b1 = np.array([1.0, -1.0, 50.0])
    for lam in (1e-3, 1e-2, 0.1):
        sol = priority_solve([(a1, b1), (np.eye(5), np.zeros(5))], damping=lam)
        assert np.all(np.isfinite(sol.x))
        assert np.linalg.norm(sol.partial[0]) <= np.linalg.norm(b1) / (2 * lam) * (1 + 1e-9)
        assert sol.ranks[0] == 1


def test_empty_levels_change_nothing():
    rng = np.random.default_rng(29)
    n = 5
    (a1, b1), (a3, b3) = random_levels(rng, n, [2, 4])
    empty = (np.zeros((0, n)), np.zeros(0))
    with_empty = priority_solve([(a1, b1), empty, (a3, b3)], damping=0.01)
    without = priority_solve([(a1, b1), (a3, b3)], damping=0.01)
    np.testing.assert_allclose(with_empty.x, without.x, atol=1e-14)
    np.testing.assert_allclose(with_empty.partial[1], with_empty.partial[0])
    assert with_empty.ranks.tolist() == [2, 0, 3]
    assert with_empty.residuals[1].shape == (0,)
    first_empty = priority_solve([empty, (a1, b1)], damping=0.0)
    np.testing.assert_allclose(first_empty.x, np.linalg.pinv(a1) @ b1, atol=1e-12)
    np.testing.assert_allclose(first_empty.partial[0], 0.0)
    all_empty = priority_solve([empty], damping=0.0)
    np.testing.assert_array_equal(all_empty.x, np.zeros(n))
    np.testing.assert_array_equal(all_empty.projector, np.eye(n))


def test_priority_solve_rejects_bad_input():
    with pytest.raises(ValueError):
        priority_solve([])
    with pytest.raises(ValueError):
        priority_solve([(np.eye(3), np.zeros(2))])
    with pytest.raises(ValueError):
        priority_solve([(np.eye(3), np.zeros(3)), (np.eye(4), np.zeros(4))])
    with pytest.raises(ValueError):
        priority_solve([(np.eye(3), np.zeros(3))], damping=-0.1)
    with pytest.raises(ValueError):
        priority_solve([(np.eye(3), np.zeros(3))], damping=np.nan)
    # found by a review: a raw IndexError and a NumPy broadcast error before
    with pytest.raises(ValueError, match=r"^level 1: A must be a matrix \(m, n\), got shape \(3,\)$"):
        priority_solve([(np.ones(3), np.zeros(1))])
    with pytest.raises(ValueError, match=r"^damping: give one value or one per level \(2\), got \[0.1, 0.1, 0.1\]$"):
        priority_solve([(np.eye(3), np.zeros(3)), (np.eye(3), np.zeros(3))], damping=[0.1, 0.1, 0.1])


def test_pinv_with_zero_tolerance_drops_exact_zero_singular_values():
    """rtol = 0 treats singular values at or below 0 as zero (the docstring's rule),
    instead of inverting an exact zero into inf (a mutation audit: `>` vs `>=`)."""
    p = pinv(np.array([[2.0, 0.0], [0.0, 0.0]]), rtol=0.0)
    assert np.all(np.isfinite(p))
    np.testing.assert_array_equal(p, [[0.5, 0.0], [0.0, 0.0]])
