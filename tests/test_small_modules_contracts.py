"""Contracts of four small modules: the argument checks (tpsm_envs._checks),
the speed auto-regulation of eqs. (42)-(44), the pseudoinverses of eq. (14)
and the priority solve of eq. (13), and the engine choice (tpsm_envs.backends).

Expected values come from the docstrings, the paper's equations and
independent computations (NumPy's pinv), never from the code's own output.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import wall_scenario

import tpsm_envs
from tpsm_envs._checks import (
    amplitude_ceiling,
    as_flag,
    damping_levels,
    is_number,
    nonnegative,
    positive,
    real_array,
)
from tpsm_envs.backends import make_engine
from tpsm_envs.engine import ReferenceEngine
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.supervisor.autoregulation import repeated_violation, update_speed_factor
from tpsm_envs.supervisor.linalg import damped_pinv, pinv, priority_solve


# ------------------------------------------------------------------ _checks
@pytest.mark.parametrize("value", [1 + 0j, np.complex128(2.0), np.array(1.5 + 0j)])
def test_complex_numbers_are_not_numbers(value):
    assert not is_number(value)
    with pytest.raises(ConfigurationError) as err:
        positive("gain", value)
    assert err.value.parameter == "gain"


@pytest.mark.parametrize("value", [np.array([2.0]), [2.0], np.ones((1, 1))])
def test_arrays_of_one_number_are_not_numbers(value):
    assert not is_number(value)
    with pytest.raises(ConfigurationError) as err:
        positive("gain", value)
    assert err.value.parameter == "gain"


@pytest.mark.parametrize(
    "value",
    [
        [1.0, True],  # a bool in a list of numbers, read by NumPy as 1.0
        [[1.0, 2.0], [3.0, False]],  # ... also nested
        np.array([True, False]),  # a boolean array
        [np.array([True, False]), [1.0, 2.0]],  # ... also as a row among numbers
        [np.array(True), 0.1],  # ... or a 0-d one
        [1.0, 2j],  # a complex number
        "1.0",
        None,
        [[1.0], [2.0, 3.0]],  # ragged
    ],
)
def test_real_array_refuses_what_is_not_real_numbers(value):
    assert real_array(value) is None


def test_real_array_reads_numbers_and_nested_sequences():
    out = real_array([[1, 2], (3.5, np.float32(4.0))])
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [[1.0, 2.0], [3.5, 4.0]])


@pytest.mark.parametrize("value", [2, -1, np.int64(3), 0.5, 1.0, "True", None])
def test_as_flag_refuses_what_is_not_a_bool_or_0_or_1(value):
    with pytest.raises(ConfigurationError) as err:
        as_flag("flag", value)
    assert err.value.parameter == "flag"


@pytest.mark.parametrize("value, expected", [(True, True), (np.bool_(False), False), (1, True), (np.int8(0), False)])
def test_as_flag_accepts_bools_and_0_and_1(value, expected):
    assert as_flag("flag", value) is expected


@pytest.mark.parametrize("value", [0, 0.0, -1e-300, np.inf, np.nan, True])
def test_positive_means_finite_and_strictly_above_zero(value):
    with pytest.raises(ConfigurationError) as err:
        positive("gain", value)
    assert err.value.parameter == "gain"


@pytest.mark.parametrize("value", [-1e-300, np.inf, -np.inf, np.nan, False])
def test_nonnegative_means_finite_and_at_least_zero(value):
    with pytest.raises(ConfigurationError) as err:
        nonnegative("gain", value)
    assert err.value.parameter == "gain"


def test_nonnegative_and_positive_accept_their_boundaries():
    assert nonnegative("gain", 0) == 0.0 and isinstance(nonnegative("gain", np.int64(0)), float)
    assert positive("gain", 5e-324) == 5e-324


def test_amplitude_ceiling_is_a_finite_number_at_least_one():
    assert amplitude_ceiling(1) == 1.0
    for bad in (0.999, 0.0, np.inf, np.nan, True):
        with pytest.raises(ConfigurationError) as err:
            amplitude_ceiling(bad)
        assert err.value.parameter == "max_amplitude"


@pytest.mark.parametrize(
    "value", [[], [[0.1]], [0.1, -0.1], np.nan, [0.1, np.inf], [0.1, True], [np.array(True), 0.1], "0.1"]
)
def test_damping_levels_refuses_bad_damping(value):
    with pytest.raises(ConfigurationError) as err:
        damping_levels(value)
    assert err.value.parameter == "damping"


def test_damping_levels_is_a_flat_array():
    np.testing.assert_array_equal(damping_levels(0.01), [0.01])
    np.testing.assert_array_equal(damping_levels((0, 0.5)), [0.0, 0.5])


# ------------------------------------------------------- autoregulation (42)-(44)
NO = np.array([False])
YES = np.array([True])


@pytest.mark.parametrize(
    "phi, phi_prev, expected",
    [
        (0.1, 0.2, True),  # violated now and at the previous sample
        (0.1, -0.2, False),  # only now
        (-0.1, 0.2, False),  # only before
        (0.0, 0.2, False),  # phi = 0 is on the constraint, not beyond it (phi > 0)
        (0.2, 0.0, False),
    ],
)
def test_eq_42_for_an_inequality_needs_phi_above_zero_on_two_samples(phi, phi_prev, expected):
    assert repeated_violation(np.array([phi]), np.array([phi_prev]), YES) is expected
    # A row that is not an inequality never counts through the inequality test.
    assert repeated_violation(np.array([phi]), np.array([phi_prev]), NO) is False


@pytest.mark.parametrize(
    "phi, phi_prev, expected",
    [
        (-0.3, -0.3, True),  # beyond the band on the negative side, twice
        (0.3, -0.3, True),  # |phi| counts, not its sign
        (0.3, 0.05, False),  # only now
        (0.05, 0.3, False),  # only before
        (0.1, 0.1, False),  # on the band's edge: |phi| <= band is inside
    ],
)
def test_eq_42_for_an_equality_needs_abs_phi_beyond_the_band_on_two_samples(phi, phi_prev, expected):
    band = 0.1
    args = (np.array([phi]), np.array([phi_prev]), NO)
    assert repeated_violation(*args, equality=YES, band=band) is expected
    # A row not in ``equality`` is not tested as one.
    assert repeated_violation(*args, equality=NO, band=band) is False
    assert repeated_violation(*args) is False


def test_eq_43_moves_f_ar_by_ts_over_tau_per_sample():
    ts, tau = 5e-4, 0.05  # step 0.01
    assert update_speed_factor(0.5, False, 1.0, ts, tau) == pytest.approx(0.51, abs=1e-15)
    assert update_speed_factor(0.5, True, 1.0, ts, tau) == pytest.approx(0.49, abs=1e-15)


def test_eq_43_saturates_at_zero_and_at_the_ceiling():
    ts, tau = 5e-4, 0.05  # step 0.01
    assert update_speed_factor(0.004, True, 1.0, ts, tau) == 0.0
    assert update_speed_factor(0.995, False, 1.0, ts, tau) == 1.0
    # Under a commanded ceiling: up to it, never past it ...
    assert update_speed_factor(0.495, False, 0.5, ts, tau) == 0.5
    # ... and down towards a lowered ceiling at the integrator's rate, not in a jump.
    assert update_speed_factor(0.9, False, 0.2, ts, tau) == pytest.approx(0.89, abs=1e-15)
    assert update_speed_factor(0.205, False, 0.2, ts, tau) == 0.2


@pytest.mark.parametrize("tau", [0.0, -0.1, np.nan])
def test_update_speed_factor_refuses_a_non_positive_tau(tau):
    with pytest.raises(ConfigurationError) as err:
        update_speed_factor(0.5, False, 1.0, 5e-4, tau)
    assert err.value.parameter == "tau_ar"


# ------------------------------------------------------------ pinv / eq. (14)
@pytest.mark.parametrize("rtol", [-0.5, np.nan, "0.1", True])
def test_pinv_refuses_a_bad_tolerance(rtol):
    """A negative or NaN tolerance (NaN used to give zeros: every singular value 'dropped')."""
    with pytest.raises(ValueError, match="rtol"):
        pinv(np.eye(2), rtol=rtol)


@pytest.mark.parametrize("rtol", [-1.0, np.nan])
def test_priority_solve_refuses_a_bad_tolerance(rtol):
    """rtol = -1 used to give x = NaN (and a RuntimeWarning), NaN gave x = 0 with rank 0."""
    levels = [(np.array([[1.0, 0.0]]), np.array([1.0])), (np.array([[1.0, 0.0]]), np.array([2.0]))]
    with pytest.raises(ValueError, match="rtol"):
        priority_solve(levels, rtol=rtol)
    np.testing.assert_allclose(priority_solve(levels, rtol=0.0).x, [1.0, 0.0])


@pytest.mark.parametrize("damping", [-0.1, np.nan])
def test_damped_pinv_refuses_bad_damping(damping):
    with pytest.raises(ValueError, match="damping"):
        damped_pinv(np.eye(2), damping)


# ------------------------------------------------------ priority solve, eq. (13)
def test_a_zero_level_gets_rank_zero_and_changes_nothing():
    """A_i = 0 has no singular value above rtol * |A_i|_F = 0 (the comparison
    is strict), so it counts as rank 0 and adds no correction, even undamped."""
    rng = np.random.default_rng(6)
    a1, b1 = rng.standard_normal((2, 4)), rng.standard_normal(2)
    sol = priority_solve([(a1, b1), (np.zeros((2, 4)), np.ones(2))], damping=0.0)
    assert np.all(np.isfinite(sol.x))
    assert list(sol.ranks) == [2, 0]
    np.testing.assert_allclose(sol.x, np.linalg.pinv(a1) @ b1, atol=1e-12)
    np.testing.assert_array_equal(sol.partial[1], sol.partial[0])


def test_residuals_are_a_x_minus_b():
    rng = np.random.default_rng(8)
    levels = [
        (rng.standard_normal((2, 3)), rng.standard_normal(2)),
        (rng.standard_normal((2, 3)), rng.standard_normal(2)),
    ]
    sol = priority_solve(levels, damping=0.01)
    for (a, b), r in zip(levels, sol.residuals, strict=True):
        np.testing.assert_allclose(r, a @ sol.x - b, atol=1e-14)
    # Level 2 cannot be met in the 1-D null space of level 1: its residual is not 0.
    assert np.linalg.norm(sol.residuals[1]) > 1e-3


def test_one_damping_per_level_applies_to_its_own_level():
    """Two decoupled levels: each solution is the damped one of eq. (14) with its own lambda."""
    a1, a2 = np.array([[0.5, 0.0]]), np.array([[0.0, 0.5]])
    b1, b2 = np.array([1.0]), np.array([1.0])
    lam1, lam2 = 0.0, 0.5
    sol = priority_solve([(a1, b1), (a2, b2)], damping=[lam1, lam2])
    np.testing.assert_allclose(sol.x, [0.5 / (0.25 + lam1**2), 0.5 / (0.25 + lam2**2)], rtol=1e-12)


@pytest.mark.parametrize("b", [np.ones(1), np.ones(3), np.ones((2, 1))])
def test_priority_solve_refuses_b_of_the_wrong_shape(b):
    with pytest.raises(ValueError, match="level 2"):
        priority_solve([(np.eye(3)[:1], np.ones(1)), (np.eye(3)[1:], b)])


# ------------------------------------------------------------------ backends
@pytest.mark.parametrize("backend", ["bogus", "Reference", ""])
def test_make_engine_refuses_an_unknown_backend(backend):
    with pytest.raises(ConfigurationError) as err:
        make_engine(wall_scenario(), backend)
    assert err.value.parameter == "backend"


def test_make_engine_fast_is_an_error_where_no_compiled_engine_exists():
    with pytest.raises(ConfigurationError) as err:
        make_engine(wall_scenario(), "fast")
    assert err.value.parameter == "backend" and "mine" in err.value.message


def test_make_engine_auto_falls_back_to_the_reference():
    assert type(make_engine(wall_scenario(), "auto")) is ReferenceEngine
    assert type(make_engine(wall_scenario())) is ReferenceEngine


def test_make_engine_reference_is_the_reference_even_where_a_fast_one_exists():
    assert type(make_engine(tpsm_envs.scenarios.make("planar"), "reference")) is ReferenceEngine
