"""The compiled fast path's own Jacobians, gradients and time derivatives (tpsm_envs.fast)
against central finite differences of the fast path's own values, and against the reference.

tests/test_fast.py compares whole trajectories with the reference; a wrong derivative
that the reference happens to share, or that only matters where a row rarely activates,
would pass there. Here each kernel that forms a derivative is called directly
(from Python, on views cut by the library's own view code) and its analytic
derivative is held against central differences of its own outputs
(tests/helpers.py: step ``FD_STEP``, tolerance ``FD_RTOL * max(1, |fd|)``; measured
errors are at most 1.5e-9 of that scale, while a sign flip or a dropped term is off by
1e-2 or more), at seeded random
configurations and at configurations chosen so that the rarely active inequality rows
are active: link ends beyond x_max / below y_min, the bar angle and tilt beyond their
limits on both sides, characteristic points on the (moving) sphere, joint speeds
beyond their limits. At the same states the fast values must equal the reference's
(:mod:`tpsm_envs.kinematics`, the scenario constraint classes, the reference level 1)
to round-off (``REF_ATOL``).

Not covered here: the discrete differences of level 2 (``vdot_ref``, ``vddot_ref`` and
``Jdot_pq`` of :func:`tpsm_envs.fast.tick.reference_sample` / ``level2_rows``) are
differences by design (Appendix), not analytic derivatives; they are covered only by
tests/test_fast.py's windowed comparison with the reference.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest
from helpers import assert_derivative_close, fd_derivative, fd_jacobian

from tpsm_envs import scenarios
from tpsm_envs.fast import layout as L
from tpsm_envs.fast import views
from tpsm_envs.fast.kinematics import dh_chain, planar_chain, tool_axis_jacobian
from tpsm_envs.fast.linalg import solve_views
from tpsm_envs.fast.pack import pack
from tpsm_envs.fast.scenarios import planar_row_dots, planar_rows, puma_rows
from tpsm_envs.fast.tick import level1_rows
from tpsm_envs.scenarios.puma_bar import SphereAvoidance, puma_coordination

#: Fast against reference at the same state: the same formulas in another summation
#: order (measured: <= 1.5e-15 relative); the bound is relative to max(1, |reference|).
REF_ATOL = 1e-12

#: A moving sphere (Section 6.4) [m/s], so that d(sigma)/dt of eq. (67) is not zero.
OBSTACLE_VELOCITY = (0.3, -0.2, 0.1)
#: Joint-speed limits low enough for random speeds to pass them [rad/s].
QDOT_MAX = 1.5

#: Rows of the planar level 1 (eqs. 50-53) and of the PUMA one (eqs. 58-63, 67, 68; N_cp = 7).
PLANAR_X, PLANAR_Y, PLANAR_ANGLE = slice(1, 7), slice(7, 13), 13
PUMA_ANGLES, PUMA_SPHERE, PUMA_TILT = slice(3, 6), slice(6, 13), 13


@pytest.fixture(scope="module", autouse=True)
def _fresh_kernel_cache():
    """Numba keys a cached kernel on its own source file only, so a kernel that calls an
    edited one (puma_rows calling dh_chain) would load stale code from the cache; refresh
    it as the engine does before its first call (tpsm_envs.fast.engine._drop_stale_cache)."""
    from tpsm_envs.fast.engine import _drop_stale_cache
    from tpsm_envs.fast.tick import run

    _drop_stale_cache(run)


# ------------------------------------------------------------------ the kernels' views
class Fast:
    """One scenario packed for the kernels: ``sh``, ``prm`` and ``w`` as the tick sees them.

    The views are cut in Python by the library's own code (the ``py_func`` of
    :mod:`tpsm_envs.fast.views`): views returned by the compiled functions cannot be used
    from Python (the kernels run without Numba's reference counting).
    """

    def __init__(self, sc):
        self.sc = sc
        self.layout, par = pack([sc])
        ix = self.layout.ix
        self.par = par[0].copy()
        self.prm = views.params.py_func(self.par, ix)
        self.sh = views.shared.py_func(ix, self.layout.variant)
        self.raw = self.sh._replace(absolute=np.zeros_like(self.sh.absolute))  # AbsoluteLimit rows as g
        self.m_task = int(ix[L.M_TASK])
        names = {**vars(views), "solve_views": solve_views.py_func, "_kinematics": views._kinematics.py_func}
        code = views.work.py_func.__code__
        compiled = [n for n in code.co_names if hasattr(names.get(n), "py_func")]
        assert not compiled, f"views.work calls compiled {compiled}: their Python versions must be given here"
        cut = types.FunctionType(code, names)
        self.w = cut(np.zeros(self.layout.sizes["work"]), ix)

    def set_obstacle(self, center):
        """Move the PUMA sphere's centre at t = 0 (geometry block, eq. 67)."""
        start = int(self.layout.ix[L.P_GEO]) + L.PU_CENTER
        self.par[start : start + 3] = center

    # -- planar
    def planar(self, q, qdot, dense=False, absolute=True):
        """:func:`planar_rows` (conditioned rows, v, J_pq), copied."""
        w = self.w
        mask = self.sh.absolute if absolute else self.raw.absolute
        ok = planar_rows(mask, self.prm, np.asarray(q, float), np.asarray(qdot, float), dense, w)
        assert ok
        return {k: getattr(w, k)[:14].copy() for k in ("sigma", "phi", "lg")} | {"v": w.v.copy(), "jac": w.jac.copy()}

    # -- PUMA
    def puma(self, q, t=0.0):
        """:func:`puma_rows` (sigma, grad, d sigma/dt of rows 0:m_task, v, J_pq) and the
        kinematics scratch it filled, copied."""
        w = self.w
        puma_rows(self.prm.geo, np.asarray(q, float), float(t), self.m_task, w)
        out = {"sigma": w.sigma[: self.m_task].copy(), "grad": w.grad[: self.m_task].copy()}
        out |= {"dsdt": w.dsdt[: self.m_task].copy(), "v": w.v.copy(), "jac": w.jac.copy()}
        return out | {name: getattr(w.kin, name).copy() for name in w.kin._fields}

    # -- the tick's level 1
    def level1(self, q, qdot, t, absolute=True):
        """:func:`tpsm_envs.fast.tick.level1_rows`: phi, sigma, L_g phi of all m rows, copied."""
        w = self.w
        sh = self.sh if absolute else self.raw
        assert level1_rows(sh, self.prm, np.asarray(q, float), np.asarray(qdot, float), float(t), w)
        return {k: getattr(w, k).copy() for k in ("sigma", "phi", "lg")}


def assert_same(got, want, what):
    """Fast equals reference to round-off: ``|got - want| <= REF_ATOL max(1, |want|)``."""
    want = np.asarray(want, dtype=float)
    np.testing.assert_allclose(got, want, rtol=0, atol=REF_ATOL * max(1.0, np.abs(want).max()), err_msg=what)


def angle_mask(size, rows):
    m = np.zeros(size, dtype=bool)
    m[rows] = True
    return m


# ------------------------------------------------------------------ configurations
def planar_configs(sc, rng, count):
    """Random configurations away from the kinks of theta_V (0, +-pi) and a short bar,
    plus two stretched ones: robot B along +x (link ends 5, 6 beyond x_max = 2.2) and
    robot A along -y (link end 3 below y_min = -2.2), each with a small random bend."""
    out = []
    while len(out) < count:
        q = rng.uniform(-np.pi, np.pi, 6)
        if len(out) == count - 2:
            q[3:] = 0.1 * rng.standard_normal(3)
        if len(out) == count - 1:
            q[:3] = (-np.pi / 2, 0.0, 0.0) + 0.1 * rng.standard_normal(3)
        d, _ = sc.supervisor.context(q, np.zeros(6), 0.0).bar
        theta = np.arctan2(d[1], d[0])
        if np.linalg.norm(d) > 0.2 and 1e-2 < abs(theta) < np.pi - 1e-2:
            out.append(q)
    return out


def puma_configs(sc, rng, count, spread=None):
    """Random PUMA configurations away from the RPY singularity (|beta| = pi/2), from the
    kinks of eq. (68) (tilt 0, w_A vertical) and from the sphere's centre."""
    out = []
    sphere = sc.supervisor.level1.constraints[1]
    while len(out) < count:
        q = rng.uniform(-np.pi, np.pi, 12) if spread is None else sc.q0 + spread * rng.standard_normal(12)
        ctx = sc.supervisor.context(q, np.zeros(12), 0.0)
        w = ctx.w
        tilt = np.arctan2(w[2], np.hypot(w[0], w[1]))
        dist = np.linalg.norm(sphere.points(ctx)[0] - sphere.params.obstacle_at(0.0), axis=1)
        if abs(ctx.a.rpy[1]) < 1.3 and abs(ctx.b.rpy[1]) < 1.3 and 1e-2 < abs(tilt) < 1.4 and dist.min() > 0.05:
            out.append(q)
    return out


@pytest.fixture(scope="module")
def planar():
    return Fast(scenarios.make("planar", qdot_max=QDOT_MAX))


@pytest.fixture(scope="module")
def puma():
    return Fast(scenarios.make("puma", obstacle_velocity=OBSTACLE_VELOCITY, qdot_max=QDOT_MAX))


@pytest.fixture(scope="module")
def planar_qs(planar):
    return planar_configs(planar.sc, np.random.default_rng(4546), 8)


@pytest.fixture(scope="module")
def puma_qs(puma):
    """Four configurations around the paper's start, and random ones until the bar tilt
    (eq. 68) is beyond +theta_max at one and beyond -theta_max at another."""
    rng = np.random.default_rng(5868)
    out, limit = puma_configs(puma.sc, rng, 4, spread=0.3), puma.sc.params.theta_max
    sides = set()
    while len(out) < 8 or sides != {1, -1}:
        q = puma_configs(puma.sc, rng, 1)[0]
        w = puma.sc.supervisor.context(q, np.zeros(12), 0.0).w
        tilt = np.arctan2(w[2], np.hypot(w[0], w[1]))
        sides |= {int(np.sign(tilt))} if abs(tilt) > limit else set()
        out.append(q)
    return out


# ------------------------------------------------------------------ kinematics
def test_planar_chain_point_jacobians_match_finite_differences(planar, planar_qs):
    """planar_chain: ``d(x_i, y_i)/dq`` of the six link ends (eqs. 45-46) against central
    differences of its own points; zero on the other robot's joints and on the joints
    after the point's link; points and Jacobians equal the reference chains'."""
    geo = planar.prm.geo

    def chain(q):
        pts, pjac = np.zeros((6, 2)), np.zeros((6, 2, 6))
        for c in range(2):
            planar_chain(geo, c, q, 3 * c, pts, pjac)
        return pts, pjac

    for q in planar_qs:
        pts, pjac = chain(q)
        assert_derivative_close(pjac, fd_jacobian(lambda x: chain(x)[0], q), what=f"planar pjac at {q}")
        for p in range(6):
            robot, link = divmod(p, 3)
            moving = np.zeros(6, dtype=bool)
            moving[3 * robot : 3 * robot + link + 1] = True
            assert np.all(pjac[p][:, ~moving] == 0.0), f"point {p} moves with joints it does not follow"
        ctx = planar.sc.supervisor.context(q, np.zeros(6), 0.0)
        assert_same(pts, ctx.points, "points")
        assert_same(pjac, ctx.jac, "point Jacobians")


def _dh(geo, q):
    """dh_chain of both PUMAs and tool_axis_jacobian of all six tool axes."""
    frames, tool, rpy = np.zeros((2, 6, 3, 4)), np.zeros((2, 3, 4)), np.zeros((2, 3))
    jpos, jrpy, axes = np.zeros((2, 3, 6)), np.zeros((2, 3, 6)), np.zeros((2, 3, 3, 12))
    for c in range(2):
        dh_chain(geo, c, q, 6 * c, frames, tool, rpy, jpos, jrpy)
    for c in range(2):
        for k in range(3):
            tool_axis_jacobian(frames, tool, c, k, 6 * c, axes[c, k])
    return {"frames": frames, "tool": tool, "rpy": rpy, "jpos": jpos, "jrpy": jrpy, "axes": axes}


def test_dh_chain_jacobians_match_finite_differences(puma, puma_qs):
    """dh_chain: the tool position Jacobian and the RPY-angle Jacobian (``d(rpy)/dt =
    E(rpy)^-1 omega``) of both robots against central differences of its own tool
    position and RPY angles (wrapped); frames, pose and Jacobians equal the reference's."""
    geo = puma.prm.geo
    for q in puma_qs:
        out = _dh(geo, q)
        ctx = puma.sc.supervisor.context(q, np.zeros(12), 0.0)
        robots = (ctx.a, ctx.b)
        for c in range(2):
            js = slice(6 * c, 6 * c + 6)

            def pose(x, c=c, js=js, q=q):
                full = q.copy()
                full[js] = x
                d = _dh(geo, full)
                return np.concatenate([d["tool"][c, :, 3], d["rpy"][c]])

            fd = fd_jacobian(pose, q[js], angular=angle_mask(6, slice(3, 6)))
            assert_derivative_close(out["jpos"][c], fd[:3], what=f"robot {c}: d(position)/dq at {q}")
            assert_derivative_close(out["jrpy"][c], fd[3:], what=f"robot {c}: d(rpy)/dq at {q}")
            ref = robots[c]
            assert_same(out["frames"][c], ref.frames[:, :3], f"robot {c}: joint frames")
            assert_same(out["tool"][c], ref.tool[:3], f"robot {c}: tool frame")
            assert_same(out["rpy"][c], ref.rpy, f"robot {c}: rpy")
            assert_same(out["jpos"][c], ref.jac_pose[:3], f"robot {c}: position Jacobian")
            assert_same(out["jrpy"][c], ref.jac_pose[3:], f"robot {c}: rpy Jacobian")


def test_tool_axis_jacobians_match_finite_differences(puma, puma_qs):
    """tool_axis_jacobian: ``d(u, v, w)/dq = z_j x axis`` of both robots' tool axes
    (eqs. 64, 65, 69) against central differences of dh_chain's tool frame; only the
    robot's own columns are written; equal to the reference's axis Jacobians."""
    geo = puma.prm.geo
    for q in puma_qs:
        out = _dh(geo, q)
        fd = fd_jacobian(lambda x: _dh(geo, x)["tool"][:, :, :3], q)  # (2, 3, 3 axes, 12)
        ctx = puma.sc.supervisor.context(q, np.zeros(12), 0.0)
        for c, ref in enumerate((ctx.a, ctx.b)):
            own = slice(6 * c, 6 * c + 6)
            for k in range(3):
                assert_derivative_close(out["axes"][c, k], fd[c, :, k], what=f"robot {c} axis {k} at {q}")
                other = np.delete(out["axes"][c, k], np.s_[own], axis=1)
                assert np.all(other == 0.0)
                assert_same(out["axes"][c, k][:, own], ref.axis_jacobian(k), f"robot {c} axis {k}")


# ------------------------------------------------------------------ planar level 1
def test_planar_rows_gradients_and_coordination_jacobian_match_finite_differences(planar, planar_qs):
    """planar_rows: ``L_g phi / K_1`` of the rows of eqs. (50)-(53) (the bar angle taken as
    its g = theta_V) against central differences of its own sigma, and ``phi = sigma +
    L_g phi qdot`` (eq. 24, no explicit time dependence); ``J_pq`` of eq. (49) against
    central differences of v (theta_V wrapped). The configurations put link ends beyond
    x_max and below y_min and the bar angle beyond +-theta_max (asserted)."""
    rng = np.random.default_rng(50)
    k1 = planar.prm.k1[:14]
    seen = {"x": False, "y": False, "angle+": False, "angle-": False}
    limit = planar.prm.limit[PLANAR_ANGLE]
    for q in planar_qs:
        qdot = rng.standard_normal(6)
        raw = planar.planar(q, qdot, absolute=False)
        grad = raw["lg"] / k1[:, None]
        ang = angle_mask(14, PLANAR_ANGLE)
        fd = fd_jacobian(lambda x, qdot=qdot: planar.planar(x, qdot, absolute=False)["sigma"], q, angular=ang)
        for rows, what in ((0, "bar length (50)"), (PLANAR_X, "x_max (51)"), (PLANAR_Y, "y_min (52)")):
            assert_derivative_close(grad[rows], fd[rows], what=f"grad {what} at {q}")
        assert_derivative_close(grad[PLANAR_ANGLE], fd[PLANAR_ANGLE], what=f"grad theta_V (53) at {q}")
        assert_derivative_close(raw["phi"], raw["sigma"] + raw["lg"] @ qdot, what="phi = sigma + K grad . qdot")
        fd_v = fd_jacobian(lambda x: planar.planar(x, qdot)["v"], q, angular=np.array([False, False, True]))
        assert_derivative_close(raw["jac"], fd_v, what=f"J_pq (49) at {q}")
        assert raw["v"][2] == raw["sigma"][PLANAR_ANGLE]  # v's theta_V is the g of eq. (53)
        seen["x"] |= bool(np.any(raw["sigma"][PLANAR_X] > 0))
        seen["y"] |= bool(np.any(raw["sigma"][PLANAR_Y] > 0))
        seen["angle+"] |= bool(raw["v"][2] > limit)
        seen["angle-"] |= bool(raw["v"][2] < -limit)
    assert all(seen.values()), f"rows never active: {seen}"


def test_planar_rows_equal_the_reference_and_their_sparse_sums(planar, planar_qs):
    """planar_rows with the bar angle's two-sided conditioning: sigma, phi and L_g phi
    equal the reference level 1's (its first 14 rows; the joint-speed rows are the
    tick's); L_g phi against central differences of phi in qdot (eq. 26, 28: L_g phi =
    d phi / d qdot); the sparse sums equal the dense ones bit for bit (planar_rows'
    ``dense`` flag, planar_row_dots)."""
    rng = np.random.default_rng(53)
    sup = planar.sc.supervisor
    for q in planar_qs:
        qdot = 2.0 * rng.standard_normal(6)
        got = planar.planar(q, qdot)
        want = sup.level1.rows(sup.context(q, qdot, 0.0))
        for key in ("sigma", "phi", "lg"):
            assert_same(got[key], getattr(want, key)[:14], key)
        fd = fd_jacobian(lambda x, q=q: planar.planar(q, x)["phi"], qdot)
        assert_derivative_close(got["lg"], fd, what=f"L_g phi = d phi / d qdot at {q}")
        dense = planar.planar(q, qdot, dense=True)
        for key in got:
            np.testing.assert_array_equal(dense[key], got[key], err_msg=key)
        x = rng.standard_normal(6)
        sums = np.zeros(14)
        planar_row_dots(got["lg"], x, False, sums)
        np.testing.assert_allclose(sums, got["lg"] @ x, rtol=1e-14, atol=1e-14)


# ------------------------------------------------------------------ PUMA level 1
def touching_sphere(puma, q, t, rng):
    """Sphere centres at t = 0 that put one characteristic point of eq. (67) (first, middle,
    last) on the moving sphere at time t, off the bar axis (no point at the centre)."""
    sup = puma.sc.supervisor
    ctx = sup.context(q, np.zeros(12), t)
    sphere = sup.level1.constraints[1]
    pts = sphere.points(ctx)[0]
    r = sphere.params.R_so
    for i in (0, pts.shape[0] // 2, pts.shape[0] - 1):
        side = np.cross(ctx.w, rng.standard_normal(3))
        side /= np.linalg.norm(side)
        yield i, pts[i] + r * side - t * np.asarray(OBSTACLE_VELOCITY)


def _check_puma_rows(puma, q, t, center=None):
    """Every derivative of puma_rows at (q, t) against central differences, and against the
    reference constraint classes and coordination at the same state."""
    if center is not None:
        puma.set_obstacle(center)
    got = puma.puma(q, t)
    ang = angle_mask(puma.m_task, PUMA_ANGLES)
    fd = fd_jacobian(lambda x: puma.puma(x, t)["sigma"], q, angular=ang)
    names = ((slice(0, 3), "rigid (58)-(60)"), (PUMA_ANGLES, "rigid (61)-(63)"))
    for rows, what in (*names, (PUMA_SPHERE, "collision (67)"), (PUMA_TILT, "tilt (68)")):
        assert_derivative_close(got["grad"][rows], fd[rows], what=f"grad {what} at q = {q}, t = {t}")
    fd_t = fd_derivative(lambda tt: puma.puma(q, tt)["sigma"], t, angular=ang)
    assert_derivative_close(got["dsdt"], fd_t, what=f"d sigma/dt at q = {q}, t = {t}")
    assert np.max(np.abs(got["dsdt"][PUMA_SPHERE])) > 0.05  # the sphere moves relative to the points
    fd_v = fd_jacobian(lambda x: puma.puma(x, t)["v"], q, angular=angle_mask(6, slice(3, 6)))
    assert_derivative_close(got["jac"], fd_v, what=f"J_pq (57) at {q}")
    # The reference at the same state (its sphere built with the same centre).
    sc = puma.sc
    ctx = sc.supervisor.context(q, np.zeros(12), t)
    rigid, sphere, tilt = sc.supervisor.level1.constraints[:3]
    if center is not None:
        sphere = SphereAvoidance(dataclasses.replace(sc.params, obstacle_center=tuple(center)), sc.params.K1)
    sig_r, grad_r, _ = rigid.compute(ctx)
    sig_s, grad_s, dsdt_s = sphere.compute(ctx)
    g, grad_g = tilt.value(ctx)
    assert_same(got["sigma"], np.concatenate([sig_r, sig_s, [g]]), "sigma")
    assert_same(got["grad"], np.vstack([grad_r, grad_s, grad_g[None]]), "grad sigma")
    assert_same(got["dsdt"], np.concatenate([np.zeros(6), dsdt_s, [0.0]]), "d sigma/dt")
    v, jac = puma_coordination(sc.params.L_bar)(ctx)
    assert_same(got["v"], v, "v")
    assert_same(got["jac"], jac, "J_pq")
    return got


def test_puma_rows_derivatives_match_finite_differences(puma, puma_qs):
    """puma_rows at random configurations: grad sigma of the rigid-bar rows (eqs. 58-63,
    angles wrapped), of the sphere rows (67) and of the tilt g (68) against central
    differences of its own sigma; d sigma/dt of the moving sphere against differences in
    t; J_pq of eq. (57) against differences of v. The tilt is beyond +-theta_max at some
    configurations (asserted)."""
    rng = np.random.default_rng(67)
    limit = puma.prm.limit[PUMA_TILT]
    seen = {"tilt+": False, "tilt-": False}
    puma.set_obstacle(puma.sc.params.obstacle_center)
    for q in puma_qs:
        got = _check_puma_rows(puma, q, float(rng.uniform(0.0, 2.0)))
        seen["tilt+"] |= bool(got["sigma"][PUMA_TILT] > limit)
        seen["tilt-"] |= bool(got["sigma"][PUMA_TILT] < -limit)
    assert all(seen.values()), f"tilt rows never active: {seen}"


def test_puma_rows_derivatives_with_points_on_the_moving_sphere(puma, puma_qs):
    """As above with a characteristic point on the sphere (sigma = d_sm > 0, eq. 67: the
    row active): the sphere rows' gradient and time derivative where they act."""
    rng = np.random.default_rng(6768)
    d_sm = puma.sc.params.d_sm
    try:
        for q in puma_qs[::2]:
            t = float(rng.uniform(0.0, 2.0))
            for i, center in touching_sphere(puma, q, t, rng):
                got = _check_puma_rows(puma, q, t, center)
                assert got["sigma"][PUMA_SPHERE][i] == pytest.approx(d_sm, abs=1e-12)
    finally:
        puma.set_obstacle(puma.sc.params.obstacle_center)


# ------------------------------------------------------------------ the tick's level 1
@pytest.mark.parametrize("name", ["planar", "puma"])
def test_level1_rows_are_eq_24_and_equal_the_reference(name, request, planar_qs, puma_qs):
    """tick.level1_rows (the rows the solve uses, with the joint-speed rows of eqs. 22-23):
    L_g phi against central differences of phi in qdot (eqs. 26, 28) for every row; for
    the position rows (AbsoluteLimit rows as their g) ``phi = sigma + K d(sigma)/dt``
    with the total derivative by central differences along ``q(t) = q + (t - t0) qdot``
    (eq. 24, the sphere moving, Section 6.4); the AbsoluteLimit rows' two-sided form
    (``phi = |g + K g_dot| - limit``, ``L_g phi = K sign(.) grad g``); everything equal to
    the reference level 1's. Some joint speeds are beyond +-qdot_max (asserted)."""
    fast = request.getfixturevalue(name)
    qs = planar_qs if name == "planar" else puma_qs
    sup, n, own = fast.sc.supervisor, fast.sc.n, fast.m_task
    absolute = np.flatnonzero(fast.sh.absolute[:own])
    angles = angle_mask(own, PUMA_ANGLES if name == "puma" else [])
    k1, limit = fast.prm.k1, fast.prm.limit
    rng = np.random.default_rng(24 if name == "planar" else 28)
    if name == "puma":
        fast.set_obstacle(fast.sc.params.obstacle_center)
    speed_side = set()
    for q in qs:
        qdot, t = 1.2 * QDOT_MAX * rng.standard_normal(n), float(rng.uniform(0.1, 2.0))
        got = fast.level1(q, qdot, t)
        want = sup.level1.rows(sup.context(q, qdot, t))
        for key in ("sigma", "phi", "lg"):
            assert_same(got[key], getattr(want, key), key)
        fd = fd_jacobian(lambda x, q=q, t=t: fast.level1(q, x, t)["phi"], qdot)
        assert_derivative_close(got["lg"], fd, what=f"L_g phi = d phi / d qdot at {q}")
        raw = fast.level1(q, qdot, t, absolute=False)

        def sigma_of(tt, q=q, qdot=qdot, t=t):
            return fast.level1(q + (tt - t) * qdot, qdot, tt, absolute=False)["sigma"][:own]

        rate = fd_derivative(sigma_of, t, angular=angles)
        assert_derivative_close(raw["phi"][:own], raw["sigma"][:own] + k1[:own] * rate, what=f"eq. (24) at {q}")
        for i in absolute:
            side = 1.0 if raw["phi"][i] >= 0 else -1.0
            assert abs(raw["phi"][i]) > 1e-4  # away from the kink of |.|
            assert got["phi"][i] == pytest.approx(abs(raw["phi"][i]) - limit[i], abs=1e-14)
            assert got["sigma"][i] == pytest.approx(abs(raw["sigma"][i]) - limit[i], abs=1e-14)
            np.testing.assert_array_equal(got["lg"][i], side * raw["lg"][i])
        speed = got["phi"][own:]
        np.testing.assert_array_equal(raw["lg"][own:], got["lg"][own:])
        speed_side |= {int(np.sign(c)) for c, p in zip(fast.sh.speed[own:], speed, strict=True) if p > 0}
    assert speed_side == {1, -1}, "joint-speed rows never active on both sides"
