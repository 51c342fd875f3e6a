"""The paper's two scenarios (tpsm_envs.scenarios): constraint groups and
coordination Jacobians against finite differences, the NOTES facts, the
reference paths, parameter validation, and level 1 under a bounded disturbance.

Expected values: the paper (Sections 7-8, Table 1, eqs. 49-70), NOTES, formulas
written here, and central finite differences.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_derivative_close, fd_derivative, fd_jacobian, wrap

import tpsm_envs
from tpsm_envs import scenarios
from tpsm_envs.errors import ConfigurationError, InfeasibleStartError
from tpsm_envs.scenarios import PlanarBarParams, PumaBarParams, SinusoidalDisturbance
from tpsm_envs.scenarios.planar_bar import PlanarPath, planar_coordination
from tpsm_envs.scenarios.puma_bar import PumaPath, puma_coordination
from tpsm_envs.supervisor import AbsoluteLimit

#: Start configurations as printed in the paper (Sections 7.3 viii and 8.3 v) [rad].
PAPER_Q0_PLANAR = (np.pi / 2, 0.4930, -1.9056, np.pi / 2, -1.4126, 1.9056)
PAPER_QA0 = (0.6226, -1.2196, 0.0976, -1.2689, -1.0176, 2.6065)
PAPER_QB0 = (2.1998, -1.4427, 0.3852, 0.9771, -0.7893, -2.3775)

#: A moving sphere (Section 6.4) for the time-derivative checks [m/s].
OBSTACLE_VELOCITY = (0.3, -0.2, 0.1)


@pytest.fixture(scope="module")
def planar():
    return scenarios.make("planar")


@pytest.fixture(scope="module")
def puma():
    return scenarios.make("puma")


@pytest.fixture(scope="module")
def puma_moving():
    return scenarios.make("puma", obstacle_velocity=OBSTACLE_VELOCITY)


def angular_rows(con):
    """Rows whose sigma is a wrapped angle difference (eqs. 61-63)."""
    return np.array([name.startswith(("rigid.alpha", "rigid.beta", "rigid.gamma")) for name in con.row_names])


def planar_configs(rng, count):
    """Random planar configurations away from the kinks of |theta_V| (0, +-pi) and a zero-length bar."""
    out = []
    while len(out) < count:
        q = rng.uniform(-np.pi, np.pi, 6)
        ctx = scenarios.make("planar").supervisor.context(q, np.zeros(6), 0.0)
        d, _ = ctx.bar
        theta = np.arctan2(d[1], d[0])
        if np.linalg.norm(d) > 0.2 and 1e-3 < abs(theta) < np.pi - 1e-3:
            out.append(q)
    return out


def puma_configs(sc, rng, count, spread=None):
    """Random PUMA configurations away from the RPY singularity (|beta| = pi/2)
    and from the kinks of eq. (68) (|theta_cb| = 0, w_A vertical)."""
    out = []
    q0 = sc.q0
    while len(out) < count:
        q = rng.uniform(-np.pi, np.pi, 12) if spread is None else q0 + spread * rng.standard_normal(12)
        ctx = sc.supervisor.context(q, np.zeros(12), 0.0)
        w = ctx.w
        tilt = np.arctan2(w[2], np.hypot(w[0], w[1]))
        if abs(ctx.a.rpy[1]) < 1.3 and abs(ctx.b.rpy[1]) < 1.3 and 1e-3 < abs(tilt) < 1.4:
            out.append(q)
    return out


def sample_configs(name, sc, rng, count):
    if name == "planar":
        return planar_configs(rng, count)
    return puma_configs(sc, rng, count // 2) + puma_configs(sc, rng, count - count // 2, spread=0.3)


# --------------------------------------------------------- finite differences
@pytest.mark.parametrize("name", ["planar", "puma"])
def test_every_constraint_gradient_matches_finite_differences(name, request):
    sc = request.getfixturevalue("puma_moving" if name == "puma" else "planar")
    sup = sc.supervisor
    rng = np.random.default_rng(50 if name == "planar" else 58)
    n = sc.n
    for q in sample_configs(name, sc, rng, 6):
        qdot = rng.standard_normal(n)
        t = float(rng.uniform(0, 2))
        ctx = sup.context(q, qdot, t)
        for con in sup.level1.constraints:
            sigma, grad, _ = con.compute(ctx)
            assert sigma.shape == (con.size,) and grad.shape == (con.size, n)

            def sig(x, con=con, qdot=qdot, t=t):
                return con.compute(sup.context(x, qdot, t))[0]

            fd = fd_jacobian(sig, q, angular=angular_rows(con))
            assert_derivative_close(grad, fd, what=f"{name}: grad sigma of {con.name} at {q}")


@pytest.mark.parametrize("name", ["planar", "puma"])
def test_phi_is_sigma_plus_k_times_its_time_derivative_along_a_trajectory(name, request):
    """Eq. (24) (with Section 6.4's explicit time derivative for the moving sphere):
    phi from ``evaluate`` against ``sigma + K d(sigma)/dt`` by finite differences
    along ``q(t) = qa + t qda + t^2/2 acc``."""
    sc = request.getfixturevalue("puma_moving" if name == "puma" else "planar")
    sup = sc.supervisor
    rng = np.random.default_rng(24 if name == "planar" else 67)
    n = sc.n
    for qa in sample_configs(name, sc, rng, 4):
        qda, acc = rng.standard_normal(n), rng.standard_normal(n)
        t = float(rng.uniform(0.1, 2))

        def q_of(tt, qa=qa, qda=qda, acc=acc):
            return qa + (tt - t) * qda + 0.5 * (tt - t) ** 2 * acc

        ctx = sup.context(q_of(t), qda, t)
        for con in sup.level1.constraints:
            rows = con.evaluate(ctx)
            if isinstance(con, AbsoluteLimit):
                # |g| - limit as the one-sided row +-g - limit with the larger phi:
                # phi = |g + K g_dot| - limit, L_g phi = K sign(g + K g_dot) grad g.
                def g_of(tt, con=con, q_of=q_of):
                    return np.array([con.value(sup.context(q_of(tt), np.zeros(n), tt))[0]])

                g = g_of(t)[0]
                ahead = g + con.approach_time[0] * fd_derivative(g_of, t)[0]
                assert_derivative_close(rows.phi, [abs(ahead) - con.limit], what=f"{name}: phi of {con.name}")
                assert_derivative_close(rows.sigma, [abs(g) - con.limit], what=f"{name}: sigma of {con.name}")
                grad = np.sign(ahead) * con.value(ctx)[1]
                assert_derivative_close(rows.lg, con.approach_time[0] * grad[None, :], what="L_g phi = K grad")
                continue

            def sigma_of(tt, con=con, q_of=q_of):
                return con.compute(sup.context(q_of(tt), np.zeros(n), tt))[0]

            rate = fd_derivative(sigma_of, t, angular=angular_rows(con))
            assert_derivative_close(rows.phi, rows.sigma + con.approach_time * rate, what=f"{name}: phi of {con.name}")
            assert_derivative_close(rows.lg, con.approach_time[:, None] * con.compute(ctx)[1], what="L_g phi = K grad")


def test_absolute_limit_phi_is_continuous_where_g_crosses_zero(planar):
    """Section 6.3: |g| is not differentiable at g = 0, and eq. (24) applied to it
    jumps by 2 K |g_dot| there; the two-sided form must not. The planar bar angle
    crossing zero at 3 rad/s (above theta_max / K = 1 rad/s)."""
    con = next(c for c in planar.supervisor.level1.constraints if c.name == "bar_angle")
    sup = planar.supervisor
    q0 = np.array(planar.q0)
    # joint 6 turns the bar about its right end: theta_V changes at about -1 rad/rad
    ctx0 = sup.context(q0, np.zeros(6), 0.0)
    g0, grad = con.value(ctx0)
    qdot = 3.0 * grad / (grad @ grad)  # theta_dot = 3 rad/s
    ts = 1e-4
    line = q0 - (g0 / 3.0) * qdot + np.outer(np.arange(-5, 6) * ts, qdot)  # through g = 0
    phis = [con.evaluate(sup.context(q, qdot, 0.0)).phi[0] for q in line]
    assert np.max(np.abs(np.diff(phis))) < 10 * 3.0 * ts  # about |d phi/dt| * ts, no jump of 2 K |g_dot| = 0.6


def test_sphere_avoidance_explicit_time_derivative_matches_finite_differences(puma_moving):
    sup = puma_moving.supervisor
    con = next(c for c in sup.level1.constraints if c.name == "collision")
    rng = np.random.default_rng(64)
    for q in puma_configs(puma_moving, rng, 5, spread=0.3):
        t = float(rng.uniform(0, 3))
        _, _, dsdt = con.compute(sup.context(q, np.zeros(12), t))
        fd = fd_derivative(lambda tt, q=q: con.compute(sup.context(q, np.zeros(12), tt))[0], t)
        assert np.max(np.abs(fd)) > 0.05  # the obstacle really moves relative to the points
        assert_derivative_close(dsdt, fd, what="d(sigma)/dt of the moving sphere")


def test_sphere_moves_with_the_given_velocity():
    p = PumaBarParams(obstacle_velocity=OBSTACLE_VELOCITY)
    np.testing.assert_allclose(p.obstacle_at(2.0), np.array([0.0, 0.95, 0.2]) + 2.0 * np.array(OBSTACLE_VELOCITY))


@pytest.mark.parametrize("name", ["planar", "puma"])
def test_coordination_jacobian_matches_finite_differences(name, request):
    sc = request.getfixturevalue(name)
    sup = sc.supervisor
    coordination = planar_coordination if name == "planar" else puma_coordination(0.6)
    angular = np.array([False, False, True]) if name == "planar" else np.array([False] * 3 + [True] * 3)
    rng = np.random.default_rng(49 if name == "planar" else 57)
    for q in sample_configs(name, sc, rng, 6):
        ctx = sup.context(q, np.zeros(sc.n), 0.0)
        v, jac = coordination(ctx)
        fd = fd_jacobian(lambda x: coordination(sup.context(x, np.zeros(sc.n), 0.0))[0], q, angular=angular)
        assert_derivative_close(jac, fd, what=f"{name}: J_pq")
        # The scenario's tracking task uses the same coordination vector.
        v2, jac2 = sup.tracking.coordination(ctx)
        np.testing.assert_allclose(v2, v)
        np.testing.assert_allclose(jac2, jac)


# ---------------------------------------------------------- independent formulas
def test_planar_coordination_and_constraints_are_eqs_49_to_53(planar):
    sup = planar.supervisor
    rng = np.random.default_rng(53)
    for q in planar_configs(rng, 5):
        ctx = sup.context(q, np.zeros(6), 0.0)
        x = np.array([-0.5 + np.cumsum(np.cos(np.cumsum(q[:3]))), 0.5 + np.cumsum(np.cos(np.cumsum(q[3:])))]).ravel()
        y = np.array([np.cumsum(np.sin(np.cumsum(q[:3]))), np.cumsum(np.sin(np.cumsum(q[3:])))]).ravel()
        dx, dy = x[5] - x[2], y[5] - y[2]
        theta = np.arctan2(dy, dx)  # eq. (49): arctan(dy/dx), for dx > 0 the same
        if dx > 0:
            assert theta == pytest.approx(np.arctan(dy / dx))
        v, _ = planar_coordination(ctx)
        np.testing.assert_allclose(v, [(x[2] + x[5]) / 2, (y[2] + y[5]) / 2, theta], atol=1e-12)
        sigma = sup.level1.rows(ctx).sigma
        expected = np.concatenate([[1.0 - (dx**2 + dy**2)], x - 2.2, -y - 2.2, [abs(theta) - 0.1]])
        np.testing.assert_allclose(sigma, expected, atol=1e-12)


def paper_uvw(alpha, beta, gamma):
    """Eqs. (64), (65), (69)."""
    ca, sa, cb, sb, cg, sg = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    u = np.array([ca * cb, sa * cb, -sb])
    v = np.array([-sa * cg + ca * sb * sg, ca * cg + sa * sb * sg, cb * sg])
    w = np.array([sa * sg + ca * sb * cg, -ca * sg + sa * sb * cg, cb * cg])
    return u, v, w


def test_puma_tool_axes_are_eqs_64_65_69_of_the_rpy_angles(puma):
    sup = puma.supervisor
    rng = np.random.default_rng(69)
    for q in [puma.q0, *puma_configs(puma, rng, 6)]:
        ctx = sup.context(q, np.zeros(12), 0.0)
        for st in (ctx.a, ctx.b):
            u, v, w = paper_uvw(*st.rpy)
            np.testing.assert_allclose(st.rotation[:, 0], u, atol=1e-12)
            np.testing.assert_allclose(st.rotation[:, 1], v, atol=1e-12)
            np.testing.assert_allclose(st.rotation[:, 2], w, atol=1e-12)


def test_puma_constraints_are_eqs_58_to_68(puma):
    sup = puma.supervisor
    rng = np.random.default_rng(58)
    for q in puma_configs(puma, rng, 4, spread=0.3):
        ctx = sup.context(q, np.zeros(12), 0.0)
        pa, pb, (aa, ba, ga), (ab, bb, gb) = ctx.a.position, ctx.b.position, ctx.a.rpy, ctx.b.rpy
        u, v, w = paper_uvw(aa, ba, ga)
        d = pb - pa
        rigid = [0.36 - d @ d, d @ u, d @ v, wrap(ab - aa), wrap(bb - ba), wrap(gb + np.pi - ga)]
        points = [pa + (i / 6) * 0.6 * w for i in range(7)]  # NOTES: 7 points on the bar axis
        collision = [0.1 + 0.25 - np.linalg.norm(p - np.array([0.0, 0.95, 0.2])) for p in points]
        tilt = [abs(np.arctan(w[2] / np.sqrt(w[0] ** 2 + w[1] ** 2))) - 0.5]
        np.testing.assert_allclose(sup.level1.rows(ctx).sigma, np.concatenate([rigid, collision, tilt]), atol=1e-12)


def test_reference_paths_are_eqs_54_and_70():
    planar, puma = PlanarPath(), PumaPath()
    assert planar.s_end == pytest.approx(2 * np.pi - 0.1) and puma.s_end == 10.0
    for s in np.linspace(0, planar.s_end, 7):
        a = s + np.pi / 4
        np.testing.assert_allclose(planar(s), [2 * np.cos(a) - 2 * np.sin(a) ** 2, 2.6 * np.sin(a), 0.0], atol=1e-14)
    for s in np.linspace(0, 10, 7):
        np.testing.assert_allclose(puma(s), [0.51 - s / 10, 1.111, 0.35, 0.0, 0.0, -np.pi / 2], atol=1e-14)


# ---------------------------------------------------------------- NOTES facts
def test_planar_start_state_facts(planar):
    """Section 7.3 viii / NOTES: bar length 1.0000, e(0) = (-0.1000, -0.2000, 0.0000)."""
    assert tuple(planar.q0) == pytest.approx(PAPER_Q0_PLANAR)
    ctx = planar.supervisor.context(planar.q0, np.zeros(6), 0.0)
    d, _ = ctx.bar
    assert np.linalg.norm(d) == pytest.approx(1.0, abs=5e-5)
    v, _ = planar_coordination(ctx)
    e0 = planar.supervisor.tracking.error(PlanarPath()(0.0), v)
    np.testing.assert_allclose(e0, [-0.1, -0.2, 0.0], atol=5e-5)


def test_puma_start_state_facts(puma):
    """Section 8.3 v / NOTES."""
    assert tuple(puma.q0) == pytest.approx(PAPER_QA0 + PAPER_QB0)
    ctx = puma.supervisor.context(puma.q0, np.zeros(12), 0.0)
    pa, pb = ctx.a.position, ctx.b.position
    np.testing.assert_allclose(pa, [0.5100, 0.8110, 0.3500], atol=5e-5)
    np.testing.assert_allclose(pb, [0.5100, 1.4110, 0.3501], atol=5e-5)
    assert np.linalg.norm(pb - pa) == pytest.approx(0.6000, abs=5e-5)
    np.testing.assert_allclose(pa + 0.3 * ctx.w, [0.5100, 1.1110, 0.3500], atol=5e-5)
    np.testing.assert_allclose(ctx.a.rpy, [0.0, 0.0, -np.pi / 2], atol=1e-4)
    np.testing.assert_allclose(ctx.b.rpy, [0.0, 0.0, np.pi / 2], atol=1e-4)
    # e(0) = 0 to 4 decimals.
    v, _ = puma_coordination(0.6)(ctx)
    e0 = puma.supervisor.tracking.error(PumaPath()(0.0), v)
    np.testing.assert_allclose(e0, 0.0, atol=5e-5)
    # Eq. (63) as printed is 2 pi here; the wrapped constraint is ~0.
    raw = ctx.b.rpy[2] + np.pi - ctx.a.rpy[2]
    assert raw == pytest.approx(2 * np.pi, abs=2e-4)
    rows = puma.supervisor.level1.rows(ctx)
    assert abs(rows.sigma[puma.supervisor.level1.row_names.index("rigid.gamma")]) < 1e-4
    np.testing.assert_allclose(rows.sigma[:6], 0.0, atol=1e-4)
    # w_A points along the bar from A to B (NOTES, eq. 68).
    assert (pb - pa) @ ctx.w / np.linalg.norm(pb - pa) > 0.9999


def test_planar_reference_leaves_the_reach_of_the_arms_for_s_in_0_6_to_1_6():
    """With theta_V,ref = 0 the bar ends are v_ref -+ (0.5, 0); from the bases
    (-+0.5, 0) both are at distance |(x_V,ref, y_V,ref)|, beyond the reach 3 m
    of a 3R arm with unit links roughly for s in 0.6..1.6 (NOTES)."""
    path = PlanarPath()

    def distance(s):
        v = path(s)
        return np.hypot(v[0] + 0.5 - 0.5, v[1]), np.hypot(v[0] - 0.5 + 0.5, v[1])

    for s in np.linspace(0.65, 1.55, 10):
        assert min(distance(s)) > 3.0
    for s in (*np.linspace(0.0, 0.55, 6), *np.linspace(1.65, 3.05, 8)):
        assert max(distance(s)) <= 3.0


# -------------------------------------------------------- defaults and make()
def test_defaults_are_the_papers_parameters():
    p = PlanarBarParams()
    assert (p.Ts, p.u1_plus, p.K1, p.K2p, p.K2v, p.K3, p.sdot_max, p.tau_ar) == (5e-4, 10, 0.1, 400, 40, 50, 1, 0.05)
    assert (p.links, p.L_bar, p.L_sep, p.x_max, p.y_min, p.theta_max) == ((1, 1, 1), 1, 1, 2.2, -2.2, 0.1)
    assert p.W2 == (1, 1, 0.1) and p.band == pytest.approx(5e-3)
    m = PumaBarParams()
    assert (m.Ts, m.L_bar, m.R_so, m.d_sm, m.N_cp, m.theta_max, m.s_end) == (2e-4, 0.6, 0.25, 0.1, 7, 0.5, 10)
    assert m.obstacle_center == (0.0, 0.95, 0.2) and m.W2 == (1, 1, 1, 0.1, 0.1, 0.1)
    assert m.band == pytest.approx(2e-3)  # Section 8.4: Ts u1+ = 2e-4 * 10


def test_literal_variant_is_the_appendix_as_written():
    for name in ("planar", "puma"):
        p = scenarios.params_for(name, literal=True)
        assert p.damping == 0.01 and p.switching == "current" and p.f_ar0 == 1.0
        assert not p.count_equalities
        sc = scenarios.make(name, literal=True)
        np.testing.assert_allclose(sc.supervisor.damping, [0.01, 0.01, 0.01])


def test_make_accepts_a_parameter_instance_with_overrides():
    with pytest.raises(ConfigurationError, match=r"literal.*PlanarBarParams\.literal"):
        scenarios.make(PlanarBarParams(), literal=True)  # not silently ignored
    assert scenarios.make(PlanarBarParams.literal()).supervisor.config.switching == "current"
    sc = scenarios.make(PlanarBarParams(), K3=20.0)
    assert sc.params.K3 == 20.0 and sc.name == "planar"
    sc = scenarios.make(PumaBarParams(theta_max=0.4))
    assert sc.name == "puma" and sc.params.theta_max == 0.4


@pytest.mark.parametrize(
    "name, overrides, parameter",
    [
        ("planar", {"Ts": 0.0}, "Ts"),
        ("puma", {"Ts": -2e-4}, "Ts"),
        ("planar", {"Ts": np.nan}, "Ts"),
        ("planar", {"u1_plus": 0.0}, "u1_plus"),
        ("puma", {"u1_plus": -10.0}, "u1_plus"),
        ("planar", {"damping": -0.01}, "damping"),
        ("puma", {"damping": (0.01, -0.1)}, "damping"),
        ("planar", {"damping": np.nan}, "damping"),
        ("planar", {"K1": -0.1}, "K1"),
        ("planar", {"K2p": -400.0}, "K2p"),
        ("planar", {"K3": -50.0}, "K3"),
        ("planar", {"tau_ar": 0.0}, "tau_ar"),
        ("planar", {"L_bar": 8.0}, "L_bar"),  # L_sep + 2 * 3 = 7 m
        ("puma", {"L_bar": 6.0}, "L_bar"),  # 2 m + 2 * 1.651 m
        ("planar", {"x_max": np.nan}, "x_max"),
        ("puma", {"R_so": np.nan}, "R_so"),
        ("planar", {"W2": (1.0, np.nan, 0.1)}, "W2"),
        ("planar", {"q0": (0.0,) * 5}, "q0"),
        ("planar", {"qdot0": (0.0,) * 3}, "qdot0"),
        ("planar", {"W2": (1.0, 1.0)}, "W2"),
        ("puma", {"qA0": PAPER_QA0[:5]}, "qA0"),
        ("puma", {"base_B": (0.0, 2.0)}, "base_B"),
        ("puma", {"W2": (1.0,) * 5}, "W2"),
        ("puma", {"N_cp": 1}, "N_cp"),
        ("planar", {"switching": "sometimes"}, "switching"),
        ("planar", {"max_amplitude": 0.5}, "max_amplitude"),
        ("puma", {"max_amplitude": np.inf}, "max_amplitude"),
        ("planar", {"max_amplitude": np.nan}, "max_amplitude"),
        ("planar", {"max_amplitude": "high"}, "max_amplitude"),
        ("planar", {"theta_max": 2.0}, "theta_max"),
        ("planar", {"f_ar0": 1.5}, "f_ar0"),
        ("planar", {"qdot_max": 0.0}, "qdot_max"),
        ("planar", {"qdot_max": np.nan}, "qdot_max"),
        ("planar", {"qdot_max": True}, "qdot_max"),
        ("puma", {"qdot_max": (4.0,) * 5}, "qdot_max"),
        ("puma", {"qdot_max": "fast"}, "qdot_max"),
        ("planar", {"speed": 1.0}, "speed"),  # unknown parameter
        ("puma", {"obstacle_radius": 0.3}, "obstacle_radius"),  # unknown parameter
    ],
)
def test_bad_parameters_raise_a_configuration_error_naming_them(name, overrides, parameter):
    with pytest.raises(ConfigurationError) as err:
        scenarios.make(name, **overrides)
    assert err.value.parameter == parameter
    assert parameter in str(err.value)


def test_unknown_scenario_name():
    with pytest.raises(ConfigurationError) as err:
        scenarios.make("hexapod")
    assert err.value.parameter == "scenario" and "hexapod" in str(err.value)
    with pytest.raises(ConfigurationError) as err:
        scenarios.params_for("planr")
    assert err.value.parameter == "scenario"


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("planar", {"q0": (np.pi / 2, 0.4930, -1.9056, np.pi / 2, -1.4126, 1.5)}),  # bar length wrong
        ("planar", {"L_bar": 1.2}),  # reachable, but not what q0 holds
        ("planar", {"x_max": 1.0}),  # point 6 is at x = 1.014 at q0
        ("puma", {"obstacle_center": (0.51, 1.111, 0.35)}),  # the sphere on the bar's midpoint
        ("puma", {"qB0": (2.1998, -1.4427, 0.3852, 0.9771, -0.7893, -2.0)}),  # B's tool turned
    ],
)
def test_start_outside_level_1_is_refused(name, overrides):
    with pytest.raises(InfeasibleStartError) as err:
        scenarios.make(name, **overrides)
    assert isinstance(err.value, ConfigurationError)
    assert err.value.parameter == {"planar": "q0", "puma": "qA0/qB0"}[name] and "outside level 1" in str(err.value)


def test_joint_speed_limits_are_a_last_level_1_group():
    """``qdot_max`` (None by default, the paper) appends ``+-qdot_j - qdot_max,j <= 0`` as ``joint_speed``."""
    assert "joint_speed" not in scenarios.make("planar").supervisor.level1.groups
    sc = scenarios.make("planar", qdot_max=9.0)
    level1 = sc.supervisor.level1
    assert list(level1.groups) == ["bar_length", "x_max", "y_min", "bar_angle", "joint_speed"]
    rows = level1.groups["joint_speed"]
    assert rows == slice(14, 26) and not np.any(level1.equality[rows])
    limits = np.arange(1.0, 13.0)
    sc = scenarios.make("puma", qdot_max=tuple(limits))
    sup = sc.supervisor
    qdot = np.linspace(-0.5, 0.5, 12)
    got = sup.level1.rows(sup.context(sc.q0, qdot, 0.0))
    rows = sup.level1.groups["joint_speed"]
    np.testing.assert_array_equal(got.phi[rows], np.concatenate([qdot - limits, -qdot - limits]))
    np.testing.assert_array_equal(got.lg[rows], np.vstack([np.eye(12), -np.eye(12)]))
    assert sc.params.qdot_max == tuple(limits)


def test_a_start_beyond_the_joint_speed_limit_is_refused():
    qdot0 = (0.0, 0.0, 0.0, 0.0, 0.0, -1.5)
    scenarios.make("planar", qdot_max=2.0, qdot0=qdot0)  # within the limit: accepted
    with pytest.raises(InfeasibleStartError) as err:
        scenarios.make("planar", qdot_max=1.0, qdot0=qdot0)
    assert "joint_speed.min[5]" in str(err.value) and err.value.parameter == "qdot0"
    with pytest.raises(InfeasibleStartError) as err:  # the paper's q0; robot A's shoulder speed tilts the bar too fast
        scenarios.make("puma", qdot0=(0.0, 20.0) + (0.0,) * 10)
    assert err.value.parameter == "qdot0" and "qA0/qB0 at rest would be inside" in str(err.value)


# ------------------------------------------------------------ disturbance
def test_sinusoidal_disturbance_is_bounded_and_as_specified():
    d = SinusoidalDisturbance(amplitude=(2.0, 1.0), frequency=(1.0, 0.5), phase=(0.0, np.pi / 2))
    t = np.linspace(0, 3, 301)
    vals = np.array([d(tt) for tt in t])
    np.testing.assert_allclose(vals[:, 0], 2.0 * np.sin(2 * np.pi * t), atol=1e-12)
    np.testing.assert_allclose(vals[:, 1], np.cos(np.pi * t), atol=1e-12)
    assert np.max(np.abs(vals), axis=0) == pytest.approx([2.0, 1.0], abs=1e-3)
    with pytest.raises(ConfigurationError):
        SinusoidalDisturbance(amplitude=(1.0, 1.0), frequency=(1.0,), phase=(0.0, 0.0))
    with pytest.raises(ConfigurationError) as err:
        scenarios.make("planar", disturbance=SinusoidalDisturbance((1.0,) * 3, (1.0,) * 3, (0.0,) * 3))
    assert err.value.parameter == "disturbance"


@pytest.mark.parametrize(
    ("build", "parameter"),
    [
        (lambda rng: SinusoidalDisturbance(1.0, (1.0,), (0.0,)), "disturbance.amplitude"),  # not a sequence
        (lambda rng: SinusoidalDisturbance(None, None, None), "disturbance.amplitude"),
        (lambda rng: SinusoidalDisturbance((1.0,), (1e308,), (0.0,)), "disturbance.frequency"),  # 2 pi f overflows
        (lambda rng: SinusoidalDisturbance.random(6, 1.0, rng, max_frequency=float("nan")), "max_frequency"),
        (lambda rng: SinusoidalDisturbance.random(6, 1.0, rng, max_frequency=0.1), "max_frequency"),  # < 0.2 Hz
        (lambda rng: SinusoidalDisturbance.random(6, "1", rng), "disturbance_amplitude"),
        (lambda rng: SinusoidalDisturbance.random(-1, 1.0, rng), "n"),
        (lambda rng: SinusoidalDisturbance.random(True, 1.0, rng), "n"),
    ],
)
def test_disturbance_errors_name_the_parameter(build, parameter):
    """Found by a review: these raised TypeError, OverflowError or NumPy's ValueError, and a
    frequency of 1e308 passed, to give a NaN d_c on the first tick."""
    with pytest.raises(ConfigurationError) as err:
        build(np.random.default_rng(0))
    assert err.value.parameter == parameter


def test_level_1_holds_under_a_bounded_disturbance():
    """Eq. (5) with ``d_c = 2 sin(2 pi t)`` rad/s^2 on every joint, 1.5 s of the
    planar task (the initial transient and the approach to the stretched arms):
    every level-1 row stays within the band, and sigma_ineq <= 0."""
    dist = SinusoidalDisturbance(amplitude=(2.0,) * 6, frequency=(1.0,) * 6, phase=(0.0,) * 6)
    sc = scenarios.make("planar", disturbance=dist)
    tr = tpsm_envs.simulate(sc, duration=1.5, engine="reference")
    assert tr.ticks == 3000 and tr.reason == "" and not np.any(tr.aborted)
    eq = tr.equality
    band_limit = sc.params.band_limit
    assert band_limit == pytest.approx(1.05 * 5e-3)
    assert np.max(np.abs(tr.phi[:, eq])) <= band_limit
    assert np.max(tr.phi[:, ~eq]) <= band_limit
    assert np.max(tr.sigma[:, ~eq]) <= 0.0
    # The disturbance really acted: the plant's acceleration is the command plus d_c.
    ts = sc.sample_time
    applied = (tr.qdot[1:] - tr.qdot[:-1]) / ts - tr.qddot[:-1]
    np.testing.assert_allclose(applied, np.array([dist(t) for t in tr.t[:-1]]), atol=1e-6)


def test_simulate_progress_bar_ends_at_the_run_that_happened(capsys):
    """The bar's total is the time limit; a run that ends earlier (path end, or a
    safe stop brought to rest) closes it at 100 % with the reason, and the
    trajectory is the one without a bar."""
    sc = scenarios.make("planar", literal=True)  # stops at ~0.6 s (excursion)
    quiet = tpsm_envs.simulate(sc, duration=3.0)
    shown = tpsm_envs.simulate(sc, duration=3.0, progress=True)
    np.testing.assert_array_equal(shown.q, quiet.q)
    assert shown.reason == quiet.reason == "excursion"
    err = capsys.readouterr().err.replace("\r", "\n")
    last = [line for line in err.splitlines() if line.strip()][-1]
    assert f"{shown.ticks}/{shown.ticks}" in last and "100%" in last and "excursion" in last


@pytest.mark.parametrize(
    "name, overrides, shown",
    [
        ("puma", {"damping": np.float64(-1.0)}, "got -1.0"),
        ("puma", {"damping": (0.01, -0.1)}, "got -0.1"),
        ("planar", {"Ts": np.float32(0.0)}, "got 0.0"),
        ("planar", {"W2": np.array([1.0, np.nan, 0.1])}, "got [1.0, nan, 0.1]"),
        ("planar", {"W2": (np.float64(1.0), np.float64(np.nan), 0.1)}, "got (1.0, nan, 0.1)"),
    ],
)
def test_error_messages_show_numpy_values_as_plain_python(name, overrides, shown):
    with pytest.raises(ConfigurationError) as err:
        scenarios.make(name, **overrides)
    assert str(err.value).endswith(shown) and "np." not in str(err.value) and "array(" not in str(err.value)


def test_simulate_takes_a_scenario_name_and_checks_its_arguments():
    from tpsm_envs import simulate

    tr = simulate("planar", 0.01, engine="reference")
    assert tr.scenario == "planar" and len(tr) == 20  # Ts = 0.5 ms
    with pytest.raises(ConfigurationError, match=r"^scenario: must be a Scenario .* got int$"):
        simulate(3)
    with pytest.raises(ConfigurationError, match="unknown scenario 'mars'"):
        simulate("mars")
    with pytest.raises(
        ConfigurationError,
        match=r"^duration: 1e\+12 s is 5,000,000,000,000,000 ticks of Ts = 0.0002 s: .* memory \(a shorter duration or "
        r"a longer Ts\)$",
    ):
        simulate("puma", 1e12, engine="reference")
    with pytest.raises(ConfigurationError, match="do not fit in memory"):
        simulate("puma", 1e300, engine="reference")  # beyond NumPy's largest array
    with pytest.raises(KeyError, match=r"unknown constraint group 'bogus'; known: \['bar_angle', 'bar_length'"):
        tr.active_intervals("bogus")


def test_scenarios_go_to_a_process_pool_and_their_trajectories_come_back():
    """``pool.map(simulate, scenarios)``: a built scenario pickles (it held closures, which
    failed with "Can't pickle local object 'build_planar.<locals>.context'"). The workers are
    started by ``spawn`` (macOS's and Windows' default), so the function is pickled too."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    jobs = [scenarios.make("planar", theta_max=0.12), scenarios.make("puma", obstacle_center=(0.0, 0.9, 0.2))]
    run = partial(tpsm_envs.simulate, duration=0.01, engine="reference", progress=False)
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        remote = list(pool.map(run, jobs))
    for sc, tr in zip(jobs, remote, strict=True):
        here = run(sc)
        assert tr.scenario == sc.name
        assert len(tr) == len(here) == round(0.01 / sc.sample_time)  # 20 planar, 50 PUMA ticks
        np.testing.assert_array_equal(tr.q, here.q)
        np.testing.assert_array_equal(tr.phi, here.phi)
