"""Contracts of the scenarios that a mutation audit found unpinned (tpsm_envs.scenarios).

161 mutants of scenarios/base.py (base-01..57), scenarios/disturbance.py (dist-01..17),
kinematics/rotations.py (rot-01..13), scenarios/planar_bar.py (planar-01..35) and
scenarios/puma_bar.py (puma-01..39), each run against the tests of the scenarios, the
kinematics, the constraints and tasks, the supervisor, the hand-built systems, the
environment contracts, the fast-engine derivatives and the renderers. 74 survived; 5 are
equivalent (rot-06: hypot(r21, r22) is cos(beta) as hypot(r00, r10) is; puma-03: a bool
N_cp is 0 or 1, below the range's 2; puma-12: eq. (63) with -pi instead of +pi wraps to
the same value; puma-20: Rz(-pi) is Rz(pi) to 1e-16; base-25: ``speed_limits`` without
``.copy()`` is a fresh read-only array, which no caller writes). Of the other 69, four
were killed by wider test files (base-50 and dist-16 by test_reliability, dist-11 and
dist-12 by test_envs); the tests here kill the 65 real gaps plus dist-11 and dist-12
(each names its mutants in its docstring; base-50 and dist-16, also named, are left to
test_reliability); the last one pins a defect this audit fixed.

Most survivors share three patterns. A parameter dataclass is documented to validate on
construction, but ``scenarios.make`` re-checks many fields later (SupervisorConfig,
TrackingTask, the start check of Section 3.1), so a check dropped from the dataclass
went unseen; only a direct construction shows it. A shared parameter whose default
equals another's (``u1_plus`` = ``u2_plus`` = 10, ``K1`` = ``K21`` = 0.1) could be wired
to the wrong one. And documented boundaries (``>= 0``, "within +-COORDINATE_LIMIT",
"at most N_CP_MAX", a bar exactly as long as the arms reach) were tested on one side only.

Expected values come from the paper (Sections 7-8, Table 1, eqs. 24, 35, 39, 41, 54,
57, 66-70), the docstrings and NOTES, never from the code's own output.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import wall_system

from tpsm_envs import scenarios
from tpsm_envs.errors import ConfigurationError
from tpsm_envs.scenarios import PlanarBarParams, PumaBarParams, Scenario, SinusoidalDisturbance
from tpsm_envs.scenarios.puma_bar import COORDINATE_LIMIT, N_CP_MAX, PUMA762_REACH, build_puma, puma_geometry

#: Table 1 (modified DH): the sum of |a_{i-1}| and |d_i| of the PUMA-762 [m].
TABLE_1_REACH = 0.65 + 0.19 + 0.6 + 0.211


# ---------------------------------------------------- validation on construction
@pytest.mark.parametrize("cls", [PlanarBarParams, PumaBarParams])
@pytest.mark.parametrize(
    ("overrides", "parameter"),
    [
        ({"sdot_max": 0.0}, "sdot_max"),  # base-09: eq. (44)'s maximum path speed, > 0
        ({"brake_gain": 0.0}, "brake_gain"),  # base-10
        ({"u2_plus": 0.0}, "u2_plus"),  # base-11: eq. (35)
        ({"K21": -0.1}, "K21"),  # base-11: eq. (30)
        ({"K2v": -40.0}, "K2v"),  # base-12: eq. (39)
        ({"band_tolerance": -0.01}, "band_tolerance"),  # base-13
        ({"projector_rtol": -1e-8}, "projector_rtol"),  # base-14
        ({"switching": "sometimes"}, "switching"),  # base-17
        ({"level2_mode": "dynamic"}, "level2_mode"),  # base-18
        ({"level1_tolerance": 0.0}, "level1_tolerance"),  # base-21: a fraction in (0, 1)
        ({"Ts": 1e-200, "u1_plus": 1e-200}, "Ts * u1_plus"),  # base-22: the band underflows
        ({"Ts": 1e300, "u1_plus": 1e10}, "Ts * u1_plus"),  # base-22: the band overflows
        ({"max_excursion": 0.0}, "max_excursion"),  # base-23, base-57
        ({"max_excursion": -0.01}, "max_excursion"),  # base-23
        ({"W2": (1.0, -1.0, 0.1, 1.0, 1.0, 1.0)}, "W2"),  # base-07, planar-10, puma-36 (sized below)
        ({"W2": np.ones((1, 6))}, "W2"),  # base-02: a (1, k) row is not read as its k entries
    ],
)
def test_the_shared_fields_are_checked_on_construction(cls, overrides, parameter):
    """Mutants base-02, 07, 09..14, 17, 18, 21..23, 57, planar-10, puma-36: each shared
    field of :class:`SupervisorParams` is checked when the dataclass is built (its
    ``_validate_supervisor``: "junk raises ConfigurationError"), naming the field, not
    later by SupervisorConfig or TrackingTask (which name ``weights``, ``mode``...)."""
    if "W2" in overrides:  # one entry per coordinate: 3 (planar) or 6 (PUMA)
        k = 3 if cls is PlanarBarParams else 6
        w2 = np.asarray(overrides["W2"], dtype=float)
        overrides = {"W2": w2[..., :k]}
    with pytest.raises(ConfigurationError) as err:
        cls(**overrides)
    assert err.value.parameter == parameter


@pytest.mark.parametrize(
    ("build", "parameter"),
    [
        (lambda: PlanarBarParams(theta_max=0.0), "theta_max"),  # planar-02: eq. (53)'s limit, > 0
        (lambda: PlanarBarParams(s_end=0.0), "s_end"),  # planar-03
        (lambda: PlanarBarParams(L_sep=0.0), "L_sep"),  # planar-04: the bases would coincide
        (lambda: PlanarBarParams(L_sep=-1.0), "L_sep"),  # planar-04: ... or swap sides
        (lambda: PumaBarParams(bar_width=0.0), "bar_width"),  # puma-07
        (lambda: PumaBarParams(bar_height=-0.04), "bar_height"),  # puma-07
        (lambda: PumaBarParams(theta_max=np.pi / 2), "theta_max"),  # puma-08: below pi/2
        (lambda: PumaBarParams(N_cp=N_CP_MAX + 1), "N_cp"),  # at most N_CP_MAX
        (lambda: PumaBarParams(N_cp=2.5), "N_cp"),  # puma-02: an integer
        (lambda: PumaBarParams(obstacle_center=(0.0, -2 * COORDINATE_LIMIT, 0.0)), "obstacle_center"),  # puma-04
        (lambda: PumaBarParams(obstacle_center=(0.0, 1e200, 0.2)), "obstacle_center"),  # puma-31
        (lambda: PumaBarParams(obstacle_velocity=(1e200, 0.0, 0.0)), "obstacle_velocity"),  # puma-31
        (lambda: PumaBarParams(L_bar=5.31), "L_bar"),  # beyond |base_B| + 2 * 1.651 = 5.302 m
        (
            lambda: PumaBarParams(disturbance=SinusoidalDisturbance((1.0,) * 6, (1.0,) * 6, (0.0,) * 6)),
            "disturbance",
        ),  # puma-38: d_c has one entry per joint of both robots, 12
    ],
)
def test_scenario_fields_are_checked_on_construction(build, parameter):
    """Mutants planar-02..04, puma-02, 04, 07, 08, 31, 38: the scenario's own fields are
    checked on construction, as the attribute docs state (``theta_max`` below pi/2,
    ``N_cp`` an integer in [2, N_CP_MAX], coordinates within +-COORDINATE_LIMIT,
    ``disturbance`` of the 12 joints), naming the field."""
    with pytest.raises(ConfigurationError) as err:
        build()
    assert err.value.parameter == parameter


def test_the_documented_edges_are_accepted():
    """Mutants base-06, planar-06, planar-33, puma-01, puma-05, puma-06, puma-09, puma-34:
    the inclusive sides of the checks. ``W2`` entries and ``d_sm`` are ">= 0" (a zero
    weight drops a coordinate; ``d_sm = 0`` is eq. 66 itself); a bar exactly as long as
    the stretched arms reach, ``L_sep + 2 * (L_1 + L_2 + L_3) = 7`` m, is not "longer than
    the arms can reach"; ``N_cp = N_CP_MAX`` is "at most"; coordinates "lie within
    +-COORDINATE_LIMIT"; PUMA762_REACH is Table 1's sum and the PUMA span
    ``|base_B| + 2 * reach`` = 5.302 m."""
    assert PlanarBarParams(W2=(1.0, 1.0, 0.0)).W2 == (1.0, 1.0, 0.0)
    assert PumaBarParams(W2=(1.0, 1.0, 1.0, 0.0, 0.0, 0.0)).W2 == (1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    assert PumaBarParams(d_sm=0.0).d_sm == 0.0
    assert PlanarBarParams(L_bar=7.0).L_bar == 7.0
    assert PlanarBarParams(L_bar=5.0).L_bar == 5.0
    with pytest.raises(ConfigurationError, match="longer than the arms can reach"):
        PlanarBarParams(L_bar=7.0 + 1e-9)
    assert PumaBarParams(N_cp=N_CP_MAX).N_cp == N_CP_MAX
    edge = (0.0, COORDINATE_LIMIT, -COORDINATE_LIMIT)
    assert PumaBarParams(obstacle_center=edge).obstacle_center == edge
    assert PUMA762_REACH == pytest.approx(TABLE_1_REACH, abs=1e-12)
    assert PumaBarParams(L_bar=2.0 + 2 * TABLE_1_REACH - 1e-9).L_bar < 5.302


# ------------------------------------------------------------------- literal/replace
def test_literal_is_the_appendix_amplitude_and_keeps_overrides():
    """Mutants base-32 and base-33: ``literal`` has ``max_amplitude=1`` (eq. 27 as written,
    its docstring), and the keyword changes are applied over the literal base, for either
    scenario."""
    for cls in (PlanarBarParams, PumaBarParams):
        p = cls.literal()
        assert p.max_amplitude == 1.0
        q = cls.literal(theta_max=0.2, damping=0.05)
        assert q.theta_max == 0.2 and q.damping == 0.05
        assert q.switching == "current" and q.f_ar0 == 1.0 and q.max_amplitude == 1.0


def test_replace_names_an_unknown_field_and_validates_again():
    """Mutant base-34: ``replace`` of an unknown field is a ConfigurationError naming it
    (dataclasses.replace alone raises a bare TypeError), and the copy is validated again."""
    p = PumaBarParams()
    with pytest.raises(ConfigurationError) as err:
        p.replace(obstacle_radius=0.3)
    assert err.value.parameter == "obstacle_radius" and "PumaBarParams" in str(err.value)
    with pytest.raises(ConfigurationError) as err:
        p.replace(R_so=0.0)
    assert err.value.parameter == "R_so"
    assert p.replace(R_so=0.3).R_so == 0.3 and p.R_so == 0.25


# -------------------------------------------------------- parameters reach the supervisor
def test_the_supervisor_gets_the_band_tolerance_brake_gain_and_projector_tolerance():
    """Mutants base-28, base-29, base-31: the SupervisorConfig of the parameters carries
    ``band_tolerance`` (the band limit ``(1 + band_tolerance) Ts u1+``), ``brake_gain`` and
    ``projector_rtol``; their SupervisorConfig defaults equal the scenario defaults, so
    only other values show a field left out."""
    sc = scenarios.make("planar", band_tolerance=0.2, brake_gain=20.0, projector_rtol=1e-6)
    cfg = sc.supervisor.config
    assert cfg.band_tolerance == 0.2 and cfg.brake_gain == 20.0 and cfg.projector_rtol == 1e-6
    assert sc.supervisor.band_limit == pytest.approx(1.2 * 5e-4 * 10.0, rel=1e-12)
    assert sc.band_limit == pytest.approx(1.2 * 5e-4 * 10.0, rel=1e-12)


def test_a_scenarios_band_limit_is_its_parameters():
    """Mutant base-43: ``Scenario.band_limit`` is "the parameters', else the supervisor's";
    a scenario whose parameters say otherwise than its supervisor reports the parameters'
    ``(1 + band_tolerance) Ts u1+``."""
    sup = wall_system()  # Ts = 0.5 ms, u1+ = 10, band_tolerance 0.05
    params = PlanarBarParams(band_tolerance=0.3)
    sc = Scenario("mine", params, sup, np.zeros(2), None, (slice(0, 2),))
    assert sc.band_limit == pytest.approx(1.3 * 5e-3, rel=1e-12)
    assert sup.band_limit == pytest.approx(1.05 * 5e-3, rel=1e-12)


def test_level_1_and_level_2_get_their_own_amplitudes_and_times():
    """Mutants base-47, base-48, base-50, base-55, planar-28, planar-29, puma-30: level 1
    switches with ``u1_plus`` (eq. 27) and every constraint group approaches with ``K1``
    (eq. 24, "for all constraint functions", 7.3 iii); level 2 runs in ``level2_mode``
    with ``u2_plus`` and ``K21`` (eqs. 30, 35). The defaults are equal in pairs (10, 0.1),
    so only distinct values tell them apart."""
    for name in ("planar", "puma"):
        sc = scenarios.make(name, K1=0.2, u1_plus=20.0, level2_mode="switching", u2_plus=30.0, K21=0.4)
        sup = sc.supervisor
        assert sup.level1.u_plus == 20.0 and sc.band == pytest.approx(20.0 * sc.sample_time)
        for con in sup.level1.constraints:
            np.testing.assert_array_equal(con.approach_time, 0.2, err_msg=f"{name}: K of {con.name}")
        tracking = sup.tracking
        assert (tracking.mode, tracking.u_plus, tracking.approach_time) == ("switching", 30.0, 0.4)


# ------------------------------------------------------------------ built scenarios
def test_each_robot_owns_its_joints():
    """Mutant planar-32: ``joints[i]`` is robot i's slice of q: the first 3R robot has
    q1..q3, the second q4..q6 (eqs. 45-48); PUMA A has q1..q6, B q7..q12 (eqs. 55-56)."""
    assert scenarios.make("planar").joints == (slice(0, 3), slice(3, 6))
    assert scenarios.make("puma").joints == (slice(0, 6), slice(6, 12))


def test_the_puma_path_end_and_coordination_length_are_the_parameters():
    """Mutants puma-28, puma-29: the path ends at ``s_end`` (8.2.2's 10 by default), and the
    tracking point of eq. (57) is ``p_A + (L_bar / 2) w_A`` for the parameters' ``L_bar``."""
    assert scenarios.make("puma", s_end=4.0).s_end == 4.0
    sc = build_puma(PumaBarParams(L_bar=0.5))  # built without the start check: q0 holds 0.6 m
    sup = sc.supervisor
    ctx = sup.context(sc.q0, np.zeros(12), 0.0)
    v, _ = sup.tracking.coordination(ctx)
    np.testing.assert_allclose(v[:3], ctx.a.position + 0.25 * ctx.a.rotation[:, 2], atol=1e-12)


def test_puma_orientation_errors_are_wrapped():
    """Mutant puma-27: the RPY entries of v (eq. 57) are angles (``angular``), so the error
    ``e = v_ref - v`` (eq. 29) is wrapped: gamma_ref = -pi/2 against gamma = pi - 0.1 is
    -3 pi/2 + 0.1 the long way round and pi/2 + 0.1 the short way."""
    tracking = scenarios.make("puma").supervisor.tracking
    np.testing.assert_array_equal(tracking.angular, [False, False, False, True, True, True])
    v_ref = np.array([0.51, 1.111, 0.35, 0.0, 0.0, -np.pi / 2])
    v = np.array([0.51, 1.111, 0.35, 0.0, 0.0, np.pi - 0.1])
    np.testing.assert_allclose(tracking.error(v_ref, v), [0, 0, 0, 0, 0, np.pi / 2 + 0.1], atol=1e-12)


def test_puma_geometry_starts_at_the_bases_and_draws_every_characteristic_point():
    """Mutants puma-22, puma-25: ``puma_geometry`` gives "the base, the six joint frames'
    origins and the tool point of each robot (8, 3)" (robot B's base at ``base_B``) and
    the ``N_cp`` characteristic points ``p_A + (i / (N_cp - 1)) L_bar w_A`` (eq. 67)."""
    params = PumaBarParams(N_cp=4)
    sc = build_puma(params)
    geo = puma_geometry(params, sc.q0)
    assert geo["robot_0"].shape == geo["robot_1"].shape == (8, 3)
    np.testing.assert_allclose(geo["robot_0"][0], [0.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(geo["robot_1"][0], params.base_B, atol=1e-15)
    ctx = sc.supervisor.context(sc.q0, np.zeros(12), 0.0)
    w = ctx.a.rotation[:, 2]
    expected = [ctx.a.position + (i / 3) * 0.6 * w for i in range(4)]
    np.testing.assert_allclose(geo["points"], expected, atol=1e-12)


# ------------------------------------------------------------------ hand-built joints
@pytest.mark.parametrize(
    "joints",
    [
        (slice(1, 1),),  # base-35: selects no joint
        (slice(0, 2, 2),),  # base-37: a step
        (slice(0.0, 2.0),),  # base-38: float bounds (not an index)
    ],
)
def test_a_robots_joints_are_a_plain_non_empty_slice(joints):
    """Mutants base-35, base-37, base-38: ``joints`` is "one non-empty slice of q's n joints
    per robot": an empty slice, a stepped one or one with non-integer bounds is refused."""
    with pytest.raises(ConfigurationError) as err:
        Scenario("mine", None, wall_system(), np.zeros(2), None, joints)
    assert err.value.parameter == "joints"


# ------------------------------------------------------------------- disturbance
@pytest.mark.parametrize(
    ("args", "parameter"),
    [
        (((), (), ()), "disturbance.amplitude"),  # dist-01: "one per joint", at least one
        (((1.0, 1.0), [[1.0], [0.5]], (0.0, 0.0)), "disturbance.frequency"),  # dist-02: a column
        (((1.0,), (1.0,), (np.nan,)), "disturbance.phase"),  # dist-04
        (((np.inf,), (1.0,), (0.0,)), "disturbance.amplitude"),  # dist-04
        (((1.0,), (-1.0,), (0.0,)), "disturbance.frequency"),  # dist-07
    ],
)
def test_a_disturbance_refuses_what_its_shape_and_bounds_exclude(args, parameter):
    """Mutants dist-01, 02, 04, 07: amplitude, frequency and phase are n finite numbers
    each, shape (n,), n >= 1; amplitude and frequency >= 0 (``|d_c,j| <= amplitude_j``)."""
    with pytest.raises(ConfigurationError) as err:
        SinusoidalDisturbance(*args)
    assert err.value.parameter == parameter


def test_a_disturbance_accepts_zeros_and_any_phase_and_stores_float_tuples():
    """Mutants dist-05, dist-06, dist-15: a zero amplitude or frequency (a joint left
    alone, a constant push) and a negative phase [rad] are valid; the fields are stored as
    tuples of floats (the dataclass's declared types), whatever sequence was given."""
    d = SinusoidalDisturbance(np.array([0.0, 2.0]), [0, 0.5], (-np.pi / 2, -1.0))
    assert d.amplitude == (0.0, 2.0) and d.frequency == (0.0, 0.5) and d.phase == (-np.pi / 2, -1.0)
    assert all(type(x) is float for f in (d.amplitude, d.frequency, d.phase) for x in f)
    t = 0.3
    np.testing.assert_allclose(d(t), [0.0, 2.0 * np.sin(np.pi * t - 1.0)], atol=1e-15)
    assert SinusoidalDisturbance((1.0,), (0.0,), (-np.pi / 2,))(5.0) == pytest.approx([-1.0])
    assert hash(d) == hash(SinusoidalDisturbance((0.0, 2.0), (0.0, 0.5), (-np.pi / 2, -1.0)))


def test_random_disturbance_is_as_documented():
    """Mutants dist-08..12, dist-16: ``random`` names ``n`` for n = 0 ("an integer >= 1"),
    takes an amplitude of 0 (">= 0") and ``max_frequency = 0.2`` (">= 0.2 Hz"); its
    frequencies lie in [0.2, max_frequency] Hz, its phases spread over a whole turn
    [0, 2 pi), and the amplitude is common to every joint."""
    rng = np.random.default_rng(12)
    with pytest.raises(ConfigurationError) as err:
        SinusoidalDisturbance.random(0, 1.0, rng)
    assert err.value.parameter == "n"
    assert SinusoidalDisturbance.random(3, 0.0, rng).amplitude == (0.0,) * 3
    assert SinusoidalDisturbance.random(3, 1.0, rng, max_frequency=0.2).frequency == pytest.approx((0.2,) * 3)
    d = SinusoidalDisturbance.random(400, 1.5, rng, max_frequency=0.5)
    assert d.amplitude == (1.5,) * 400
    f, phase = np.array(d.frequency), np.array(d.phase)
    assert np.all((f >= 0.2) & (f <= 0.5)) and f.min() < 0.21
    assert np.all((phase >= 0.0) & (phase < 2 * np.pi)) and phase.max() > 1.9 * np.pi


def test_random_names_a_max_frequency_whose_2_pi_f_overflows():
    """Defect (fixed in this audit's patch): ``random``'s Raises section promises a
    ConfigurationError naming ``max_frequency``; a finite max_frequency of 1e308 Hz drew
    frequencies whose ``2 pi f`` overflows, and the error named ``disturbance.frequency``,
    a field the caller of ``random`` never passed."""
    rng = np.random.default_rng(0)
    for bad in (1e308, np.float64(1e308)):
        with pytest.raises(ConfigurationError) as err:
            SinusoidalDisturbance.random(2, 1.0, rng, max_frequency=bad)
        assert err.value.parameter == "max_frequency" and "overflows" in str(err.value)
    top = np.finfo(float).max / (4 * np.pi)  # large, but 2 pi f stays finite
    d = SinusoidalDisturbance.random(2, 1.0, rng, max_frequency=top)
    assert np.all(np.isfinite(d.arrays[1]))
