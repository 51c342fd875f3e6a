"""From a built :class:`~tpsm_envs.scenarios.base.Scenario` to the arrays the kernels read.

The scenario data is defined once (DESIGN, contracts): gains, limits and
constraint geometry are read from the reference supervisor's own objects,
the robot models from the scenario module's chain builders. Imports no Numba.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from tpsm_envs.errors import ConfigurationError
from tpsm_envs.fast import layout as L
from tpsm_envs.kinematics.planar import PlanarChain
from tpsm_envs.scenarios import planar_bar, puma_bar
from tpsm_envs.scenarios.base import ContextBuilder, Scenario
from tpsm_envs.scenarios.disturbance import SinusoidalDisturbance
from tpsm_envs.supervisor import AbsoluteLimit, JointDamping, JointSpeedLimits

__all__ = ["disturbance_arrays", "pack", "supports"]

#: Level-1 constraint classes of each scenario, in row order.
_LEVEL1 = {
    "planar": (planar_bar.BarLength, planar_bar.WorkspaceX, planar_bar.WorkspaceY, planar_bar.BarAngle),
    "puma": (puma_bar.RigidBody, puma_bar.SphereAvoidance, puma_bar.BarTilt),
}
_PARAMS = {"planar": planar_bar.PlanarBarParams, "puma": puma_bar.PumaBarParams}
_PATHS = {"planar": planar_bar.PlanarPath, "puma": puma_bar.PumaPath}


def _coordination_ok(scenario: Scenario, fn) -> bool:
    if scenario.name == "planar":
        return fn is planar_bar.planar_coordination
    return type(fn) is puma_bar.PumaCoordination and fn.length == scenario.params.L_bar


_CONTEXTS = {"planar": planar_bar.PlanarContext, "puma": puma_bar.PumaContext}
_CHAINS: dict[str, Callable[[Any], Sequence[Any]]] = {"planar": planar_bar.chains, "puma": puma_bar.chains}


def _chain_data(chain) -> NDArray[np.float64]:
    """What the kernels read of a chain: base, link geometry (and tool)."""
    if isinstance(chain, PlanarChain):
        return np.array([*chain.base, chain.base_angle, *chain.link_lengths], dtype=float)
    dh = [(link.alpha, link.a, link.d, link.theta_offset) for link in chain.links]
    return np.concatenate([np.ravel(dh), np.ravel(chain.base), np.ravel(chain.tool)])


def _same_chain(a, b) -> bool:
    if type(a) is not type(b) or a.dof != b.dof:
        return False
    return bool(np.array_equal(_chain_data(a), _chain_data(b)))


def _context_ok(scenario: Scenario, fn) -> bool:
    """The scenario builder's own context on the chains of its parameters (the compiled
    engine has their kinematics built in)."""
    if type(fn) is not ContextBuilder or fn.context_type is not _CONTEXTS[scenario.name]:
        return False
    built = _CHAINS[scenario.name](scenario.params)
    return len(fn.robots) == len(built) and all(_same_chain(a, b) for a, b in zip(fn.robots, built, strict=True))


def supports(scenario: Scenario) -> bool:
    """Whether the compiled engine implements this scenario exactly.

    True for the paper's two scenarios as built by
    :func:`tpsm_envs.scenarios.make` (any parameters, either switching rule,
    either level-2 mode, with or without a sinusoidal disturbance); False for
    a scenario whose supervisor was assembled differently (other constraints,
    tasks, path, context or disturbance model), which only the reference runs. The
    joint-speed limits of ``qdot_max`` (a last
    :class:`~tpsm_envs.supervisor.JointSpeedLimits` group) are supported.
    """
    name = getattr(scenario, "name", None)
    if name not in _LEVEL1 or not isinstance(scenario.params, _PARAMS[name]):
        return False
    sup = scenario.supervisor
    if not _context_ok(scenario, sup.context):
        return False
    kinds = tuple(type(c) for c in sup.level1.constraints)
    if kinds and kinds[-1] is JointSpeedLimits:  # the joint-speed limits of params.qdot_max
        kinds = kinds[:-1]
    if kinds != _LEVEL1[name]:
        return False
    if len(sup.lower) != 1 or type(sup.lower[0]) is not JointDamping:
        return False
    tracking = sup.tracking
    if type(tracking.path) is not _PATHS[name] or not _coordination_ok(scenario, tracking.coordination):
        return False
    dist = scenario.disturbance
    return dist is None or type(dist) is SinusoidalDisturbance


def _planar_geometry(scenario: Scenario) -> NDArray[np.float64]:
    # supports() has checked the groups: the scenario builder's own (eqs. 50-52 first).
    groups = scenario.supervisor.level1.constraints
    bar, wx, wy = (
        cast(planar_bar.BarLength, groups[0]),
        cast(planar_bar.WorkspaceX, groups[1]),
        cast(planar_bar.WorkspaceY, groups[2]),
    )
    geo = np.zeros(L.N_PLANAR)
    for c, chain in enumerate(planar_bar.chains(scenario.params)):
        if chain.dof != 3:
            raise ConfigurationError("links", f"the fast path needs 3R chains, got {chain.dof} links")
        geo[L.PL_BASE + 3 * c : L.PL_BASE + 3 * c + 3] = (*chain.base, chain.base_angle)
        geo[L.PL_LINKS + 3 * c : L.PL_LINKS + 3 * c + 3] = chain.link_lengths
    geo[L.PL_LBAR] = bar.length
    geo[L.PL_XMAX] = wx.x_max
    geo[L.PL_YMIN] = wy.y_min
    return geo


def _puma_geometry(scenario: Scenario) -> NDArray[np.float64]:
    groups = scenario.supervisor.level1.constraints  # checked by supports(): eqs. 58-63, 67 first
    rigid, sphere = cast(puma_bar.RigidBody, groups[0]), cast(puma_bar.SphereAvoidance, groups[1])
    fractions = np.asarray(sphere.fractions, dtype=np.float64)
    geo = np.zeros(L.PU_FRAC + fractions.size)
    for c, chain in enumerate(puma_bar.chains(scenario.params)):
        if chain.dof != 6:
            raise ConfigurationError("links", f"the fast path needs 6-joint chains, got {chain.dof}")
        dh = [(math.cos(link.alpha), math.sin(link.alpha), link.a, link.d, link.theta_offset) for link in chain.links]
        geo[L.PU_DH + 30 * c : L.PU_DH + 30 * c + 30] = np.ravel(dh)
        geo[L.PU_BASE + 12 * c : L.PU_BASE + 12 * c + 12] = chain.base[:3].ravel()
        geo[L.PU_TOOL + 12 * c : L.PU_TOOL + 12 * c + 12] = chain.tool[:3].ravel()
    p = sphere.params
    geo[L.PU_LBAR] = rigid.length
    geo[L.PU_CENTER : L.PU_CENTER + 3] = p.obstacle_center
    geo[L.PU_VEL : L.PU_VEL + 3] = p.obstacle_velocity
    geo[L.PU_RSO] = p.R_so
    geo[L.PU_DSM] = p.d_sm
    geo[L.PU_FRAC :] = fractions
    return geo


def _scalars(scenario: Scenario, disturbed: bool) -> NDArray[np.float64]:
    sup = scenario.supervisor
    cfg = sup.config
    tr = sup.tracking
    sp = np.zeros(L.N_SCALARS)
    sp[L.TS] = cfg.sample_time
    sp[L.U1P] = sup.level1.u_plus
    sp[L.SDOT_MAX] = cfg.sdot_max
    sp[L.TAU_AR] = cfg.tau_ar
    sp[L.BAND_AR] = sup.band_limit
    sp[L.BAND_SUMMARY] = scenario.band_limit
    sp[L.L1_TOL] = cfg.level1_tolerance
    sp[L.MAX_EXC] = sup.excursion_limit
    sp[L.BRAKE] = cfg.brake_gain
    sp[L.STOP_SPEED] = cfg.stop_speed
    sp[L.K3] = cast(JointDamping, sup.lower[0]).gain
    sp[L.K2P] = tr.kp
    sp[L.K2V] = tr.kv
    sp[L.U2P] = tr.u_plus
    sp[L.K21] = tr.approach_time
    sp[L.RTOL] = cfg.projector_rtol
    sp[L.LAM1 : L.LAM3 + 1] = sup.damping[:3]
    sp[L.S_END] = tr.path.s_end
    sp[L.HAS_DIST] = float(disturbed)
    sp[L.MAX_AMP] = cfg.max_amplitude
    return sp


def _row_masks(scenario: Scenario) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.int64]]:
    """Per level-1 row, shape (m,): whether it is an AbsoluteLimit; its limit (an
    AbsoluteLimit's or a joint-speed row's, 0 elsewhere); its joint-speed code
    (:data:`~tpsm_envs.fast.layout.X_SPD`)."""
    absolute, limit, speed = [], [], []
    for c in scenario.supervisor.level1.constraints:
        is_abs = isinstance(c, AbsoluteLimit)
        absolute += [is_abs] * c.size
        if type(c) is JointSpeedLimits:
            joints = np.arange(1, c.limits.size + 1)
            limit += [*c.limits, *c.limits]
            speed += [*joints, *(-joints)]
        else:
            limit += [cast(AbsoluteLimit, c).limit if is_abs else 0.0] * c.size
            speed += [0] * c.size
    return np.array(absolute, dtype=bool), np.array(limit, dtype=float), np.array(speed, dtype=np.int64)


def _layout(scenario: Scenario) -> L.Layout:
    sup = scenario.supervisor
    cfg = sup.config
    flags = (cfg.switching == "predictive", sup.tracking.mode == "switching", cfg.autoregulation, cfg.count_equalities)
    kind = L.PLANAR if scenario.name == "planar" else L.PUMA
    geometry = _planar_geometry if scenario.name == "planar" else _puma_geometry
    absolute, _, speed = _row_masks(scenario)
    return L.Layout(
        kind,
        flags,
        sup.level1.equality,
        absolute,
        sup.tracking.angular,
        scenario.n,
        geometry(scenario).size,
        speed,
    )


def disturbance_arrays(disturbance: SinusoidalDisturbance | None, n: int) -> NDArray[np.float64]:
    """``(amplitude, 2 pi frequency, phase)`` of ``d_c``, shape (3, n) (zeros for None)."""
    out = np.zeros((3, n))
    if disturbance is not None:
        if type(disturbance) is not SinusoidalDisturbance:
            raise ConfigurationError("disturbance", f"the fast path models SinusoidalDisturbance, got {disturbance!r}")
        arrays = disturbance.arrays
        if arrays[0].size != n:
            raise ConfigurationError("disturbance", f"needs {n} joint entries, got {arrays[0].size}")
        out[:] = arrays
    return out


def pack(
    scenarios: Sequence[Scenario], disturbances: Sequence[SinusoidalDisturbance | None] | None = None
) -> tuple[L.Layout, NDArray[np.float64]]:
    """The kernels' :class:`~tpsm_envs.fast.layout.Layout` and parameter rows, one scenario per copy.

    Args:
        scenarios: One built scenario per copy; all of one kind, one switching
            rule and level-2 mode, and one set of level-1 rows.
        disturbances: ``d_c`` per copy; default each scenario's own.

    Returns:
        ``(layout, par)``, ``par`` of shape (B, layout's SIZE_PAR).

    Raises:
        ConfigurationError: A scenario the fast path does not support, or
            copies that differ in structure.
    """
    for sc in scenarios:
        if not supports(sc):
            raise ConfigurationError("scenario", f"the fast path does not support scenario {sc.name!r} as built")
    layout = _layout(scenarios[0])
    for sc in scenarios[1:]:
        if not np.array_equal(_layout(sc).ix, layout.ix):
            raise ConfigurationError("scenarios", "batched copies must share kind, rows, switching and level-2 mode")
    if disturbances is None:  # supports() has checked that each is a SinusoidalDisturbance or None
        disturbances = [cast("SinusoidalDisturbance | None", sc.disturbance) for sc in scenarios]
    if len(disturbances) != len(scenarios):
        raise ConfigurationError(
            "disturbances", f"needs one entry per copy ({len(scenarios)}), got {len(disturbances)}"
        )
    n, m, k = layout.n, layout.m, layout.k
    par = np.zeros((len(scenarios), layout.sizes["par"]))
    for row, sc, dist in zip(par, scenarios, disturbances, strict=True):
        sup = sc.supervisor
        row[: L.N_SCALARS] = _scalars(sc, dist is not None)
        row[layout.block(L.P_K1, m)] = np.concatenate(
            [getattr(c, "approach_time", np.zeros(c.size)) for c in sup.level1.constraints]
        )
        row[layout.block(L.P_LIMIT, m)] = _row_masks(sc)[1]
        row[layout.block(L.P_W2, k)] = sup.tracking.weights
        row[layout.block(L.P_DIST, 3 * n)] = disturbance_arrays(dist, n).ravel()
        geometry = _planar_geometry if sc.name == "planar" else _puma_geometry
        row[int(layout.ix[L.P_GEO]) :] = geometry(sc)
    return layout, par
